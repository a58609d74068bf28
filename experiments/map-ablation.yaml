# Which CAV weight's map reading the online IRL estimate costs (README "Reproduction"): the
# paper pipeline with three ablations of bayopt added to the evaluation. Each keeps the IRL
# estimate as the MPC's model of the human and reads the map, every step, at the estimate or at
# the human's true weights: both weights at the truth, only a_u at the truth (a_v at the
# estimate), only a_v at the truth. A `trajectories` stage records every step of the first
# 1500 scenarios under bayopt and map_at_truth, to see when the weights part. Upstream stages
# are the paper's (cached after pipelines/paper.yaml), so this adds one evaluation and the
# trajectories (~45 s).
pipeline: ../pipelines/paper.yaml
set:
  stages.evaluation.params.strategies:
    - bayopt
    - svo
    - oracle
    - map_at: {a_u: truth, a_v: truth}
    - map_at: {a_u: truth, a_v: estimate}
    - map_at: {a_u: estimate, a_v: truth}
  stages.trajectories:
    kind: trajectories
    inputs: {scenarios: scenarios, map: map}
    params:
      strategies: [bayopt, {map_at: {a_u: truth, a_v: truth}}]
      n: 1500
      shard_size: 250
