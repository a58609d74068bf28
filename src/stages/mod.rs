//! Stage kinds: one file per kind (config, output schema, units). The engine in
//! [`crate::pipeline`] runs whatever [`registry`] returns; these files join it to the science.
pub mod bo_grid;
pub mod common;
pub mod evaluate;
pub mod gp_map;
pub mod sample;
pub mod statistics;
pub mod trajectories;

use crate::pipeline::Registry;

/// Every stage kind this binary knows. The `toy_*` kinds are for tests of the engine only.
pub fn registry() -> Registry {
    let mut r = Registry::new();
    crate::pipeline::toy::register(&mut r);
    r.register::<sample::SampleInitialConditions>()
        .register::<sample::SampleScenarios>()
        .register::<bo_grid::BoGrid>()
        .register::<gp_map::GpMapStage>()
        .register::<evaluate::Evaluate>()
        .register::<trajectories::Trajectories>()
        .register::<statistics::Statistics>()
        .register::<statistics::SeedSummary>();
    accept_inputs(&mut r);
    r
}

/// Which kind of stage feeds each input role (checked before anything runs).
fn accept_inputs(r: &mut Registry) {
    r.accept_inputs(
        "bo_grid",
        "initial_conditions",
        &["sample_initial_conditions"],
    )
    .accept_inputs("gp_map", "cells", &["bo_grid"])
    .accept_inputs("evaluate", "scenarios", &["sample_scenarios"])
    .accept_inputs("evaluate", "map", &["gp_map"])
    .accept_inputs("trajectories", "scenarios", &["sample_scenarios"])
    .accept_inputs("trajectories", "map", &["gp_map"])
    .accept_inputs("statistics", "evaluation", &["evaluate"])
    .accept_inputs("seed_summary", "each", &["statistics"]);
}
