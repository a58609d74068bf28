# Ablation of the authors' model in the evaluation (SPEC sec. 9, one option at a time): on
# the paper pipeline's BO map (SPEC's model), the 5000 scenarios are evaluated under SPEC's
# model with each option flipped alone to the authors' choice, and under the authors'
# evaluation model (`authors-sim`) with each option flipped back alone. Three seeds (the BO,
# map and scenarios of each seed are cached after pipelines/paper.yaml and seeds.yaml, or
# computed once); `ablation` gives every variant's
# headline metrics across them. Options
# that the BO stage also reads (perception, root, accounting, MPC rows) change only the
# evaluation here; experiments/authors-model.yaml changes the BO's model as well.
pipeline: ../pipelines/paper.yaml
sweep:
  seed: [2024, 1, 2]
  stages.evaluation.params.sim.model:
    - spec
    - {hdv_perception: hdv_conflict}
    - {hdv_root: smallest}
    - {irl_rescale: log_power}
    - {irl_features: weighted}
    - {irl_prediction: unclamped}
    - {irl_stop: euclidean}
    - {svo_features: weighted}
    - {svo_prediction: unclamped}
    - {accounting: authors}
    - {hdv_speed_bound: none}
    - {safety_margin: 1.0e-4}
    - {safety: none}
    - authors-sim
    - {preset: authors-sim, hdv_perception: own_conflict}
    - {preset: authors-sim, hdv_root: global}
    - {preset: authors-sim, irl_rescale: scale}
    - {preset: authors-sim, irl_features: unweighted}
    - {preset: authors-sim, irl_prediction: clamped}
    - {preset: authors-sim, irl_stop: max}
    - {preset: authors-sim, svo_features: unweighted}
    - {preset: authors-sim, svo_prediction: clamped}
    - {preset: authors-sim, accounting: spec}
    - {preset: authors-sim, hdv_speed_bound: lower}
    - {preset: authors-sim, safety_margin: 0}
    - {preset: authors-sim, safety: none}
aggregate:
  ablation:
    kind: ablation_summary
    inputs: {each: fig3}
