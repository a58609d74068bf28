//! Stage kinds: one file per kind (config, output schema, units). The engine in
//! [`crate::pipeline`] runs whatever [`registry`] returns; these files join it to the science.
pub mod bo_grid;
pub mod common;
pub mod evaluate;
pub mod fig3;
pub mod gp_map;
pub mod sample;
pub mod statistics;
pub mod trajectories;
pub mod weight_table;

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
        .register::<statistics::SeedSummary>()
        .register::<statistics::AblationSummary>()
        .register::<fig3::Fig3Comparison>()
        .register::<weight_table::WeightTable>();
    r
}
