# Ablation of one departure of SPEC sec. 9: the authors' IRL multiplied the features by the
# current weights (a multiplicative step); SPEC sec. 4 uses unweighted features. Upstream
# stages are the paper's (cached after pipelines/paper.yaml), so this adds one evaluation
# (~15 s). Over the seed sweep: mpcbo run experiments/seeds.yaml --set
# stages.evaluation.params.sim.irl.features=weighted (evaluations only once seeds.yaml ran).
pipeline: ../pipelines/paper.yaml
set:
  stages.evaluation.params.sim.irl.features: weighted
