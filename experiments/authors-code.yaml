# The settings of the authors' Julia code (SPEC sec. 8): BO initial conditions on the 3^4 grid
# of p in {0, 5, 10} m and v in {0, 5, 10} m/s, 10 + 40 BO evaluations per cell, and 2000
# evaluation scenarios. Everything else (the model departures of SPEC sec. 9) stays ours.
pipeline: ../pipelines/paper.yaml
set:
  stages.initial_conditions.params.design: grid
  stages.initial_conditions.params.p_levels: [0, 5, 10]
  stages.initial_conditions.params.v_levels: [0, 5, 10]
  stages.bo.params.bo.j_init: 10
  stages.bo.params.bo.j_max: 40
  stages.scenarios.params.n: 2000
