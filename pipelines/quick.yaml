# The paper's stages at a size that finishes in about a minute on 2 cores: a 5x5 grid,
# 20 initial conditions, 4 + 8 BO evaluations, 500 scenarios.
description: Quick reproduction at small scale (same stages as paper.yaml)
seed: 2024
stages:
  initial_conditions:
    kind: sample_initial_conditions
    params: {n: 20}
  bo:
    kind: bo_grid
    inputs: {initial_conditions: initial_conditions}
    params:
      grid: {lo: -2, hi: 2, n: 5}
      bo: {j_init: 4, j_max: 8}
      sim: {steps_max: 300}
  map:
    kind: gp_map
    inputs: {cells: bo}
  scenarios:
    kind: sample_scenarios
    params: {n: 500}
  evaluation:
    kind: evaluate
    inputs: {scenarios: scenarios, map: map}
    params:
      strategies: [bayopt, svo, oracle, {fixed: {log10_omega1: [0, 0]}}]
      shard_size: 50
      sim: {steps_max: 200}
  statistics:
    kind: statistics
    inputs: {evaluation: evaluation}
