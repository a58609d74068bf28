//! A run's accounting (SPEC sec. 6 and 9 (f)): what its outcome counts (fuel, D_min, the
//! CAV's exit time) and when it stops, SPEC's or the authors' code's, behind one interface
//! that the stepping kernel (`super::stepping`) calls at fixed points of every step.
use serde::{Deserialize, Serialize};

use crate::float;
use crate::model::{fuel, MpcState, Pair, Scenario};
use crate::simd::{with_widest, Wide, F4};

/// How a run's fuel, end and closest approach are counted (SPEC sec. 6).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Accounting {
    /// Fuel integrated exactly over each step taken, inside the zone only (the exit step up to
    /// the exit time); the run stops when the CAV has left; `D_min` includes the initial state.
    #[default]
    Spec,
    /// The authors' code: fuel starts with one step at `u = 0` from the initial speed, then each
    /// step adds a 1000-point right Riemann sum of the rate from the post-step speed forward
    /// under the applied input; the run (and the CAV's MPC and fuel) goes on until both
    /// vehicles have left or `L_max` steps; `D_min` over the post-step states only.
    Authors,
}

/// Time inside a step of length `dt` at which a coordinate that moves from `z0 < z*` to
/// `z1 >= z*` with end speed `v1` reaches `z*`: the backward interpolation `dt - (z1 - z*)/v1`
/// of SPEC sec. 6, or, where that leaves the step (end speed ~ 0), the exact root of
/// `z0 + v0 t + a t^2/2 = z*`.
pub(super) fn crossing_time(
    dt: f64,
    z0: f64,
    v0: f64,
    a: f64,
    z1: f64,
    v1: f64,
    target: f64,
) -> f64 {
    let tau = dt - (z1 - target) / v1;
    if tau.is_finite() && (0.0..=dt).contains(&tau) {
        return tau;
    }
    // Exact: smallest root in [0, dt] of a/2 t^2 + v0 t + (z0 - target) = 0.
    let c = z0 - target;
    let tau = if a.abs() < 1e-12 {
        -c / v0
    } else {
        let disc = (v0 * v0 - 2.0 * a * c).max(0.0);
        (-v0 + disc.sqrt()) / a
    };
    if tau.is_finite() {
        tau.clamp(0.0, dt)
    } else {
        dt
    }
}

/// What a run has counted so far.
#[derive(Debug, Clone, Copy)]
pub(super) struct Tally {
    pub(super) d_min: f64,
    pub(super) energy: f64,
    /// The CAV's exit time, once it has left: the outcome is settled.
    pub(super) t_f: Option<f64>,
    /// Steps counted in the outcome.
    pub(super) steps: usize,
    /// The authors' fuel sums not yet added to `energy`.
    riemann: RiemannQueue,
}

/// Steps whose fuel is the authors' Riemann sum (speed after the step, input), queued so that
/// four are summed at once across SIMD lanes and then added to the energy in step order: the
/// bits are those of one sum after the other.
#[derive(Debug, Clone, Copy, Default)]
struct RiemannQueue {
    v0: [f64; 4],
    a: [f64; 4],
    n: usize,
}

impl RiemannQueue {
    fn push(&mut self, energy: &mut f64, dt: f64, v0: f64, a: f64) {
        self.v0[self.n] = v0;
        self.a[self.n] = a;
        self.n += 1;
        if self.n == 4 {
            self.flush(energy, dt);
        }
    }

    fn flush(&mut self, energy: &mut f64, dt: f64) {
        if self.n == 0 {
            return;
        }
        let sums = with_widest(RiemannSums(self, dt));
        for e in &sums.0[..self.n] {
            *energy += e;
        }
        *self = RiemannQueue::default();
    }
}

struct RiemannSums<'a>(&'a RiemannQueue, f64);

impl Wide for RiemannSums<'_> {
    type Output = F4;
    #[inline(always)]
    fn run(self) -> F4 {
        let RiemannSums(q, dt) = self;
        fuel::right_riemann_lanes(F4(q.v0), F4(q.a), dt)
    }
}

/// One step just taken: from `from` (relative `x`) at `t0 = k T` to `to` (relative `xn`)
/// under the CAV's clamped input `a1`; `exits` when the CAV left its zone on it.
pub(super) struct Taken {
    pub(super) k: usize,
    pub(super) t0: f64,
    pub(super) from: Pair,
    pub(super) to: Pair,
    pub(super) xn: MpcState,
    pub(super) a1: f64,
    pub(super) exits: bool,
}

/// A run's accounting (SPEC sec. 9 (f)): what its outcome counts and when it stops. The
/// stepping kernel calls it at fixed points of every step; each implementation does its own
/// arithmetic, in the order that fixes the outcome's bits.
pub(super) trait Books: Sync {
    /// The tally before the first step.
    fn start(&self, sc: &Scenario, pair: &Pair) -> Tally;
    /// A step taken while the outcome was open (the CAV inside its zone at its start).
    fn on_open_step(&self, t: &mut Tally, sc: &Scenario, s: &Taken);
    /// Every step taken, open or settled, after [`Books::on_open_step`].
    fn on_step(&self, _t: &mut Tally, _sc: &Scenario, _s: &Taken) {}
    /// Completes the tally once the run is over, before its outcome is read.
    fn settle(&self, _t: &mut Tally, _sc: &Scenario) {}
    /// Whether the run is over after a step, at `pair`; `hdv_too` when a recorded
    /// trajectory goes on until the HDV has left.
    fn done(&self, t: &Tally, sc: &Scenario, pair: &Pair, hdv_too: bool) -> bool;
}

/// SPEC sec. 6: D_min from the initial state on, fuel integrated exactly over the steps
/// inside the zone (the exit step up to the exit time), the run stops at the CAV's exit.
struct SpecBooks;

impl Books for SpecBooks {
    fn start(&self, sc: &Scenario, pair: &Pair) -> Tally {
        Tally {
            d_min: pair.separation(sc),
            energy: 0.0,
            t_f: None,
            steps: 0,
            riemann: RiemannQueue::default(),
        }
    }

    fn on_open_step(&self, t: &mut Tally, sc: &Scenario, s: &Taken) {
        t.d_min = t.d_min.min(float::hypot(s.xn.d1, s.xn.d2));
        t.steps = s.k + 1;
        let c = s.from.cav;
        if s.exits {
            let tau = crossing_time(sc.dt, c.p, c.v, s.a1, s.to.cav.p, s.to.cav.v, sc.length1);
            t.energy += fuel::integral(c.v, s.a1, tau);
            t.t_f = Some(s.t0 + tau);
        } else {
            t.energy += fuel::integral(c.v, s.a1, sc.dt);
        }
    }

    fn done(&self, t: &Tally, sc: &Scenario, pair: &Pair, hdv_too: bool) -> bool {
        t.t_f.is_some() && (!hdv_too || pair.hdv_exited(sc))
    }
}

/// The authors' code: D_min over the post-step states only; fuel starts with one step at
/// `u = 0` from the initial speed, then a right Riemann sum from each post-step speed; fuel,
/// D_min and the run go on until both vehicles have left; `t_f` interpolated as in SPEC.
struct AuthorsBooks;

impl Books for AuthorsBooks {
    fn start(&self, sc: &Scenario, pair: &Pair) -> Tally {
        // `0 + e` is `e`: the first step's sum is queued like the others.
        let mut t = Tally {
            d_min: f64::INFINITY,
            energy: 0.0,
            t_f: None,
            steps: 0,
            riemann: RiemannQueue::default(),
        };
        t.riemann.push(&mut t.energy, sc.dt, pair.cav.v, 0.0);
        t
    }

    fn on_open_step(&self, t: &mut Tally, sc: &Scenario, s: &Taken) {
        if s.exits {
            t.t_f = Some(s.t0 + sc.dt - (s.to.cav.p - sc.length1) / s.to.cav.v);
        }
    }

    fn on_step(&self, t: &mut Tally, sc: &Scenario, s: &Taken) {
        // Fuel from the post-step speed forward, D_min and the run go on until both left.
        t.riemann.push(&mut t.energy, sc.dt, s.to.cav.v, s.a1);
        t.d_min = t.d_min.min(float::hypot(s.xn.d1, s.xn.d2));
        t.steps = s.k + 1;
    }

    fn settle(&self, t: &mut Tally, sc: &Scenario) {
        t.riemann.flush(&mut t.energy, sc.dt);
    }

    fn done(&self, _t: &Tally, sc: &Scenario, pair: &Pair, _hdv_too: bool) -> bool {
        pair.cav_exited(sc) && pair.hdv_exited(sc)
    }
}

/// The books of `accounting`.
pub(super) fn books(accounting: Accounting) -> &'static dyn Books {
    match accounting {
        Accounting::Spec => &SpecBooks,
        Accounting::Authors => &AuthorsBooks,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn queued_riemann_sums_add_up_as_one_after_the_other() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for n in 0..40 {
            let (mut q, mut energy, mut want) = (RiemannQueue::default(), 0.0, 0.0);
            for _ in 0..n {
                let (v, a) = (rng.random_range(0.0..=15.0), rng.random_range(-6.0..=3.0));
                q.push(&mut energy, 0.2, v, a);
                want += fuel::right_riemann(v, a, 0.2);
            }
            q.flush(&mut energy, 0.2);
            assert_eq!(energy.to_bits(), want.to_bits(), "{n} steps");
        }
    }
}
