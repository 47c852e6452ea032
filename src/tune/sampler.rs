//! Samplers: where the next trial goes, given the trials so far.
//!
//! - Random search: every parameter drawn independently from its distribution (log-uniform on a
//!   log scale).
//! - The tree-structured Parzen estimator of Bergstra, Bardenet, Bengio & Kégl, "Algorithms for
//!   Hyper-Parameter Optimization" (NeurIPS 2011), with the choices of Optuna's default
//!   `TPESampler` (independent per parameter):
//!   1. Until `n_startup_trials` trials have finished (complete or pruned), sample at random.
//!   2. Rank the finished trials, best first: complete ones by value, then pruned ones by how far
//!      they got and their last value. The best `γ(n) = min(⌈0.1·n⌉, 25)` form the good group,
//!      the rest the bad group.
//!   3. Per parameter, fit a Parzen estimator to each group: l(x) to the good trials' values, g(x)
//!      to the bad ones'. A numeric parameter's estimator is a mixture of normals truncated to its
//!      range (in the logarithm for log scales), one per observation plus a prior (centre of the
//!      range, width of the range, weight `prior_weight`); each observation's bandwidth is the
//!      larger gap to its sorted neighbours, clipped to [range / min(100, 1 + n), range] (the
//!      paper's adaptive Parzen estimator with hyperopt's and Optuna's "magic clip"). Observation
//!      weights are 1 for the 25 most recent trials of a group and ramp up linearly from 1/n
//!      before them. A categorical's estimator is the weighted counts plus `prior_weight / K`.
//!   4. Draw `n_ei_candidates` values from l and keep the one with the largest l(x)/g(x), the
//!      expected-improvement maximiser under the TPE model.
//!
//!   Integers are searched as reals widened by half a step each side and rounded.

use serde::{Deserialize, Serialize};

use super::{Dimension, Dist, Params, Space, Trial, TrialState};
use crate::rng::Rng;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Sampler {
    Random,
    Tpe(TpeConfig),
}

/// Optuna's defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TpeConfig {
    pub n_startup_trials: usize,
    pub n_ei_candidates: usize,
    pub prior_weight: f64,
}

impl Default for TpeConfig {
    fn default() -> Self {
        Self { n_startup_trials: 10, n_ei_candidates: 24, prior_weight: 1.0 }
    }
}

impl Sampler {
    pub fn tpe() -> Self {
        Sampler::Tpe(TpeConfig::default())
    }

    pub fn name(&self) -> &'static str {
        match self {
            Sampler::Random => "random",
            Sampler::Tpe(_) => "tpe",
        }
    }

    /// The parameters of a new trial; `history` may hold running trials (they are ignored).
    pub fn sample(&self, space: &Space, history: &[Trial], rng: &mut Rng) -> Params {
        match self {
            Sampler::Random => space.iter().map(|d| (d.name.clone(), sample_uniform(&d.dist, rng))).collect(),
            Sampler::Tpe(config) => sample_tpe(config, space, history, rng),
        }
    }
}

fn sample_uniform(dist: &Dist, rng: &mut Rng) -> serde_json::Value {
    match dist {
        Dist::Categorical { values } => values[rng.below(values.len() as u64) as usize].clone(),
        Dist::Int { low, high, log: false } => rng.range_i64(*low, high.saturating_add(1)).into(),
        _ => {
            let (a, b) = dist.internal_range().expect("numeric");
            dist.value_at_coordinate(rng.uniform_f64(a, b))
        }
    }
}

/// Optuna's `default_gamma`: the size of the good group among `n` finished trials.
pub fn good_group_size(n: usize) -> usize {
    n.div_ceil(10).min(25)
}

/// Optuna's `default_weights`: 1 for the last 25 observations, a ramp from 1/n before them.
fn observation_weights(n: usize) -> Vec<f64> {
    if n < 25 {
        return vec![1.0; n];
    }
    let ramp = n - 25;
    let mut w: Vec<f64> = (0..ramp)
        .map(|i| if ramp == 1 { 1.0 / n as f64 } else { 1.0 / n as f64 + (1.0 - 1.0 / n as f64) * i as f64 / (ramp - 1) as f64 })
        .collect();
    w.extend(std::iter::repeat_n(1.0, 25));
    w
}

/// The finished trials, best first (see the module doc, step 2).
fn ranked(history: &[Trial]) -> Vec<&Trial> {
    let mut finished: Vec<&Trial> = history
        .iter()
        .filter(|t| match t.state {
            TrialState::Complete => t.value.is_some_and(f64::is_finite),
            TrialState::Pruned => !t.intermediate.is_empty(),
            _ => false,
        })
        .collect();
    let key = |t: &Trial| -> (u8, f64, f64) {
        match t.state {
            TrialState::Complete => (0, -t.value.unwrap_or(f64::NEG_INFINITY), 0.0),
            _ => {
                let last = t.intermediate.last().expect("pruned trials in the ranking have a curve");
                let v = if last.value.is_nan() { f64::NEG_INFINITY } else { last.value };
                (1, -(last.step as f64), -v)
            }
        }
    };
    finished.sort_by(|x, y| {
        let (kx, ky) = (key(x), key(y));
        kx.0.cmp(&ky.0).then(kx.1.total_cmp(&ky.1)).then(kx.2.total_cmp(&ky.2)).then(x.number.cmp(&y.number))
    });
    finished
}

fn sample_tpe(config: &TpeConfig, space: &Space, history: &[Trial], rng: &mut Rng) -> Params {
    let ranked = ranked(history);
    if ranked.len() < config.n_startup_trials.max(1) {
        return Sampler::Random.sample(space, history, rng);
    }
    let n_good = good_group_size(ranked.len());
    let mut good: Vec<&Trial> = ranked[..n_good].to_vec();
    let mut bad: Vec<&Trial> = ranked[n_good..].to_vec();
    // Weights follow recency, so each group is taken in trial order.
    good.sort_by_key(|t| t.number);
    bad.sort_by_key(|t| t.number);
    space.iter().map(|d| (d.name.clone(), sample_dimension(config, d, &good, &bad, rng))).collect()
}

fn sample_dimension(config: &TpeConfig, dim: &Dimension, good: &[&Trial], bad: &[&Trial], rng: &mut Rng) -> serde_json::Value {
    let observed = |group: &[&Trial]| -> Vec<serde_json::Value> {
        group.iter().filter_map(|t| t.params.get(&dim.name)).filter(|v| dim.dist.contains(v)).cloned().collect()
    };
    let (good, bad) = (observed(good), observed(bad));
    let n_candidates = config.n_ei_candidates.max(1);
    if let Dist::Categorical { values } = &dim.dist {
        let probs = |obs: &[serde_json::Value]| -> Vec<f64> {
            let mut p = vec![config.prior_weight / values.len() as f64; values.len()];
            for (v, w) in obs.iter().zip(observation_weights(obs.len())) {
                p[dim.dist.index_of(v).expect("observations are in the dist")] += w;
            }
            let total: f64 = p.iter().sum();
            p.iter().map(|x| x / total).collect()
        };
        let (l, g) = (probs(&good), probs(&bad));
        let best = (0..n_candidates)
            .map(|_| pick(&l, rng))
            .map(|i| (i, libm::log(l[i]) - libm::log(g[i])))
            .fold(None::<(usize, f64)>, |best, c| if best.is_none_or(|b| c.1 > b.1) { Some(c) } else { best })
            .expect("at least one candidate");
        return values[best.0].clone();
    }
    let (a, b) = dim.dist.internal_range().expect("numeric");
    let coords = |obs: &[serde_json::Value]| -> Vec<f64> { obs.iter().filter_map(|v| dim.dist.coordinate_of(v)).collect() };
    let l = Parzen::fit(&coords(&good), a, b, config.prior_weight);
    let g = Parzen::fit(&coords(&bad), a, b, config.prior_weight);
    let best = (0..n_candidates)
        .map(|_| l.sample(rng))
        .map(|x| (x, l.log_pdf(x) - g.log_pdf(x)))
        .fold(None::<(f64, f64)>, |best, c| if best.is_none_or(|b| c.1 > b.1) { Some(c) } else { best })
        .expect("at least one candidate");
    dim.dist.value_at_coordinate(best.0)
}

/// An index drawn with probabilities `p` (summing to 1).
fn pick(p: &[f64], rng: &mut Rng) -> usize {
    let u = rng.unit_f64();
    let mut acc = 0.0;
    for (i, x) in p.iter().enumerate() {
        acc += x;
        if u < acc {
            return i;
        }
    }
    p.len() - 1
}

/// A weighted mixture of normals truncated to `[low, high]`.
struct Parzen {
    mus: Vec<f64>,
    sigmas: Vec<f64>,
    weights: Vec<f64>,
    /// ln of each component's mass inside the range.
    log_mass: Vec<f64>,
    low: f64,
    high: f64,
}

fn normal_cdf(z: f64) -> f64 {
    0.5 * libm::erfc(-z / core::f64::consts::SQRT_2)
}

impl Parzen {
    fn fit(observations: &[f64], low: f64, high: f64, prior_weight: f64) -> Self {
        let width = high - low;
        let mut components: Vec<(f64, f64, bool)> = observations.iter().zip(observation_weights(observations.len())).map(|(&m, w)| (m, w, false)).collect();
        components.push((0.5 * (low + high), prior_weight, true));
        components.sort_by(|x, y| x.0.total_cmp(&y.0));
        let n = components.len();
        let min_sigma = width / (100f64).min(1.0 + n as f64);
        let mut mus = Vec::with_capacity(n);
        let mut sigmas = Vec::with_capacity(n);
        let mut weights = Vec::with_capacity(n);
        for i in 0..n {
            let (mu, w, prior) = components[i];
            let left = (i > 0).then(|| mu - components[i - 1].0);
            let right = (i + 1 < n).then(|| components[i + 1].0 - mu);
            let gap = match (left, right) {
                (Some(l), Some(r)) => l.max(r),
                (Some(g), None) | (None, Some(g)) => g,
                (None, None) => width,
            };
            let sigma = if prior { width } else { gap.clamp(min_sigma, width) };
            mus.push(mu);
            sigmas.push(sigma);
            weights.push(w);
        }
        let total: f64 = weights.iter().sum();
        weights.iter_mut().for_each(|w| *w /= total);
        let log_mass = mus
            .iter()
            .zip(&sigmas)
            .map(|(&m, &s)| libm::log((normal_cdf((high - m) / s) - normal_cdf((low - m) / s)).max(1e-300)))
            .collect();
        Self { mus, sigmas, weights, log_mass, low, high }
    }

    fn log_pdf(&self, x: f64) -> f64 {
        let terms: Vec<f64> = (0..self.mus.len())
            .map(|k| {
                let z = (x - self.mus[k]) / self.sigmas[k];
                libm::log(self.weights[k]) - 0.5 * z * z - libm::log(self.sigmas[k] * (core::f64::consts::TAU).sqrt()) - self.log_mass[k]
            })
            .collect();
        let top = terms.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        top + libm::log(terms.iter().map(|t| libm::exp(t - top)).sum::<f64>())
    }

    fn sample(&self, rng: &mut Rng) -> f64 {
        let k = pick(&self.weights, rng);
        // Every component's centre lies in the range, so at least about half its draws land inside.
        for _ in 0..64 {
            let x = self.mus[k] + self.sigmas[k] * standard_normal(rng);
            if (self.low..=self.high).contains(&x) {
                return x;
            }
        }
        self.mus[k].clamp(self.low, self.high)
    }
}

/// Box–Muller in double precision (`libm`, so identical natively and in wasm).
fn standard_normal(rng: &mut Rng) -> f64 {
    let u1 = 1.0 - rng.unit_f64();
    let u2 = rng.unit_f64();
    libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(core::f64::consts::TAU * u2)
}
