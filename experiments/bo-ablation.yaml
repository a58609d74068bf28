# Ablation of the authors' model in the BO stage, one option at a time: the BO's closed loop
# is SPEC's with one option of `authors-bo` flipped (the options its known-weight loops
# read), with the authors' BO settings of experiments/authors-model.yaml (81 initial
# conditions on the 3^4 grid, 10 + 40 evaluations per cell), at three seeds, each map
# evaluated under `authors-sim` and under SPEC's model. Compare with the `spec` and
# `authors-bo` BO points of experiments/authors-model.yaml (same settings and seeds). The
# option axis is the slowest, so an interrupted run has whole options done; each option
# costs three BO runs (1.5 to 3 min each on 2 cores at closed-loop version 7).
pipeline: ../pipelines/paper.yaml
set:
  stages.initial_conditions.params.design: grid
  stages.initial_conditions.params.p_levels: [0, 5, 10]
  stages.initial_conditions.params.v_levels: [0, 5, 10]
  stages.bo.params.bo.j_init: 10
  stages.bo.params.bo.j_max: 40
sweep:
  stages.bo.params.sim.model:
    - {hdv_perception: hdv_conflict}
    - {hdv_speed_bound: both}
    - {hdv_root: smallest}
    - {accounting: authors}
  seed: [2024, 1, 2]
  stages.evaluation.params.sim.model: [authors-sim, spec]
aggregate:
  ablation:
    kind: ablation_summary
    inputs: {each: fig3}
