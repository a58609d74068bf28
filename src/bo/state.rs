//! The BO run as an ask/tell state machine. State = settings, bounds, seed, observations and
//! per-iteration records; the RNG of iteration `t` is `ChaCha8Rng::seed_from_u64(seed)` on
//! stream `t + 1` (stream 0 draws the initial design), so it needs no stored position and a
//! replay of the observations reproduces every later proposal.
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::acquisition::{log_expected_improvement, log_expected_improvement_gradient};
use super::warp::Warp;
use super::{
    BoError, BoSettings, Incumbent, InitialDesign, OutputWarping, ReturnRule, ScrambledHalton,
    WarpSelection,
};
use crate::float;
use crate::gp::optimize::{minimize_box, BoxOptions};
use crate::gp::{Gp, GpHyperparameters};

/// One evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    pub x: Vec<f64>,
    pub y: f64,
}

/// How a point was chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// One of the `j_init` initial points.
    Initial,
    /// Acquisition step: maximiser of Expected Improvement, or, in the last
    /// `BoSettings::exploit_steps`, minimiser of the lower confidence bound.
    ExpectedImprovement,
    /// Told without being asked (e.g. a replay of a foreign trace).
    External,
}

/// Trace row of one evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationRecord {
    /// 0-based evaluation index.
    pub iteration: usize,
    pub phase: Phase,
    pub x: Vec<f64>,
    pub y: f64,
    /// Hyperparameters of the GP that proposed `x` (EI steps only).
    pub hyperparameters: Option<GpHyperparameters>,
    /// Output warp the GP was fitted under (hyperparameters and incumbent are in its units).
    pub warp: Option<Warp>,
    /// Incumbent value EI improved on, and `ln EI` at `x` (EI steps only).
    pub incumbent: Option<f64>,
    pub log_ei: Option<f64>,
}

/// A proposal waiting for its value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Pending {
    x: Vec<f64>,
    phase: Phase,
    hyperparameters: Option<GpHyperparameters>,
    warp: Option<Warp>,
    incumbent: Option<f64>,
    log_ei: Option<f64>,
}

/// The point a run reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BestPoint {
    /// Index of the evaluation.
    pub iteration: usize,
    pub x: Vec<f64>,
    /// Observed value at `x`.
    pub y: f64,
    /// Posterior mean at `x` of the GP that chose it ([`ReturnRule::BestPosteriorMean`]
    /// only), in that GP's units: those of the output warp if `auto` chose one.
    pub posterior_mean: Option<f64>,
}

/// A Bayesian-optimisation run (see the module header). Serialise it to checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bo {
    settings: BoSettings,
    bounds: Vec<(f64, f64)>,
    seed: u64,
    records: Vec<IterationRecord>,
    pending: Option<Pending>,
}

/// Stream of the GP fitted for [`ReturnRule::BestPosteriorMean`].
const BEST_STREAM: u64 = u64::MAX;

fn rng_for(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

impl Bo {
    /// A new run over the box `bounds` (one `(lower, upper)` per coordinate, 1 to 16 of them).
    pub fn new(settings: BoSettings, bounds: Vec<(f64, f64)>, seed: u64) -> Result<Bo, BoError> {
        settings.validate()?;
        if bounds.is_empty()
            || bounds.len() > 16
            || bounds
                .iter()
                .any(|(l, h)| !(l.is_finite() && h.is_finite() && l < h))
        {
            return Err(BoError::InvalidBounds(format!(
                "{bounds:?}: need 1 to 16 finite (lower, upper) with lower < upper"
            )));
        }
        Ok(Bo {
            settings,
            bounds,
            seed,
            records: Vec::new(),
            pending: None,
        })
    }

    /// Rebuilds a run from recorded evaluations (in order); the next [`Bo::ask`] returns what
    /// the uninterrupted run would have asked.
    pub fn replay(
        settings: BoSettings,
        bounds: Vec<(f64, f64)>,
        seed: u64,
        evaluations: &[Observation],
    ) -> Result<Bo, BoError> {
        let mut bo = Bo::new(settings, bounds, seed)?;
        for o in evaluations {
            bo.tell(o.x.clone(), o.y)?;
        }
        Ok(bo)
    }

    pub fn settings(&self) -> &BoSettings {
        &self.settings
    }
    pub fn bounds(&self) -> &[(f64, f64)] {
        &self.bounds
    }
    pub fn seed(&self) -> u64 {
        self.seed
    }
    /// Evaluations told so far.
    pub fn len(&self) -> usize {
        self.records.len()
    }
    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }
    /// Budget `j_init + j_max`.
    pub fn budget(&self) -> usize {
        self.settings.j_init + self.settings.j_max
    }
    /// Has the run used its budget?
    pub fn is_done(&self) -> bool {
        self.records.len() >= self.budget()
    }
    /// The trace: one record per evaluation.
    pub fn records(&self) -> &[IterationRecord] {
        &self.records
    }
    /// Observations in evaluation order.
    pub fn observations(&self) -> Vec<Observation> {
        self.records
            .iter()
            .map(|r| Observation {
                x: r.x.clone(),
                y: r.y,
            })
            .collect()
    }

    /// The next point to evaluate. Asking again before [`Bo::tell`] returns the same point.
    pub fn ask(&mut self) -> Result<Vec<f64>, BoError> {
        if self.is_done() {
            return Err(BoError::Done(self.records.len()));
        }
        if let Some(p) = &self.pending {
            return Ok(p.x.clone());
        }
        let t = self.records.len();
        let pending = if t < self.settings.j_init {
            Pending {
                x: self.initial_point(t),
                phase: Phase::Initial,
                hyperparameters: None,
                warp: None,
                incumbent: None,
                log_ei: None,
            }
        } else {
            self.propose(t)?
        };
        let x = pending.x.clone();
        self.pending = Some(pending);
        Ok(x)
    }

    /// Records the value `y` at `x` (normally the last asked point).
    pub fn tell(&mut self, x: Vec<f64>, y: f64) -> Result<(), BoError> {
        if x.len() != self.bounds.len()
            || x.iter()
                .zip(&self.bounds)
                .any(|(v, (l, h))| !(v.is_finite() && *l <= *v && *v <= *h))
        {
            return Err(BoError::InvalidObservation(format!(
                "x = {x:?} is not a point of the box {:?}",
                self.bounds
            )));
        }
        if !y.is_finite() {
            return Err(BoError::InvalidObservation(format!(
                "y = {y} at x = {x:?} is not finite"
            )));
        }
        let pending = self.pending.take().filter(|p| p.x == x);
        let iteration = self.records.len();
        let record = match pending {
            Some(p) => IterationRecord {
                iteration,
                phase: p.phase,
                x,
                y,
                hyperparameters: p.hyperparameters,
                warp: p.warp,
                incumbent: p.incumbent,
                log_ei: p.log_ei,
            },
            None => {
                let phase =
                    if iteration < self.settings.j_init && x == self.initial_point(iteration) {
                        Phase::Initial
                    } else {
                        Phase::External
                    };
                IterationRecord {
                    iteration,
                    phase,
                    x,
                    y,
                    hyperparameters: None,
                    warp: None,
                    incumbent: None,
                    log_ei: None,
                }
            }
        };
        self.records.push(record);
        Ok(())
    }

    /// The reported point under `settings.return_rule`.
    pub fn best(&self) -> Result<BestPoint, BoError> {
        if self.records.is_empty() {
            return Err(BoError::NoObservations);
        }
        let argmin = |v: &[f64]| (0..v.len()).fold(0, |b, i| if v[i] < v[b] { i } else { b });
        match self.settings.return_rule {
            ReturnRule::BestObserved => {
                let ys: Vec<f64> = self.records.iter().map(|r| r.y).collect();
                let r = &self.records[argmin(&ys)];
                Ok(BestPoint {
                    iteration: r.iteration,
                    x: r.x.clone(),
                    y: r.y,
                    posterior_mean: None,
                })
            }
            ReturnRule::BestPosteriorMean => {
                let (gp, _, _) = self.fit(&mut rng_for(self.seed, BEST_STREAM))?;
                let means: Vec<f64> = self.records.iter().map(|r| gp.predict(&r.x).mean).collect();
                let i = argmin(&means);
                let r = &self.records[i];
                Ok(BestPoint {
                    iteration: r.iteration,
                    x: r.x.clone(),
                    y: r.y,
                    posterior_mean: Some(means[i]),
                })
            }
        }
    }

    /// Initial point `i` of the seeded design.
    fn initial_point(&self, i: usize) -> Vec<f64> {
        let mut rng = rng_for(self.seed, 0);
        let n = self.settings.j_init;
        let d = self.bounds.len();
        let unit: Vec<Vec<f64>> = match self.settings.initial_design {
            InitialDesign::Uniform => (0..n)
                .map(|_| (0..d).map(|_| rng.random::<f64>()).collect())
                .collect(),
            InitialDesign::LatinHypercube => {
                let mut pts = vec![vec![0.0; d]; n];
                for j in 0..d {
                    let mut strata: Vec<usize> = (0..n).collect();
                    rand::seq::SliceRandom::shuffle(&mut strata[..], &mut rng);
                    for (p, s) in pts.iter_mut().zip(&strata) {
                        p[j] = (*s as f64 + rng.random::<f64>()) / n as f64;
                    }
                }
                pts
            }
        };
        unit[i]
            .iter()
            .zip(&self.bounds)
            .map(|(u, (l, h))| l + (h - l) * u)
            .collect()
    }

    /// GP on the (warped) observations; returns it with the warp and the warped values.
    fn fit(&self, rng: &mut ChaCha8Rng) -> Result<(Gp, Option<Warp>, Vec<f64>), BoError> {
        let x: Vec<Vec<f64>> = self.records.iter().map(|r| r.x.clone()).collect();
        let y: Vec<f64> = self.records.iter().map(|r| r.y).collect();
        let kinds: &[OutputWarping] = match self.settings.output_warping {
            OutputWarping::Auto => &self.settings.auto_warps,
            ref k => std::slice::from_ref(k),
        };
        let mut best: Option<(f64, Gp, Option<Warp>, Vec<f64>)> = None;
        let start = rng.clone();
        for (i, &kind) in kinds.iter().enumerate() {
            // Every candidate sees the same random restarts.
            let mut r = start.clone();
            let warp = Warp::fit_in(
                kind,
                &y,
                (self.settings.warp_lambda_min, super::warp::LAMBDA_RANGE.1),
            );
            if i > 0
                && kinds.contains(&OutputWarping::YeoJohnson)
                && kind == OutputWarping::PowerTransform
                && !matches!(warp, Some(Warp::BoxCox { .. }))
            {
                continue; // same as Yeo-Johnson
            }
            let yw = match &warp {
                Some(w) => w.apply_all(&y),
                None => y.clone(),
            };
            let gp = Gp::fit(&self.settings.gp, &self.bounds, &x, &yw, &mut r)?;
            let fit_score = match self.settings.warp_selection {
                WarpSelection::Evidence => gp.log_marginal_likelihood(),
                WarpSelection::LeaveOneOut => gp
                    .loo_residuals()
                    .iter()
                    .map(|l| {
                        -0.5 * float::ln(2.0 * std::f64::consts::PI * l.variance)
                            - 0.5 * l.residual * l.residual / l.variance
                    })
                    .sum(),
            };
            let evidence = fit_score
                + warp.as_ref().map_or(0.0, |w| {
                    w.log_jacobian(&y)
                        - if kinds.len() > 1 {
                            self.settings.warp_penalty
                                + if matches!(w, Warp::BoxCox { .. }) {
                                    self.settings.box_cox_penalty
                                } else {
                                    0.0
                                }
                        } else {
                            0.0
                        }
                });
            if best.as_ref().is_none_or(|b| evidence > b.0) {
                best = Some((evidence, gp, warp, yw));
            }
            *rng = r;
        }
        let (_, gp, warp, yw) = best.expect("at least one warp candidate");
        Ok((gp, warp, yw))
    }

    /// EI step `t`: fit the GP, score quasi-random candidates by log-EI, refine the best.
    fn propose(&self, t: usize) -> Result<Pending, BoError> {
        let mut rng = rng_for(self.seed, t as u64 + 1);
        let (gp, warp, yw) = self.fit(&mut rng)?;
        let incumbent = match self.settings.incumbent {
            Incumbent::BestObserved => yw.iter().copied().fold(f64::INFINITY, f64::min),
            Incumbent::BestPosteriorMean => self
                .records
                .iter()
                .map(|r| gp.predict(&r.x).mean)
                .fold(f64::INFINITY, f64::min),
        };
        let to_box = |u: &[f64]| -> Vec<f64> {
            u.iter()
                .zip(&self.bounds)
                .map(|(u, (l, h))| l + (h - l) * u)
                .collect()
        };
        // The last `exploit_steps` steps minimise the lower confidence bound instead of
        // maximising EI (see `BoSettings::exploit_steps`).
        let budget_end = self.settings.j_init + self.settings.j_max;
        let exploit = t + self.settings.exploit_steps.min(self.settings.j_max) >= budget_end;
        let beta = self.settings.exploit_beta;
        let score = |x: &[f64]| {
            let p = gp.predict(x);
            if exploit {
                -(p.mean - beta * p.variance.max(0.0).sqrt())
            } else {
                log_expected_improvement(p.mean, p.variance.sqrt(), incumbent)
            }
        };
        // Search region (unit box): all of it, or in the exploitation steps with
        // `exploit_radius > 0` the box of that half-width around the evaluated point of
        // lowest posterior mean.
        let d = self.bounds.len();
        let (region_lo, region_hi) = if exploit && self.settings.exploit_radius > 0.0 {
            let ic = (0..self.records.len())
                .map(|i| (gp.predict(&self.records[i].x).mean, i))
                .fold((f64::INFINITY, 0), |b, m| if m.0 < b.0 { m } else { b })
                .1;
            let r = self.settings.exploit_radius;
            let c: Vec<f64> = (0..d)
                .map(|i| {
                    (self.records[ic].x[i] - self.bounds[i].0)
                        / (self.bounds[i].1 - self.bounds[i].0)
                })
                .collect();
            (
                c.iter().map(|v| (v - r).max(0.0)).collect::<Vec<f64>>(),
                c.iter().map(|v| (v + r).min(1.0)).collect::<Vec<f64>>(),
            )
        } else {
            (vec![0.0; d], vec![1.0; d])
        };
        let halton = ScrambledHalton::new(self.bounds.len(), &mut rng);
        let mut cands: Vec<(f64, Vec<f64>)> = (0..self.settings.candidates as u64)
            .map(|k| {
                let u: Vec<f64> = halton
                    .point(k)
                    .iter()
                    .enumerate()
                    .map(|(i, v)| region_lo[i] + (region_hi[i] - region_lo[i]) * v)
                    .collect();
                let x = to_box(&u);
                (score(&x), x)
            })
            .collect();
        if self.settings.local_candidates > 0 && !(exploit && self.settings.exploit_radius > 0.0) {
            // Centres: the evaluated points of lowest posterior mean.
            let means: Vec<f64> = self.records.iter().map(|r| gp.predict(&r.x).mean).collect();
            let mut order: Vec<usize> = (0..means.len()).collect();
            order.sort_by(|&a, &b| means[a].total_cmp(&means[b]));
            let centres = &order[..self.settings.local_centres.min(order.len())];
            let (ln_a, ln_b) = (
                float::ln(self.settings.local_sd[0]),
                float::ln(self.settings.local_sd[1]),
            );
            let d = self.bounds.len();
            for k in 0..self.settings.local_candidates {
                let c = &self.records[centres[k % centres.len()]].x;
                let sd = float::exp(ln_a + (ln_b - ln_a) * rng.random::<f64>());
                let u: Vec<f64> = (0..d)
                    .map(|i| {
                        let (l, h) = self.bounds[i];
                        let uc = (c[i] - l) / (h - l);
                        (uc + sd * super::benchmark::standard_normal(&mut rng)).clamp(0.0, 1.0)
                    })
                    .collect();
                let x = to_box(&u);
                cands.push((score(&x), x));
            }
        }
        cands.sort_by(|a, b| b.0.total_cmp(&a.0));
        // Starts: the best candidates and the best evaluated point.
        let mut starts: Vec<Vec<f64>> = cands
            .iter()
            .take(self.settings.refine)
            .map(|c| c.1.clone())
            .collect();
        if self.settings.refine > 0 {
            let ys: Vec<f64> = self.records.iter().map(|r| r.y).collect();
            let ib = (0..ys.len()).fold(0, |b, i| if ys[i] < ys[b] { i } else { b });
            starts.push(self.records[ib].x.clone());
        }
        let mut options: Vec<(f64, Vec<f64>)> = Vec::new();
        // Local search in unit-box coordinates, so one tolerance fits every axis.
        let lo: Vec<f64> = self.bounds.iter().map(|b| b.0).collect();
        let span: Vec<f64> = self.bounds.iter().map(|b| b.1 - b.0).collect();
        let d = lo.len();
        let opts = BoxOptions {
            max_iterations: 50,
            gradient_tolerance: 1e-7,
            value_tolerance: 1e-12,
        };
        for s in starts {
            let u0: Vec<f64> = (0..d).map(|i| (s[i] - lo[i]) / span[i]).collect();
            let objective = |u: &[f64], g: &mut [f64]| {
                let x: Vec<f64> = (0..d).map(|i| lo[i] + span[i] * u[i]).collect();
                let p = gp.predict_gradient(&x);
                let (v, grad) = if exploit {
                    let sd = p.variance.max(1e-300).sqrt();
                    let grad: Vec<f64> = (0..d)
                        .map(|i| -(p.d_mean[i] - beta * p.d_variance[i] / (2.0 * sd)))
                        .collect();
                    (-(p.mean - beta * sd), grad)
                } else {
                    log_expected_improvement_gradient(&p, incumbent)
                };
                for i in 0..d {
                    g[i] = -grad[i] * span[i];
                }
                if v.is_finite() {
                    -v
                } else {
                    f64::INFINITY
                }
            };
            let m = minimize_box(objective, &u0, &region_lo, &region_hi, &opts);
            if m.value.is_finite() {
                options.push((-m.value, to_box(&m.x)));
            }
        }
        // The best refined point or candidate that is not (nearly) a repeat of an evaluated
        // point: repeats teach a noise-free model nothing, and a GP that has grown too smooth
        // would otherwise keep proposing its incumbent.
        options.extend(cands);
        options.sort_by(|a, b| b.0.total_cmp(&a.0));
        let min_d2 = self.settings.min_distance * self.settings.min_distance;
        let fresh = |x: &[f64]| {
            self.records.iter().all(|r| {
                let d2: f64 = (0..d).map(|i| ((x[i] - r.x[i]) / span[i]).powi(2)).sum();
                d2 >= min_d2
            })
        };
        let pick = options.iter().position(|o| fresh(&o.1)).unwrap_or(0);
        let (best_v, mut best_x) = options.swap_remove(pick);
        // Clamp against rounding at the box edges.
        for (v, (l, h)) in best_x.iter_mut().zip(&self.bounds) {
            *v = v.clamp(*l, *h);
        }
        let log_ei = if exploit {
            let p = gp.predict(&best_x);
            log_expected_improvement(p.mean, p.variance.sqrt(), incumbent)
        } else {
            best_v
        };
        Ok(Pending {
            x: best_x,
            phase: Phase::ExpectedImprovement,
            hyperparameters: Some(gp.hyperparameters()),
            warp,
            incumbent: Some(incumbent),
            log_ei: Some(log_ei),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bo::benchmark::TestFunction;

    fn small() -> BoSettings {
        BoSettings {
            j_init: 4,
            j_max: 8,
            candidates: 256,
            ..BoSettings::default()
        }
    }

    /// Runs to the end on Branin, returning the trace.
    fn run(bo: &mut Bo) -> Vec<IterationRecord> {
        while !bo.is_done() {
            let x = bo.ask().unwrap();
            let y = TestFunction::Branin.value(&x);
            bo.tell(x, y).unwrap();
        }
        bo.records().to_vec()
    }

    #[test]
    fn a_fixed_seed_gives_the_same_run_and_another_seed_another() {
        let dom = TestFunction::Branin.domain();
        let a = run(&mut Bo::new(small(), dom.clone(), 7).unwrap());
        let b = run(&mut Bo::new(small(), dom.clone(), 7).unwrap());
        let c = run(&mut Bo::new(small(), dom.clone(), 8).unwrap());
        assert_eq!(a, b);
        assert_ne!(a[0].x, c[0].x);
        assert_eq!(a.len(), 12);
        assert!(a[..4]
            .iter()
            .all(|r| r.phase == Phase::Initial && r.hyperparameters.is_none()));
        assert!(a[4..].iter().all(|r| r.phase == Phase::ExpectedImprovement
            && r.hyperparameters.is_some()
            && r.log_ei.is_some()));
        assert!(a
            .iter()
            .all(|r| r.x.iter().zip(&dom).all(|(v, (l, h))| l <= v && v <= h)));
        // No EI proposal repeats an evaluated point (min_distance in the unit box).
        for (k, r) in a.iter().enumerate().skip(4) {
            for q in &a[..k] {
                let d2: f64 = (0..2)
                    .map(|i| ((r.x[i] - q.x[i]) / (dom[i].1 - dom[i].0)).powi(2))
                    .sum();
                assert!(d2.sqrt() >= 1e-3, "record {k} repeats {q:?}");
            }
        }
    }

    #[test]
    fn resuming_from_a_truncated_trace_reproduces_the_uninterrupted_run() {
        let dom = TestFunction::Branin.domain();
        let mut whole = Bo::new(small(), dom.clone(), 3).unwrap();
        let full = run(&mut whole);
        let obs = whole.observations();
        for cut in [2, 4, 5, 9] {
            let mut bo = Bo::replay(small(), dom.clone(), 3, &obs[..cut]).unwrap();
            assert_eq!(
                bo.ask().unwrap(),
                full[cut].x,
                "next proposal after replaying {cut}"
            );
            let rest = run(&mut bo);
            let xs = |r: &[IterationRecord]| r.iter().map(|r| r.x.clone()).collect::<Vec<_>>();
            assert_eq!(xs(&rest), xs(&full), "cut at {cut}");
            assert_eq!(rest[cut..], full[cut..], "records after the cut at {cut}");
        }
    }

    #[test]
    fn local_candidates_and_final_exploitation_keep_resume_exact_and_exploit_the_mean() {
        let settings = BoSettings {
            local_candidates: 64,
            local_centres: 2,
            exploit_steps: 2,
            exploit_beta: 0.0,
            ..small()
        };
        let dom = TestFunction::Branin.domain();
        let mut whole = Bo::new(settings.clone(), dom.clone(), 11).unwrap();
        let full = run(&mut whole);
        let obs = whole.observations();
        for cut in [4, 7, 10, 11] {
            let mut bo = Bo::replay(settings.clone(), dom.clone(), 11, &obs[..cut]).unwrap();
            assert_eq!(run(&mut bo)[cut..], full[cut..], "cut at {cut}");
        }
        // The last step (beta = 0) proposes a point whose posterior mean is no larger than
        // that of any evaluated point or of a dense grid point away from them, under the GP
        // that proposed it (refitted with the same stream; means in that GP's warped units).
        let last = &full[11];
        let mut bo = Bo::replay(settings.clone(), dom.clone(), 11, &obs[..11]).unwrap();
        let (gp, _, _) = bo.fit(&mut rng_for(11, 12)).unwrap();
        assert_eq!(bo.ask().unwrap(), last.x);
        let m = gp.predict(&last.x).mean;
        let span: Vec<f64> = dom.iter().map(|b| b.1 - b.0).collect();
        let mut lowest_grid = f64::INFINITY;
        for i in 0..=60 {
            for j in 0..=60 {
                let x = [
                    dom[0].0 + span[0] * i as f64 / 60.0,
                    dom[1].0 + span[1] * j as f64 / 60.0,
                ];
                lowest_grid = lowest_grid.min(gp.predict(&x).mean);
            }
        }
        let sd = gp.predict(&last.x).variance.max(0.0).sqrt();
        assert!(
            m <= lowest_grid + 1e-6 * (1.0 + lowest_grid.abs()) + sd,
            "exploitation step mean {m} vs grid minimum {lowest_grid}"
        );
        assert!(last.log_ei.is_some_and(|v| !v.is_nan()));
    }

    #[test]
    fn exploitation_trust_region_confines_the_final_proposals_around_the_best_mean() {
        let settings = BoSettings {
            exploit_steps: 2,
            exploit_radius: 0.05,
            ..small()
        };
        let dom = TestFunction::Branin.domain();
        let mut whole = Bo::new(settings.clone(), dom.clone(), 13).unwrap();
        let full = run(&mut whole);
        let obs = whole.observations();
        let span: Vec<f64> = dom.iter().map(|b| b.1 - b.0).collect();
        let mut outside_before = 0;
        for t in 4..12 {
            let bo = Bo::replay(settings.clone(), dom.clone(), 13, &obs[..t]).unwrap();
            let (gp, _, _) = bo.fit(&mut rng_for(13, t as u64 + 1)).unwrap();
            let centre = obs[..t]
                .iter()
                .min_by(|a, b| gp.predict(&a.x).mean.total_cmp(&gp.predict(&b.x).mean))
                .unwrap();
            let far = (0..2)
                .map(|i| ((full[t].x[i] - centre.x[i]) / span[i]).abs())
                .fold(0.0, f64::max);
            if t >= 10 {
                assert!(far <= 0.05 + 1e-12, "step {t}: {far} from the centre");
            } else if far > 0.05 {
                outside_before += 1;
            }
        }
        // The EI steps before are not confined (else the check above proves nothing).
        assert!(outside_before > 0);
        // Resume stays exact.
        let mut bo = Bo::replay(settings, dom, 13, &obs[..10]).unwrap();
        assert_eq!(run(&mut bo)[10..], full[10..]);
    }

    #[test]
    fn new_settings_are_validated_by_name() {
        for (s, field) in [
            (
                BoSettings {
                    local_sd: [0.2, 0.1],
                    ..BoSettings::default()
                },
                "local_sd",
            ),
            (
                BoSettings {
                    local_centres: 0,
                    ..BoSettings::default()
                },
                "local_centres",
            ),
            (
                BoSettings {
                    exploit_beta: -1.0,
                    ..BoSettings::default()
                },
                "exploit_beta",
            ),
            (
                BoSettings {
                    auto_warps: vec![OutputWarping::Auto],
                    ..BoSettings::default()
                },
                "auto_warps",
            ),
            (
                BoSettings {
                    warp_penalty: f64::NAN,
                    ..BoSettings::default()
                },
                "warp_penalty",
            ),
            (
                BoSettings {
                    exploit_radius: 1.5,
                    ..BoSettings::default()
                },
                "exploit_radius",
            ),
            (
                BoSettings {
                    box_cox_penalty: 2e3,
                    ..BoSettings::default()
                },
                "box_cox_penalty",
            ),
        ] {
            let e = s.validate().unwrap_err().to_string();
            assert!(e.contains(field), "{e}");
        }
    }

    #[test]
    fn a_serialised_state_resumes_exactly_with_a_pending_proposal() {
        let dom = TestFunction::Branin.domain();
        let full = run(&mut Bo::new(small(), dom.clone(), 5).unwrap());
        let mut bo = Bo::new(small(), dom, 5).unwrap();
        for _ in 0..6 {
            let x = bo.ask().unwrap();
            let y = TestFunction::Branin.value(&x);
            bo.tell(x, y).unwrap();
        }
        let pending = bo.ask().unwrap();
        let mut back: Bo = serde_json::from_str(&serde_json::to_string(&bo).unwrap()).unwrap();
        assert_eq!(back, bo);
        assert_eq!(back.ask().unwrap(), pending);
        assert_eq!(run(&mut back), full);
    }

    #[test]
    fn auto_warping_picks_the_log_for_an_exponential_objective() {
        // ln f is linear, so the Box-Cox (lambda ~ 0) GP explains the data far better than
        // a GP on f itself; both selection criteria must see it.
        for sel in [WarpSelection::Evidence, WarpSelection::LeaveOneOut] {
            let settings = BoSettings {
                j_init: 12,
                j_max: 1,
                warp_selection: sel,
                ..BoSettings::default()
            };
            let mut bo = Bo::new(settings, vec![(0.0, 1.0), (0.0, 1.0)], 4).unwrap();
            while !bo.is_done() {
                let x = bo.ask().unwrap();
                let y = float::exp(4.0 * x[0] + 3.0 * x[1]);
                bo.tell(x, y).unwrap();
            }
            match bo.records()[12].warp {
                Some(Warp::BoxCox { lambda, .. }) => {
                    assert!(lambda.abs() < 0.2, "{sel:?}: lambda {lambda}")
                }
                ref other => panic!("{sel:?}: expected Box-Cox, got {other:?}"),
            }
        }
    }

    #[test]
    fn box_cox_penalty_hands_a_narrow_box_cox_win_to_yeo_johnson_but_not_a_wide_one() {
        // Same exponential data as above: Box-Cox beats Yeo-Johnson by some margin m > 0.
        // A penalty far above m must hand the step to another warp; a penalty of 0 must not.
        let run_with = |penalty: f64| {
            let settings = BoSettings {
                j_init: 12,
                j_max: 1,
                box_cox_penalty: penalty,
                ..BoSettings::default()
            };
            let mut bo = Bo::new(settings, vec![(0.0, 1.0), (0.0, 1.0)], 4).unwrap();
            while !bo.is_done() {
                let x = bo.ask().unwrap();
                let y = float::exp(4.0 * x[0] + 3.0 * x[1]);
                bo.tell(x, y).unwrap();
            }
            bo.records()[12].warp
        };
        assert!(matches!(run_with(0.0), Some(Warp::BoxCox { .. })));
        assert!(
            !matches!(run_with(1e3), Some(Warp::BoxCox { .. })),
            "{:?}",
            run_with(1e3)
        );
    }

    type Objective = Box<dyn Fn(&[f64]) -> f64>;

    #[test]
    fn degenerate_objectives_and_other_dimensions_run_to_the_end() {
        // Constant values, a huge outlier, negative values, 1-D and 3-D boxes.
        let cases: Vec<(Vec<(f64, f64)>, Objective)> = vec![
            (vec![(0.0, 1.0), (0.0, 1.0)], Box::new(|_| 7.0)),
            (
                vec![(0.0, 1.0), (0.0, 1.0)],
                Box::new(|x| if x[0] > 0.9 { 1e12 } else { x[1] }),
            ),
            (vec![(-1.0, 1.0)], Box::new(|x| (x[0] - 0.3).powi(2) - 5.0)),
            (
                vec![(-1.0, 1.0); 3],
                Box::new(|x| x.iter().map(|v| v * v).sum()),
            ),
        ];
        for (k, (dom, f)) in cases.into_iter().enumerate() {
            let mut bo = Bo::new(small(), dom, 1).unwrap();
            while !bo.is_done() {
                let x = bo.ask().unwrap();
                let y = f(&x);
                bo.tell(x, y).unwrap();
            }
            let best = bo.best().unwrap();
            let min_y = bo
                .records()
                .iter()
                .map(|r| r.y)
                .fold(f64::INFINITY, f64::min);
            assert!(
                best.y.is_finite() && (k == 0 || best.y < min_y + 1.0),
                "case {k}: {best:?}"
            );
        }
        // The 1-D quadratic is found to within 0.05 in 12 evaluations.
        let mut bo = Bo::new(small(), vec![(-1.0, 1.0)], 2).unwrap();
        while !bo.is_done() {
            let x = bo.ask().unwrap();
            let y = (x[0] - 0.3).powi(2);
            bo.tell(x, y).unwrap();
        }
        assert!(
            bo.records().iter().any(|r| (r.x[0] - 0.3).abs() < 0.05),
            "{:?}",
            bo.records()
        );
    }

    #[test]
    fn regression_over_smooth_gp_kept_proposing_its_incumbent_on_branin_seed_0() {
        // Before `min_distance`, seed 0 re-evaluated the corner (10, 0) 22 times (regret 10.6).
        let f = TestFunction::Branin;
        let mut bo = Bo::new(BoSettings::default(), f.domain(), 0).unwrap();
        while !bo.is_done() {
            let x = bo.ask().unwrap();
            let y = f.value(&x);
            bo.tell(x, y).unwrap();
        }
        let r = bo.records();
        let repeats = (1..r.len())
            .filter(|&k| r[..k].iter().any(|q| q.x == r[k].x))
            .count();
        assert_eq!(repeats, 0);
        let regret = r
            .iter()
            .map(|q| f.value(&q.x))
            .fold(f64::INFINITY, f64::min)
            - f.optimum();
        assert!(regret < 0.1, "regret {regret}");
    }

    #[test]
    fn bad_calls_are_errors() {
        let dom = TestFunction::Branin.domain();
        let mut bo = Bo::new(
            BoSettings {
                j_init: 1,
                j_max: 0,
                ..BoSettings::default()
            },
            dom.clone(),
            0,
        )
        .unwrap();
        assert!(matches!(bo.best(), Err(BoError::NoObservations)));
        assert!(bo.tell(vec![20.0, 1.0], 1.0).is_err());
        assert!(bo.tell(vec![1.0], 1.0).is_err());
        assert!(bo.tell(vec![1.0, 1.0], f64::NAN).is_err());
        let x = bo.ask().unwrap();
        bo.tell(x, 3.0).unwrap();
        assert!(matches!(bo.ask(), Err(BoError::Done(1))));
        assert!(Bo::new(BoSettings::default(), vec![(1.0, 0.0)], 0).is_err());
        assert!(Bo::new(BoSettings::default(), vec![], 0).is_err());
    }

    #[test]
    fn best_posterior_mean_rule_is_robust_to_noise_on_average() {
        // f = 2 |x|^2 observed with noise sd 0.3 at 40 random points: the lowest observation is
        // often a lucky draw; the lowest posterior mean is closer to the true minimiser.
        let true_f = |x: &[f64]| 2.0 * (x[0] * x[0] + x[1] * x[1]);
        let mut sums = [0.0; 2];
        for seed in 0..10 {
            for (k, rule) in [ReturnRule::BestObserved, ReturnRule::BestPosteriorMean]
                .into_iter()
                .enumerate()
            {
                let settings = BoSettings {
                    return_rule: rule,
                    j_init: 40,
                    j_max: 0,
                    ..BoSettings::default()
                };
                let mut bo = Bo::new(settings, vec![(-1.0, 1.0), (-1.0, 1.0)], seed).unwrap();
                let mut rng = rng_for(seed, 77);
                while !bo.is_done() {
                    let x = bo.ask().unwrap();
                    let y = true_f(&x) + 0.3 * crate::bo::benchmark::standard_normal(&mut rng);
                    bo.tell(x, y).unwrap();
                }
                let best = bo.best().unwrap();
                assert_eq!(
                    best.posterior_mean.is_some(),
                    rule == ReturnRule::BestPosteriorMean
                );
                assert!(bo.records().iter().any(|r| r.x == best.x && r.y == best.y));
                sums[k] += true_f(&best.x);
            }
        }
        assert!(
            sums[1] < sums[0],
            "mean true f: best observed {}, best posterior mean {}",
            sums[0] / 10.0,
            sums[1] / 10.0
        );
    }
}
