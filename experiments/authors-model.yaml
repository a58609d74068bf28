# The paper pipeline under the authors' model (issue: where does the paper's 20.7 % come
# from?): BO with the authors' BO settings (81 initial conditions on the 3^4 grid, 10 + 40
# evaluations per cell) and their BO code's closed loop (`authors-bo`), the map, the paper's
# 5000 scenarios evaluated under their evaluation code's closed loop (`authors-sim`), then
# the statistics and the comparison with Fig. 3. Swept over three seeds, the BO's closed
# loop (authors-bo, or SPEC's with the same BO settings) and the evaluation's (authors-sim,
# or SPEC's), so that the BO settings, the BO model and the evaluation model can be told
# apart; `ablation` summarises the four variants across seeds.
pipeline: ../pipelines/paper.yaml
set:
  stages.initial_conditions.params.design: grid
  stages.initial_conditions.params.p_levels: [0, 5, 10]
  stages.initial_conditions.params.v_levels: [0, 5, 10]
  stages.bo.params.bo.j_init: 10
  stages.bo.params.bo.j_max: 40
sweep:
  seed: [2024, 1, 2]
  stages.bo.params.sim.model: [authors-bo, spec]
  stages.evaluation.params.sim.model: [authors-sim, spec]
aggregate:
  ablation:
    kind: ablation_summary
    inputs: {each: fig3}
