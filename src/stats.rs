//! Statistics over training runs, as Agarwal et al. (2021, "Deep Reinforcement Learning at the
//! Edge of the Statistical Precipice", the `rliable` library) recommend reporting them: the
//! interquartile mean with a stratified bootstrap confidence interval, the share of runs that
//! reach a score, the work to a threshold with the runs that never got there counted, and
//! performance profiles with a bootstrap band.
//!
//! A leaf: plain `f64` slices in, plain numbers out, the crate's [`Rng`] for resampling, so the
//! same inputs and seed give the same numbers natively and in wasm32. Every function refuses an
//! empty input and a non-finite value with a [`StatsError`] instead of returning NaN.
//!
//! # Definitions (each checked against NumPy/SciPy in `tests/stats.rs`)
//! - [`mean`]: the arithmetic mean (`numpy.mean`).
//! - [`median`]: the middle value, the mean of the two middle ones for an even count
//!   (`numpy.median`).
//! - [`quantile`]: linear interpolation between order statistics, `x[h]` at `h = q (n - 1)`
//!   (`numpy.quantile`'s default method, Hyndman & Fan's type 7).
//! - [`iqm`]: the interquartile mean exactly as `rliable` computes it, `scipy.stats.trim_mean(x,
//!   0.25)`: sort, drop `floor(n / 4)` values at each end, average the rest. The cut is whole
//!   values, not fractional: with 5 runs the middle 3 are averaged, with 6 runs the middle 4.
//! - [`share_at_least`]: the share of values `>= threshold` (the "share solved", score >= 200).
//! - Performance profile ([`performance_profile`]): for each `tau`, the share of values
//!   strictly greater than `tau` (`rliable`'s `np.mean(scores > tau)`).
//! - [`to_threshold`]: the median of a per-run figure (env steps, CPU seconds) where a run that
//!   never reached the threshold counts as +infinity, not dropped; the median is "not reached"
//!   when the median run did not reach it. Reported with the count that reached it.
//!
//! # Stratified bootstrap
//! The data are strata (tasks, groups), each a slice of per-run scores; a statistic is taken over
//! all strata's values pooled (in stratum order). One bootstrap replicate draws, for each stratum
//! independently, as many run indices as the stratum has, uniformly with replacement, and takes
//! the statistic of the pooled resample (`rliable`'s `StratifiedBootstrap`). The interval is the
//! percentile interval: the [`quantile`]s `(1 - c) / 2` and `1 - (1 - c) / 2` of the replicates
//! for confidence `c`.
//!
//! Seeded resampling ([`Bootstrap`]) draws from `Rng::new(seed)` in this order: replicate by
//! replicate, within a replicate stratum by stratum, within a stratum index by index, each index
//! `rng.below(n_stratum)`. [`bootstrap_ci_with`] and [`performance_profile_with`] take the index
//! sets instead, so an independent implementation can be compared on the very same resamples.

use serde::{Deserialize, Serialize};

use crate::rng::Rng;

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum StatsError {
    #[error("no values to summarise")]
    Empty,
    #[error("value {index} is {value}: statistics need finite numbers")]
    NonFinite { index: usize, value: f64 },
    #[error("{0}")]
    Invalid(String),
}

pub type Result<T> = std::result::Result<T, StatsError>;

/// Most values one call takes (all strata together), most resamples, and most
/// values x resamples: bounds on the work a bad request can ask for.
pub const MAX_VALUES: usize = 1_000_000;
pub const MAX_RESAMPLES: usize = 1_000_000;
const MAX_WORK: usize = 1_000_000_000;

fn check(xs: &[f64]) -> Result<()> {
    if xs.is_empty() {
        return Err(StatsError::Empty);
    }
    if xs.len() > MAX_VALUES {
        return Err(StatsError::Invalid(format!("{} values, at most {MAX_VALUES}", xs.len())));
    }
    match xs.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(StatsError::NonFinite { index, value: xs[index] }),
        None => Ok(()),
    }
}

fn sorted(xs: &[f64]) -> Vec<f64> {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    v
}

pub fn mean(xs: &[f64]) -> Result<f64> {
    check(xs)?;
    Ok(raw_mean(xs))
}

fn raw_mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

pub fn median(xs: &[f64]) -> Result<f64> {
    check(xs)?;
    Ok(sorted_median(&sorted(xs)))
}

fn sorted_median(v: &[f64]) -> f64 {
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

/// The `q`-quantile, `q` in [0, 1] (see the module docs for the interpolation).
pub fn quantile(xs: &[f64], q: f64) -> Result<f64> {
    check(xs)?;
    check_probability("quantile", q)?;
    Ok(sorted_quantile(&sorted(xs), q))
}

fn check_probability(what: &str, q: f64) -> Result<()> {
    if (0.0..=1.0).contains(&q) {
        Ok(())
    } else {
        Err(StatsError::Invalid(format!("{what} must be in [0, 1], got {q}")))
    }
}

fn sorted_quantile(v: &[f64], q: f64) -> f64 {
    let h = q * (v.len() - 1) as f64;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(v.len() - 1);
    let t = h - lo as f64;
    v[lo] + t * (v[hi] - v[lo])
}

/// `scipy.stats.trim_mean(xs, proportion)`: drop `floor(proportion * n)` values at each end.
pub fn trim_mean(xs: &[f64], proportion: f64) -> Result<f64> {
    check(xs)?;
    if !(0.0..0.5).contains(&proportion) {
        return Err(StatsError::Invalid(format!("the proportion cut from each end must be in [0, 0.5), got {proportion}")));
    }
    Ok(sorted_trim_mean(&sorted(xs), proportion))
}

fn sorted_trim_mean(v: &[f64], proportion: f64) -> f64 {
    let cut = (proportion * v.len() as f64) as usize;
    raw_mean(&v[cut..v.len() - cut])
}

/// The interquartile mean (see the module docs).
pub fn iqm(xs: &[f64]) -> Result<f64> {
    trim_mean(xs, 0.25)
}

/// The share of values `>= threshold`.
pub fn share_at_least(xs: &[f64], threshold: f64) -> Result<f64> {
    check(xs)?;
    Ok(raw_share(xs, |x| x >= threshold))
}

fn raw_share(xs: &[f64], keep: impl Fn(f64) -> bool) -> f64 {
    xs.iter().filter(|&&x| keep(x)).count() as f64 / xs.len() as f64
}

/// A statistic the bootstrap can resample.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Statistic {
    Mean,
    Median,
    Iqm,
    /// The share of values `>= threshold`.
    ShareAtLeast(f64),
}

impl Statistic {
    /// On checked, non-empty values; `scratch` is reused for sorting.
    fn of(self, xs: &[f64], scratch: &mut Vec<f64>) -> f64 {
        let mut sort = || {
            scratch.clear();
            scratch.extend_from_slice(xs);
            scratch.sort_by(f64::total_cmp);
        };
        match self {
            Statistic::Mean => raw_mean(xs),
            Statistic::Median => {
                sort();
                sorted_median(scratch)
            }
            Statistic::Iqm => {
                sort();
                sorted_trim_mean(scratch, 0.25)
            }
            Statistic::ShareAtLeast(t) => raw_share(xs, |x| x >= t),
        }
    }
}

/// A point estimate with its percentile bootstrap interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// The statistic of the data themselves.
    pub estimate: f64,
    pub lo: f64,
    pub hi: f64,
    pub confidence: f64,
}

/// Seeded resampling (see the module docs for the order of the draws).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bootstrap {
    pub resamples: usize,
    pub confidence: f64,
    pub seed: u64,
}

impl Default for Bootstrap {
    /// 50 000 resamples (`rliable`'s default for interval estimates), 95 %, seed 0.
    fn default() -> Self {
        Self { resamples: 50_000, confidence: 0.95, seed: 0 }
    }
}

/// Where the resamples' indices come from.
enum Indices<'a> {
    Seeded(Rng, usize),
    /// `[replicate][stratum][draw]`.
    Given(&'a [Vec<Vec<usize>>]),
}

fn check_strata(strata: &[&[f64]]) -> Result<usize> {
    if strata.is_empty() {
        return Err(StatsError::Empty);
    }
    let mut total = 0usize;
    for stratum in strata {
        check(stratum)?;
        total += stratum.len();
    }
    if total > MAX_VALUES {
        return Err(StatsError::Invalid(format!("{total} values, at most {MAX_VALUES}")));
    }
    Ok(total)
}

fn check_confidence(confidence: f64) -> Result<()> {
    if confidence > 0.0 && confidence < 1.0 {
        Ok(())
    } else {
        Err(StatsError::Invalid(format!("the confidence must be in (0, 1), got {confidence}")))
    }
}

fn check_resamples(resamples: usize, total: usize) -> Result<()> {
    if resamples == 0 || resamples > MAX_RESAMPLES {
        return Err(StatsError::Invalid(format!("the resample count must be in 1..={MAX_RESAMPLES}, got {resamples}")));
    }
    if resamples.saturating_mul(total) > MAX_WORK {
        return Err(StatsError::Invalid(format!("{resamples} resamples of {total} values is more work than {MAX_WORK} draws")));
    }
    Ok(())
}

fn check_given(strata: &[&[f64]], given: &[Vec<Vec<usize>>]) -> Result<()> {
    for (b, replicate) in given.iter().enumerate() {
        if replicate.len() != strata.len() {
            return Err(StatsError::Invalid(format!("resample {b} has {} index sets for {} strata", replicate.len(), strata.len())));
        }
        for (s, (set, stratum)) in replicate.iter().zip(strata).enumerate() {
            if set.len() != stratum.len() {
                return Err(StatsError::Invalid(format!("resample {b}, stratum {s}: {} indices for {} values", set.len(), stratum.len())));
            }
            if let Some(&i) = set.iter().find(|&&i| i >= stratum.len()) {
                return Err(StatsError::Invalid(format!("resample {b}, stratum {s}: index {i} past its {} values", stratum.len())));
            }
        }
    }
    Ok(())
}

/// Calls `each` with every replicate's pooled resample, in replicate order.
fn resample(strata: &[&[f64]], total: usize, indices: Indices, each: &mut dyn FnMut(&[f64])) {
    let mut pooled = Vec::with_capacity(total);
    match indices {
        Indices::Seeded(mut rng, resamples) => {
            for _ in 0..resamples {
                pooled.clear();
                for stratum in strata {
                    let n = stratum.len() as u64;
                    pooled.extend((0..n).map(|_| stratum[rng.below(n) as usize]));
                }
                each(&pooled);
            }
        }
        Indices::Given(given) => {
            for replicate in given {
                pooled.clear();
                for (stratum, set) in strata.iter().zip(replicate) {
                    pooled.extend(set.iter().map(|&i| stratum[i]));
                }
                each(&pooled);
            }
        }
    }
}

fn percentile_interval(estimate: f64, replicates: &mut [f64], confidence: f64) -> Interval {
    replicates.sort_by(f64::total_cmp);
    let tail = (1.0 - confidence) / 2.0;
    Interval { estimate, lo: sorted_quantile(replicates, tail), hi: sorted_quantile(replicates, 1.0 - tail), confidence }
}

fn pooled(strata: &[&[f64]]) -> Vec<f64> {
    strata.iter().flat_map(|s| s.iter().copied()).collect()
}

fn check_statistic(statistic: Statistic) -> Result<()> {
    match statistic {
        Statistic::ShareAtLeast(t) if t.is_nan() => Err(StatsError::Invalid("the share's threshold is NaN".into())),
        _ => Ok(()),
    }
}

fn replicates(strata: &[&[f64]], statistic: Statistic, indices: Indices, total: usize) -> Vec<f64> {
    let mut scratch = Vec::with_capacity(total);
    let mut out = Vec::new();
    resample(strata, total, indices, &mut |xs| out.push(statistic.of(xs, &mut scratch)));
    out
}

fn ci(strata: &[&[f64]], statistic: Statistic, indices: Indices, confidence: f64, total: usize) -> Result<Interval> {
    check_statistic(statistic)?;
    let estimate = statistic.of(&pooled(strata), &mut Vec::with_capacity(total));
    let mut replicates = replicates(strata, statistic, indices, total);
    Ok(percentile_interval(estimate, &mut replicates, confidence))
}

/// The seeded bootstrap distribution itself: `statistic` of each resample, in draw order (what
/// [`bootstrap_ci`] takes its quantiles of; `bootstrap.confidence` is not used).
pub fn bootstrap_replicates(strata: &[&[f64]], statistic: Statistic, bootstrap: &Bootstrap) -> Result<Vec<f64>> {
    let total = check_strata(strata)?;
    check_resamples(bootstrap.resamples, total)?;
    check_statistic(statistic)?;
    Ok(replicates(strata, statistic, Indices::Seeded(Rng::new(bootstrap.seed), bootstrap.resamples), total))
}

/// `statistic` of the pooled strata with its stratified percentile bootstrap interval.
pub fn bootstrap_ci(strata: &[&[f64]], statistic: Statistic, bootstrap: &Bootstrap) -> Result<Interval> {
    let total = check_strata(strata)?;
    check_confidence(bootstrap.confidence)?;
    check_resamples(bootstrap.resamples, total)?;
    ci(strata, statistic, Indices::Seeded(Rng::new(bootstrap.seed), bootstrap.resamples), bootstrap.confidence, total)
}

/// As [`bootstrap_ci`], on given resamples: `indices[replicate][stratum]` holds one index into
/// that stratum per value it has.
pub fn bootstrap_ci_with(strata: &[&[f64]], statistic: Statistic, indices: &[Vec<Vec<usize>>], confidence: f64) -> Result<Interval> {
    let total = check_strata(strata)?;
    check_confidence(confidence)?;
    check_resamples(indices.len(), total)?;
    check_given(strata, indices)?;
    ci(strata, statistic, Indices::Given(indices), confidence, total)
}

/// One point of a performance profile: the share of values above `tau`, with its band.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProfilePoint {
    pub tau: f64,
    pub share: Interval,
}

/// Most thresholds one profile takes.
pub const MAX_TAUS: usize = 10_000;

fn profile(strata: &[&[f64]], taus: &[f64], indices: Indices, confidence: f64, total: usize) -> Result<Vec<ProfilePoint>> {
    if taus.is_empty() || taus.len() > MAX_TAUS {
        return Err(StatsError::Invalid(format!("a profile takes 1..={MAX_TAUS} thresholds, got {}", taus.len())));
    }
    if let Some(index) = taus.iter().position(|t| !t.is_finite()) {
        return Err(StatsError::NonFinite { index, value: taus[index] });
    }
    let above = |xs: &[f64], tau: f64| raw_share(xs, |x| x > tau);
    let all = pooled(strata);
    // One set of resamples for every tau, so the band is that of one resampled profile.
    let mut replicates: Vec<Vec<f64>> = vec![Vec::new(); taus.len()];
    resample(strata, total, indices, &mut |xs| {
        for (r, &tau) in replicates.iter_mut().zip(taus) {
            r.push(above(xs, tau));
        }
    });
    Ok(taus
        .iter()
        .zip(&mut replicates)
        .map(|(&tau, r)| ProfilePoint { tau, share: percentile_interval(above(&all, tau), r, confidence) })
        .collect())
}

/// The performance profile of the pooled strata at each `tau`, with stratified bootstrap bands.
pub fn performance_profile(strata: &[&[f64]], taus: &[f64], bootstrap: &Bootstrap) -> Result<Vec<ProfilePoint>> {
    let total = check_strata(strata)?;
    check_confidence(bootstrap.confidence)?;
    check_resamples(bootstrap.resamples, total.saturating_mul(taus.len().max(1)))?;
    profile(strata, taus, Indices::Seeded(Rng::new(bootstrap.seed), bootstrap.resamples), bootstrap.confidence, total)
}

/// As [`performance_profile`], on given resamples (see [`bootstrap_ci_with`]).
pub fn performance_profile_with(strata: &[&[f64]], taus: &[f64], indices: &[Vec<Vec<usize>>], confidence: f64) -> Result<Vec<ProfilePoint>> {
    let total = check_strata(strata)?;
    check_confidence(confidence)?;
    check_resamples(indices.len(), total.saturating_mul(taus.len().max(1)))?;
    check_given(strata, indices)?;
    profile(strata, taus, Indices::Given(indices), confidence, total)
}

/// How many runs reached a threshold, and the median of what it took them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ToThreshold {
    pub runs: usize,
    pub reached: usize,
    /// `None`: the median run did not reach it (the unreached count as +infinity).
    pub median: Option<f64>,
}

/// `values[run]`: what the run took to reach the threshold, `None` if it never did.
pub fn to_threshold(values: &[Option<f64>]) -> Result<ToThreshold> {
    if values.is_empty() {
        return Err(StatsError::Empty);
    }
    let reached: Vec<f64> = values.iter().flatten().copied().collect();
    if let Some(index) = values.iter().position(|v| v.is_some_and(|x| !x.is_finite())) {
        return Err(StatsError::NonFinite { index, value: values[index].unwrap_or_default() });
    }
    let all: Vec<f64> = values.iter().map(|v| v.unwrap_or(f64::INFINITY)).collect();
    let median = sorted_median(&sorted(&all));
    Ok(ToThreshold { runs: values.len(), reached: reached.len(), median: median.is_finite().then_some(median) })
}

/// The first `x` of a curve of `(x, score)` points whose score is `>= threshold`.
pub fn first_reaching(curve: impl IntoIterator<Item = (f64, f64)>, threshold: f64) -> Option<f64> {
    curve.into_iter().find(|&(_, score)| score >= threshold).map(|(x, _)| x)
}
