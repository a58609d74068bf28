# Where BayOpt's improvement over SVO is lost (README "Reproduction"): the paper pipeline with
# the oracle strategy added to the evaluation - the true human weights in the MPC and the map
# read at them. Upstream stages are the paper's (same keys: cached after pipelines/paper.yaml),
# so this adds one evaluation (~15 s). oracle vs bayopt separates the cost of learning the
# human online (IRL) from the quality of the map.
pipeline: ../pipelines/paper.yaml
set:
  stages.evaluation.params.strategies: [bayopt, svo, oracle]
