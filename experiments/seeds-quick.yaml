# The seed sweep of experiments/seeds.yaml on the quick pipeline (about 5 minutes).
pipeline: ../pipelines/quick.yaml
sweep:
  seed: [1, 2, 3, 4, 5]
aggregate:
  across_seeds:
    kind: seed_summary
    inputs: {each: statistics}
