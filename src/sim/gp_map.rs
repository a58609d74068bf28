//! The paper's weight map (SPEC sec. 7.3, Fig. 2): two GP regressions from `log10 omega_2` to
//! `log10 a_u` and `log10 a_v`; the map is their posterior mean.
use super::map::WeightMap;
use crate::gp::Gp;

/// Posterior means of two GPs, one per CAV weight.
#[derive(Debug, Clone)]
pub struct GpMap {
    pub a_u: Gp,
    pub a_v: Gp,
}

impl WeightMap for GpMap {
    fn log10_cav_weights(&self, log10_hdv: [f64; 2]) -> [f64; 2] {
        [
            self.a_u.predict(&log10_hdv).mean,
            self.a_v.predict(&log10_hdv).mean,
        ]
    }
}
