//! Observed and predicted features of the human (SPEC sec. 4, paper eq. 7-9):
//! `f = [u2^2, (v2' - v_max)^2, -ln(d1'^2 + d2'^2)]`, unweighted. The prediction replaces the
//! observed `u2` by the clamped best response under the current estimate, from `x_k`, and
//! keeps the observed `d1'`.
use serde::{Deserialize, Serialize};

use super::window::MAX_WINDOW;
use crate::float;
use crate::hdv::lanes::States;
use crate::hdv::{self, HumanWeights, Root};
use crate::model::MpcState;
use crate::model::Scenario;
use crate::simd::{with_widest, Lane, Wide, F4};

/// How an estimator's features enter its step (SPEC sec. 4).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Weighting {
    /// Unweighted features (paper eq. 7-9, SPEC).
    #[default]
    Unweighted,
    /// Features multiplied by the current weights (the authors' code). For IRL that is
    /// `theta_i <- theta_i + eta theta_i (f_pred_i - f_obs_i)`; for SVO the features are
    /// `[cot phi (f_u + f_v), s f_d]`.
    Weighted,
}

/// Whether the estimators' predicted human action is clamped as the vehicle clamps it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Prediction {
    /// Clamped to the acceleration bounds and `v' >= 0` (SPEC).
    #[default]
    Clamped,
    /// The unclamped best response (the authors' code).
    Unclamped,
}

/// One observed step of the human: state `x`, its applied acceleration `u2`, next state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    pub x: MpcState,
    pub u2: f64,
    pub next: MpcState,
}

impl Default for Transition {
    fn default() -> Self {
        let x = MpcState {
            d1: 0.0,
            v1: 0.0,
            d2: 0.0,
            v2: 0.0,
        };
        Transition {
            x,
            u2: 0.0,
            next: x,
        }
    }
}

/// Feature vector `[u^2, (v2' - v_max)^2, -ln(d1'^2 + d2'^2)]`.
pub type Features = [f64; 3];

/// The features of one transition per lane.
#[inline(always)]
fn features<L: Lane>(sc: &Scenario, u2: L, v2_next: L, d1_next: L, d2_next: L) -> [L; 3] {
    let dv = v2_next - sc.v_max;
    [
        u2 * u2,
        dv * dv,
        -float::ln(d1_next * d1_next + d2_next * d2_next),
    ]
}

/// Features had the human applied `u` from the state whose `v2`, `d2` are given, with the
/// CAV's `d1'` where it was observed, one transition per lane.
#[inline(always)]
fn with_action<L: Lane>(sc: &Scenario, v2: L, d2: L, d1_next: L, u: L) -> [L; 3] {
    let t = sc.dt;
    let v2_next = v2 + u * t;
    let d2_next = d2 + v2 * t + u * (0.5 * t * t);
    features(sc, u, v2_next, d1_next, d2_next)
}

impl Transition {
    /// Features of what the human did.
    pub fn observed(&self, sc: &Scenario) -> Features {
        let n = &self.next;
        features(sc, self.u2, n.v2, n.d1, n.d2)
    }

    /// Features of what a human with weights `w` would have done from `x`.
    pub fn predicted(&self, sc: &Scenario, w: &HumanWeights) -> Features {
        self.predicted_by(sc, w, Predictor::default())
    }

    /// [`Transition::predicted`] with the human's root and the clamp that `p` picks.
    pub fn predicted_by(&self, sc: &Scenario, w: &HumanWeights, p: Predictor) -> Features {
        let clamped = p.prediction == Prediction::Clamped;
        self.with_action(sc, hdv::predicted_action(sc, &self.x, w, p.root, clamped))
    }

    /// Features had the human applied `u` from `x` (the CAV where it was observed).
    fn with_action(&self, sc: &Scenario, u: f64) -> Features {
        with_action(sc, self.x.v2, self.x.d2, self.next.d1, u)
    }
}

/// How an estimator predicts the human's action: which root of its cubic, clamped or not.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Predictor {
    pub root: Root,
    pub prediction: Prediction,
}

/// A window's transitions four at a time in the lanes of an `F4` (the lanes past the last
/// transition repeat it), gathered once per estimator update: the estimator predicts over
/// them at every one of its iterations.
#[derive(Debug)]
pub struct Gathered {
    chunks: [Chunk; MAX_WINDOW / 4],
    len: usize,
}

#[derive(Debug, Clone, Copy)]
struct Chunk {
    x: States<F4>,
    d1_next: F4,
    xs: [MpcState; 4],
}

impl Gathered {
    /// The transitions of `ts` (at most [`MAX_WINDOW`]), in their order.
    pub fn of<'a>(ts: impl Iterator<Item = &'a Transition>) -> Self {
        let first = Transition::default();
        let empty = Chunk::of(&[&first]);
        let mut g = Gathered {
            chunks: [empty; MAX_WINDOW / 4],
            len: 0,
        };
        let mut chunk = [&first; 4];
        let mut n = 0;
        for t in ts.take(MAX_WINDOW) {
            chunk[n % 4] = t;
            n += 1;
            if n % 4 == 0 {
                g.chunks[n / 4 - 1] = Chunk::of(&chunk);
            }
        }
        if n % 4 != 0 {
            g.chunks[n / 4] = Chunk::of(&chunk[..n % 4]);
        }
        g.len = n;
        g
    }
}

impl Chunk {
    fn of(ts: &[&Transition]) -> Self {
        let t: [&Transition; 4] = std::array::from_fn(|i| ts[i.min(ts.len() - 1)]);
        let xs = t.map(|t| t.x);
        Chunk {
            x: States {
                d1: F4(xs.map(|x| x.d1)),
                v1: F4(xs.map(|x| x.v1)),
                d2: F4(xs.map(|x| x.d2)),
                v2: F4(xs.map(|x| x.v2)),
            },
            d1_next: F4(t.map(|t| t.next.d1)),
            xs,
        }
    }
}

/// Mean predicted features under `w`: the predicted actions and features of four transitions
/// at a time across SIMD lanes (`hdv::lanes`, the scalar bits), summed in the transitions'
/// order.
pub fn mean_predicted(sc: &Scenario, w: &HumanWeights, p: Predictor, g: &Gathered) -> Features {
    with_widest(PredictedFeatures { sc, g, w, p }).mean()
}

/// The sum of the predicted features of a gathered window, compiled for the widest
/// instruction set.
struct PredictedFeatures<'a> {
    sc: &'a Scenario,
    g: &'a Gathered,
    w: &'a HumanWeights,
    p: Predictor,
}

impl Wide for PredictedFeatures<'_> {
    type Output = Mean;
    #[inline(always)]
    fn run(self) -> Mean {
        let clamped = self.p.prediction == Prediction::Clamped;
        let mut sum = Mean::default();
        let len = self.g.len;
        for (c, chunk) in self.g.chunks[..len.div_ceil(4)].iter().enumerate() {
            let n = (len - 4 * c).min(4);
            let u = hdv::lanes::predicted_actions_of(
                self.sc,
                &chunk.x,
                &chunk.xs[..n],
                self.w,
                self.p.root,
                clamped,
            );
            let f = with_action(self.sc, chunk.x.v2, chunk.x.d2, chunk.d1_next, u);
            for i in 0..n {
                sum.add(f.map(|v| v.get(i)));
            }
        }
        sum
    }
}

/// Mean of feature vectors, summed in the order they come (zeros if none).
pub(super) fn mean(fs: impl Iterator<Item = Features>) -> Features {
    let mut sum = Mean::default();
    fs.for_each(|f| sum.add(f));
    sum.mean()
}

/// A running mean of feature vectors, summed in the order they come.
#[derive(Default)]
struct Mean {
    sum: Features,
    n: usize,
}

impl Mean {
    fn add(&mut self, f: Features) {
        for (s, f) in self.sum.iter_mut().zip(f) {
            *s += f;
        }
        self.n += 1;
    }

    /// Zeros if nothing was added.
    fn mean(&self) -> Features {
        if self.n > 0 {
            self.sum.map(|s| s / self.n as f64)
        } else {
            self.sum
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Windows of random transitions, each predicted alone with the scalar code and summed in
    /// order: the lanes' mean (on the dispatched path) has the same bits.
    #[test]
    fn mean_predicted_has_the_bits_of_the_scalar_predictions() {
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let state = |rng: &mut ChaCha8Rng| MpcState {
            d1: rng.random_range(-60.0..=50.0),
            v1: rng.random_range(0.0..=15.0),
            d2: rng.random_range(-60.0..=50.0),
            v2: rng.random_range(0.0..=15.0),
        };
        for _ in 0..2_000 {
            let ts: Vec<Transition> = (0..rng.random_range(0..=23))
                .map(|_| Transition {
                    x: state(&mut rng),
                    u2: rng.random_range(-6.0..=3.0),
                    next: state(&mut rng),
                })
                .collect();
            let lw = |rng: &mut ChaCha8Rng| float::pow(10f64, rng.random_range(-3.0..=3.0));
            let w = HumanWeights {
                h_u: lw(&mut rng),
                h_v: lw(&mut rng),
                s: lw(&mut rng),
            };
            for root in [Root::Global, Root::Smallest] {
                for prediction in [Prediction::Clamped, Prediction::Unclamped] {
                    let p = Predictor { root, prediction };
                    let got = mean_predicted(&sc, &w, p, &Gathered::of(ts.iter()));
                    let want = mean(ts.iter().map(|t| t.predicted_by(&sc, &w, p)));
                    assert_eq!(
                        got.map(f64::to_bits),
                        want.map(f64::to_bits),
                        "{ts:?} {w:?}"
                    );
                }
            }
        }
    }
}
