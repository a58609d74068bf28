# The authors' published weight table (their BO result, in the headerless format of their
# code) as the bayopt map, under the authors' evaluation model (`authors-sim`: their Sim/
# code as published on 2022-12-24), read by bilinear interpolation as their Sim/main.jl does.
# The nearest thing to the paper's own run. The table is not part of this repository: get it
# from the authors' repository (Sim/input/Time-Energy/Dec24_weight_table_81_TE.csv) and pass
# its path: mpcbo run experiments/authors-table.yaml --set stages.map.params.path=FILE
# (default: ../shared/data/, where this project's CI keeps a copy). Its scenarios are the
# paper pipeline's (cached after pipelines/paper.yaml). A GP reading of the same table:
# experiments/authors-table-gp.yaml.
description: The authors' weight table as the BayOpt map under the authors' evaluation model
seed: 2024
shared:
  sim: {model: authors-sim}
stages:
  map:
    kind: weight_table
    params: {path: ../shared/data/authors_weight_table_81_TE.csv, format: authors}
  scenarios:
    kind: sample_scenarios
    params: {n: 5000}
  evaluation:
    kind: evaluate
    inputs: {scenarios: scenarios, map: map}
    params:
      strategies: [bayopt, svo]
      sim: {steps_max: 200}
  statistics:
    kind: statistics
    inputs: {evaluation: evaluation}
  fig3:
    kind: fig3_comparison
    inputs: {evaluation: evaluation}
