//! The human's predicted action (SPEC sec. 3) at several states at once, one state per SIMD
//! lane, for the estimators' predictions over their window (SPEC sec. 4), which are most of
//! an evaluation's closed loop outside the MPC. Every lane does the scalar code's operations
//! (`super`) in the same order; `acos` and `sincos` are the same calls (`crate::float`), made
//! lane by lane, and `ln` and `cbrt` the same functions over lanes (`simd`). A lane outside the
//! common cases (the cubic's one real root, or its three distinct ones, all finite, and a
//! finite candidate) is recomputed by the scalar code, so each lane's bits are the scalar
//! result's.
use super::{predicted_action, HumanWeights, Root};
use crate::float;
use crate::model::{MpcState, Scenario};
use crate::simd::cbrt::cbrt;
use crate::simd::{Lane, Mask};

/// `MpcState` of every lane.
#[derive(Debug, Clone, Copy)]
pub(crate) struct States<L> {
    pub d1: L,
    pub v1: L,
    pub d2: L,
    pub v2: L,
}

#[cfg(test)]
impl<L: Lane> States<L> {
    /// `xs` in the lanes (at most `L::N`; the lanes past them repeat the first state).
    fn of(xs: &[MpcState]) -> Self {
        let lane = |f: fn(&MpcState) -> f64| {
            let mut v = L::splat(xs.first().map_or(0.0, f));
            for (i, x) in xs.iter().take(L::N).enumerate() {
                v.set(i, f(x));
            }
            v
        };
        States {
            d1: lane(|x| x.d1),
            v1: lane(|x| x.v1),
            d2: lane(|x| x.d2),
            v2: lane(|x| x.v2),
        }
    }
}

/// `super::OneStep` of every lane (`c`, `t`, the weights and `v_max` are shared).
struct OneStep<L> {
    a: L,
    b: L,
    c: f64,
    t: f64,
    v2: L,
    v_max: f64,
    w: HumanWeights,
}

impl<L: Lane> OneStep<L> {
    #[inline(always)]
    fn new(sc: &Scenario, x: &States<L>, w: &HumanWeights) -> Self {
        let t = sc.dt;
        OneStep {
            a: x.d1 + x.v1 * t,
            b: x.d2 + x.v2 * t,
            c: 0.5 * t * t,
            t,
            v2: x.v2,
            v_max: sc.v_max,
            w: *w,
        }
    }

    #[inline(always)]
    fn j2(&self, u: L) -> L {
        let y = self.b + u * self.c;
        let dv = self.v2 + u * self.t - self.v_max;
        let r2 = self.a * self.a + y * y;
        let barrier = L::select(
            r2.gt(L::splat(0.0)),
            float::ln(r2) * -self.w.s,
            L::splat(f64::INFINITY),
        );
        u * self.w.h_u * u + dv * self.w.h_v * dv + barrier
    }

    #[inline(always)]
    fn j2_is_finite(&self, u: L) -> L {
        let y = self.b + u * self.c;
        let r2 = self.a * self.a + y * y;
        L::select(r2.gt(L::splat(0.0)), L::splat(0.0), L::splat(f64::INFINITY))
    }

    /// The action whose next distance is the root `y` of the cubic, polished.
    #[inline(always)]
    fn to_u(&self, c3: f64, c2: L, c1: L, c0: L, y: L) -> L {
        (polish(c3, c2, c1, c0, y) - self.b) / self.c
    }

    /// The cubic's coefficients below the shared leading one `p`.
    #[inline(always)]
    fn cubic(&self) -> (f64, [L; 3]) {
        let HumanWeights { h_u, h_v, s } = self.w;
        let alpha = 2.0 * (h_u + h_v * self.t * self.t);
        let p = alpha / self.c;
        let q = (self.v2 - self.v_max) * (2.0 * h_v * self.t) - self.b * alpha / self.c;
        let a2 = self.a * self.a;
        (p, [q, a2 * p - L::splat(2.0 * s * self.c), q * a2])
    }
}

/// `x == 0` per lane (false for NaN).
#[inline(always)]
fn is_zero<L: Lane>(x: L) -> L::M {
    x.ge(L::splat(0.0)) & x.le(L::splat(0.0))
}

/// `super::polish` in every lane: a lane stops where the scalar loop breaks.
#[inline(always)]
fn polish<L: Lane>(c3: f64, c2: L, c1: L, c0: L, mut y: L) -> L {
    let f = |y: L| ((y * c3 + c2) * y + c1) * y + c0;
    let mut fy = f(y);
    let mut going = L::M::splat(true);
    for _ in 0..4 {
        let df = (y * (3.0 * c3) + c2 * 2.0) * y + c1;
        going = going & !(is_zero(df) | is_zero(fy));
        if !going.any() {
            break;
        }
        let next = y - fy / df;
        let fnext = f(next);
        // `fnext.is_nan() || |fnext| >= |fy|`: NaN is not >= itself.
        going = going & fnext.ge(fnext) & !fnext.abs().ge(fy.abs());
        y = L::select(going, next, y);
        fy = L::select(going, fnext, fy);
    }
    y
}

/// The predicted action of the human with weights `w` from each of `xs` (one per lane, at
/// most `L::N`; missing lanes repeat the first state): [`predicted_action`] of each.
#[cfg(test)]
pub(crate) fn predicted_actions<L: Lane>(
    sc: &Scenario,
    xs: &[MpcState],
    w: &HumanWeights,
    root: Root,
    clamped: bool,
) -> L {
    predicted_actions_of(sc, &States::of(xs), xs, w, root, clamped)
}

/// [`predicted_actions`] with `xs` already in the lanes of `x` (the estimators gather their
/// window once per update, not once per iteration).
#[inline(always)]
pub(crate) fn predicted_actions_of<L: Lane>(
    sc: &Scenario,
    x: &States<L>,
    xs: &[MpcState],
    w: &HumanWeights,
    root: Root,
    clamped: bool,
) -> L {
    let scalar = |x: &MpcState| predicted_action(sc, x, w, root, clamped);
    let mut out = L::splat(0.0);
    let curvature = w.h_u + sc.dt * sc.dt * w.h_v;
    let lanes = xs.len().min(L::N);
    if curvature.is_nan() || curvature <= 0.0 || lanes == 0 {
        for (i, x) in xs.iter().take(lanes).enumerate() {
            out.set(i, scalar(x));
        }
        return out;
    }
    let prob = OneStep::new(sc, x, w);
    let (c3, [c2, c1, c0]) = prob.cubic();
    let (u, found) = if c3 == 0.0 {
        (L::splat(0.0), L::M::splat(false))
    } else {
        best_response(&prob, root, c3, c2, c1, c0)
    };
    let u = if clamped {
        // `Vehicle::clamp_accel` at the HDV's speed (`u` is finite where it is used).
        let lo = L::splat(sc.a_min)
            .max(-x.v2 / sc.dt)
            .min(L::splat(sc.a_max));
        let u = L::select(u.lt(lo), lo, u);
        L::select(u.gt(L::splat(sc.a_max)), L::splat(sc.a_max), u)
    } else {
        u
    };
    for (i, x) in xs.iter().take(lanes).enumerate() {
        out.set(i, if found.test(i) { u.get(i) } else { scalar(x) });
    }
    out
}

/// `super::best_response_with` past the curvature check, with `c3 != 0`, and the mask of the
/// lanes where it found the scalar code's answer.
#[inline(always)]
fn best_response<L: Lane>(
    prob: &OneStep<L>,
    root: Root,
    c3: f64,
    c2: L,
    c1: L,
    c0: L,
) -> (L, L::M) {
    // `super::cubic_roots_unpolished` on the monic cubic.
    let (b, c, d) = (c2 / c3, c1 / c3, c0 / c3);
    let shift = b / 3.0;
    let p = c - b * shift;
    let q = (b * 2.0 * b / 27.0 - c / 3.0) * b + d;
    let disc = q * 0.25 * q + p * p * p / 27.0;
    let one = disc.gt(L::splat(0.0));
    let three = !one & !is_zero(p);
    let m = (-p / 3.0).sqrt() * 2.0;
    let arg = q * 3.0 / (p * m);
    let root3 = cbrt(L::select(one, q.abs() * 0.5 + disc.sqrt(), L::splat(1.0)));
    let zero = L::splat(0.0);
    let big = L::select(one, -q.signum() * root3, zero);
    let (mut sin, mut cos) = (zero, zero);
    if three.any() {
        for i in 0..L::N {
            if three.test(i) {
                let (s, c) = float::sincos(float::acos(arg.get(i).clamp(-1.0, 1.0)) / 3.0);
                sin.set(i, s);
                cos.set(i, c);
            }
        }
    }
    let small = L::select(is_zero(big), zero, -p / (big * 3.0));
    let single = big + small - shift;
    let half_sqrt3 = 0.5 * 3f64.sqrt();
    let largest = m * cos - shift;
    let middle = m * (cos * -0.5 + sin * half_sqrt3) - shift;
    let smallest = m * (cos * -0.5 - sin * half_sqrt3) - shift;
    let finite = b.is_finite() & c.is_finite() & d.is_finite();
    let one = finite & one & single.is_finite();
    let three = finite & three & largest.is_finite() & middle.is_finite() & smallest.is_finite();
    if root == Root::Smallest {
        let inf = L::splat(f64::INFINITY);
        let y = L::select(
            three,
            inf.min(largest).min(middle).min(smallest),
            inf.min(single),
        );
        let u = prob.to_u(c3, c2, c1, c0, y);
        let ok = u.is_finite() & prob.j2_is_finite(u).is_finite();
        return (u, (one | three) & ok);
    }
    // The outer roots compete where there are three; a single root is the minimiser.
    let ua = prob.to_u(c3, c2, c1, c0, L::select(three, largest, single));
    let ja = L::select(three, prob.j2(ua), prob.j2_is_finite(ua));
    let a_ok = ua.is_finite() & ja.is_finite();
    if !three.any() {
        return (ua, one & a_ok);
    }
    let ub = prob.to_u(c3, c2, c1, c0, smallest);
    let jb = prob.j2(ub);
    let b_wins = three & ub.is_finite() & jb.is_finite() & (!a_ok | jb.lt(ja));
    (
        L::select(b_wins, ub, ua),
        (one & a_ok) | (three & (a_ok | b_wins)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hdv::Root;
    use crate::simd::F4;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// States and weights as the estimators see them, with a share of extreme and degenerate
    /// ones (stopped cars, zero weights, the conflict point itself).
    fn case(rng: &mut ChaCha8Rng) -> (MpcState, HumanWeights) {
        let pick = |rng: &mut ChaCha8Rng, lo: f64, hi: f64, special: &[f64]| {
            if rng.random_bool(0.1) {
                special[rng.random_range(0..special.len())]
            } else {
                rng.random_range(lo..=hi)
            }
        };
        let x = MpcState {
            d1: pick(rng, -60.0, 50.0, &[0.0, -1e-9, 1e-300]),
            v1: pick(rng, 0.0, 15.0, &[0.0, 1e-9]),
            d2: pick(rng, -60.0, 50.0, &[0.0, -0.0, 1e-12]),
            v2: pick(rng, 0.0, 15.0, &[0.0, 1e-9, 30.0]),
        };
        let lw = |rng: &mut ChaCha8Rng| {
            if rng.random_bool(0.05) {
                [0.0, 1e-300, 1e300, f64::MIN_POSITIVE][rng.random_range(0..4)]
            } else {
                float::pow(10f64, rng.random_range(-3.0..=3.0))
            }
        };
        let w = HumanWeights {
            h_u: lw(rng),
            h_v: lw(rng),
            s: lw(rng),
        };
        (x, w)
    }

    #[test]
    fn lanes_give_the_scalar_bits_on_random_and_degenerate_states() {
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(41);
        let mut checked = 0;
        for _ in 0..20_000 {
            let (_, w) = case(&mut rng);
            let n = rng.random_range(1..=4);
            let xs: Vec<MpcState> = (0..n).map(|_| case(&mut rng).0).collect();
            for root in [Root::Global, Root::Smallest] {
                for clamped in [true, false] {
                    let got: F4 = predicted_actions(&sc, &xs, &w, root, clamped);
                    for (i, x) in xs.iter().enumerate() {
                        let want = predicted_action(&sc, x, &w, root, clamped);
                        assert_eq!(
                            got.get(i).to_bits(),
                            want.to_bits(),
                            "{x:?} {w:?} {root:?} clamped {clamped}"
                        );
                        checked += 1;
                    }
                }
            }
        }
        assert!(checked > 100_000);
        // The lanes themselves answered most of these, not the scalar fallback.
        let mut lanes_found = 0;
        for _ in 0..1_000 {
            let (_, w) = case(&mut rng);
            let xs: Vec<MpcState> = (0..4).map(|_| case(&mut rng).0).collect();
            let lane = |f: fn(&MpcState) -> f64| F4(std::array::from_fn(|i| f(&xs[i])));
            let x = States {
                d1: lane(|x| x.d1),
                v1: lane(|x| x.v1),
                d2: lane(|x| x.d2),
                v2: lane(|x| x.v2),
            };
            let prob = OneStep::new(&sc, &x, &w);
            let (c3, [c2, c1, c0]) = prob.cubic();
            if c3 != 0.0 && w.h_u + sc.dt * sc.dt * w.h_v > 0.0 {
                let (_, found) = best_response(&prob, Root::Global, c3, c2, c1, c0);
                lanes_found += (0..4).filter(|&i| found.test(i)).count();
            }
        }
        assert!(lanes_found > 3_000, "{lanes_found} of 4000 lanes");
    }

    #[test]
    fn one_lane_is_the_scalar_code() {
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..5_000 {
            let (x, w) = case(&mut rng);
            let got: f64 = predicted_actions(&sc, &[x], &w, Root::Global, true);
            assert_eq!(
                got.to_bits(),
                crate::hdv::respond_with(&sc, &x, &w, Root::Global).to_bits()
            );
        }
    }
}
