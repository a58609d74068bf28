# Which CAV weight's map reading the online IRL estimate costs (README "Reproduction"): the
# paper pipeline with three ablations of bayopt added to the evaluation. Each keeps the IRL
# estimate as the MPC's model of the human and reads the map, every step, at the estimate or at
# the human's true weights: both weights at the truth, only a_u at the truth (a_v at the
# estimate), only a_v at the truth. Upstream stages are the paper's (cached after
# pipelines/paper.yaml), so this adds one evaluation (~1 min).
pipeline: ../pipelines/paper.yaml
set:
  stages.evaluation.params.strategies:
    - bayopt
    - svo
    - oracle
    - map_at: {a_u: truth, a_v: truth}
    - map_at: {a_u: truth, a_v: estimate}
    - map_at: {a_u: estimate, a_v: truth}
