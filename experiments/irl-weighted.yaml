# Ablation of one departure of SPEC sec. 9: the authors' IRL multiplied the features by the
# current weights (a multiplicative step); SPEC sec. 4 uses unweighted features. Upstream
# stages are the paper's (cached after pipelines/paper.yaml), so this adds one evaluation
# (~15 s). Over the seed sweep: mpcbo run experiments/seeds.yaml --set
# shared.sim.model.irl_features=weighted (the BO stage does not read IRL options, so only
# the evaluations run once seeds.yaml ran).
pipeline: ../pipelines/paper.yaml
set:
  shared.sim.model.irl_features: weighted
