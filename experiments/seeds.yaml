# The paper pipeline under 5 run seeds (initial conditions, BO, scenarios and bootstrap all
# change), with the statistics' headline metrics aggregated across the seeds.
pipeline: ../pipelines/paper.yaml
sweep:
  seed: [1, 2, 3, 4, 5]
aggregate:
  across_seeds:
    kind: seed_summary
    inputs: {each: statistics}
