//! `lunar_lab::stats` against NumPy and SciPy: `tests/fixtures/stats.json` holds inputs and the
//! figures `tools/stats/make_fixtures.py` computed for them (mean, median, quantiles, IQM as
//! `scipy.stats.trim_mean(x, 0.25)`, bootstrap intervals on index sets NumPy drew, performance
//! profiles, steps to a threshold, and the exact bootstrap distributions of small cases). Every
//! figure must agree within the fixture's tolerance (1e-6). Also run in wasm, so both builds are
//! held to the same figures.

use lunar_lab::stats::{self, Bootstrap, Statistic, StatsError};
use serde::Deserialize;
use wasm_bindgen_test::wasm_bindgen_test;

#[derive(Deserialize)]
struct Fixture {
    tolerance: f64,
    samples: Vec<Sample>,
    bootstrap: Vec<BootstrapCase>,
    profiles: Vec<ProfileCase>,
    to_threshold: Vec<ThresholdCase>,
    ideal_bootstrap: Vec<IdealCase>,
}

#[derive(Deserialize)]
struct Sample {
    name: String,
    values: Vec<f64>,
    mean: f64,
    median: f64,
    iqm: f64,
    trim_mean_0_1: f64,
    quantiles: Vec<(f64, f64)>,
    share_at_least_200: f64,
}

#[derive(Deserialize)]
struct Expected {
    estimate: f64,
    lo: f64,
    hi: f64,
}

#[derive(Deserialize)]
struct BootstrapCase {
    name: String,
    strata: Vec<Vec<f64>>,
    confidence: f64,
    indices: Vec<Vec<Vec<usize>>>,
    intervals: std::collections::BTreeMap<String, Expected>,
}

#[derive(Deserialize)]
struct ProfilePoint {
    tau: f64,
    #[serde(flatten)]
    share: Expected,
}

#[derive(Deserialize)]
struct ProfileCase {
    name: String,
    strata: Vec<Vec<f64>>,
    confidence: f64,
    indices: Vec<Vec<Vec<usize>>>,
    points: Vec<ProfilePoint>,
}

#[derive(Deserialize)]
struct ThresholdCase {
    values: Vec<Option<f64>>,
    runs: usize,
    reached: usize,
    median: Option<f64>,
}

#[derive(Deserialize)]
struct IdealCase {
    name: String,
    strata: Vec<Vec<f64>>,
    statistic: String,
    resamples: usize,
    confidence: f64,
    atoms: Vec<(f64, f64)>,
    eps: f64,
    lo_within: (f64, f64),
    hi_within: (f64, f64),
}

fn fixture() -> Fixture {
    let fixture: Fixture = serde_json::from_str(include_str!("fixtures/stats.json")).unwrap();
    assert!(fixture.tolerance <= 1e-6);
    fixture
}

fn close(what: &str, got: f64, expected: f64, tolerance: f64) {
    assert!((got - expected).abs() <= tolerance, "{what}: {got} vs NumPy/SciPy {expected}");
}

fn strata(s: &[Vec<f64>]) -> Vec<&[f64]> {
    s.iter().map(Vec::as_slice).collect()
}

fn statistic(name: &str) -> Statistic {
    match name {
        "mean" => Statistic::Mean,
        "median" => Statistic::Median,
        "iqm" => Statistic::Iqm,
        "share_at_least_200" => Statistic::ShareAtLeast(200.0),
        other => panic!("the fixture names an unknown statistic `{other}`"),
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn point_statistics_match_numpy_and_scipy() {
    let f = fixture();
    let tol = f.tolerance;
    assert!(f.samples.len() >= 8);
    for s in &f.samples {
        let x = &s.values;
        close(&format!("{}: mean", s.name), stats::mean(x).unwrap(), s.mean, tol);
        close(&format!("{}: median", s.name), stats::median(x).unwrap(), s.median, tol);
        close(&format!("{}: IQM", s.name), stats::iqm(x).unwrap(), s.iqm, tol);
        close(&format!("{}: trim_mean 0.1", s.name), stats::trim_mean(x, 0.1).unwrap(), s.trim_mean_0_1, tol);
        close(&format!("{}: share >= 200", s.name), stats::share_at_least(x, 200.0).unwrap(), s.share_at_least_200, tol);
        for &(q, expected) in &s.quantiles {
            close(&format!("{}: quantile {q}", s.name), stats::quantile(x, q).unwrap(), expected, tol);
        }
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn bootstrap_intervals_on_numpys_resamples_match() {
    let f = fixture();
    for case in &f.bootstrap {
        assert_eq!(case.intervals.len(), 4, "{}", case.name);
        for (name, expected) in &case.intervals {
            let got = stats::bootstrap_ci_with(&strata(&case.strata), statistic(name), &case.indices, case.confidence).unwrap();
            let what = format!("{} / {name}", case.name);
            close(&format!("{what}: estimate"), got.estimate, expected.estimate, f.tolerance);
            close(&format!("{what}: lo"), got.lo, expected.lo, f.tolerance);
            close(&format!("{what}: hi"), got.hi, expected.hi, f.tolerance);
            assert_eq!(got.confidence, case.confidence);
        }
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn performance_profiles_on_numpys_resamples_match() {
    let f = fixture();
    for case in &f.profiles {
        let taus: Vec<f64> = case.points.iter().map(|p| p.tau).collect();
        let got = stats::performance_profile_with(&strata(&case.strata), &taus, &case.indices, case.confidence).unwrap();
        assert_eq!(got.len(), case.points.len());
        for (g, e) in got.iter().zip(&case.points) {
            let what = format!("{} at tau {}", case.name, e.tau);
            assert_eq!(g.tau, e.tau);
            close(&format!("{what}: share"), g.share.estimate, e.share.estimate, f.tolerance);
            close(&format!("{what}: lo"), g.share.lo, e.share.lo, f.tolerance);
            close(&format!("{what}: hi"), g.share.hi, e.share.hi, f.tolerance);
        }
        // A profile never rises with tau.
        assert!(got.windows(2).all(|w| w[1].share.estimate <= w[0].share.estimate), "{}", case.name);
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn steps_to_threshold_count_the_runs_that_never_reached_it() {
    let f = fixture();
    for case in &f.to_threshold {
        let got = stats::to_threshold(&case.values).unwrap();
        assert_eq!((got.runs, got.reached), (case.runs, case.reached), "{:?}", case.values);
        match (got.median, case.median) {
            (Some(g), Some(e)) => close(&format!("{:?}", case.values), g, e, f.tolerance),
            (g, e) => assert_eq!(g, e, "median of {:?} (None: not reached)", case.values),
        }
    }
    assert_eq!(stats::first_reaching([(1.0, 10.0), (2.0, 200.0), (3.0, 250.0)], 200.0), Some(2.0));
    assert_eq!(stats::first_reaching([(1.0, 10.0), (2.0, 199.9)], 200.0), None);
}

/// Rust's own seeded bootstrap draws the resampling distribution NumPy enumerated exactly: its
/// empirical CDF stays within the DKW bound of the exact one (a one-in-a-billion miss for a correct
/// sampler), and so its interval ends lie between the exact quantiles at the tails -/+ that bound.
#[wasm_bindgen_test(unsupported = test)]
fn the_seeded_bootstrap_converges_to_the_exact_bootstrap_distribution() {
    let f = fixture();
    for case in &f.ideal_bootstrap {
        let bootstrap = Bootstrap { resamples: case.resamples, confidence: case.confidence, seed: 17 };
        let strata = strata(&case.strata);
        let mut replicates = stats::bootstrap_replicates(&strata, statistic(&case.statistic), &bootstrap).unwrap();
        replicates.sort_by(f64::total_cmp);
        let n = replicates.len() as f64;
        let mut worst = 0.0f64;
        let mut previous_cdf = 0.0;
        for &(atom, cdf) in &case.atoms {
            // The empirical CDF just below and at the atom, against the exact one's two sides.
            let below = replicates.partition_point(|&r| r < atom - 1e-9) as f64 / n;
            let at = replicates.partition_point(|&r| r <= atom + 1e-9) as f64 / n;
            worst = worst.max((below - previous_cdf).abs()).max((at - cdf).abs());
            previous_cdf = cdf;
        }
        assert!(worst <= case.eps, "{}: sup |F_B - F| = {worst} > {}", case.name, case.eps);
        let ci = stats::bootstrap_ci(&strata, statistic(&case.statistic), &bootstrap).unwrap();
        assert!(case.lo_within.0 - 1e-9 <= ci.lo && ci.lo <= case.lo_within.1 + 1e-9, "{}: lo {} not in {:?}", case.name, ci.lo, case.lo_within);
        assert!(case.hi_within.0 - 1e-9 <= ci.hi && ci.hi <= case.hi_within.1 + 1e-9, "{}: hi {} not in {:?}", case.name, ci.hi, case.hi_within);
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn the_seeded_bootstrap_depends_on_its_seed_alone() {
    let five = [-20.0, 150.0, 210.0, 230.0, 260.0];
    let b = Bootstrap { resamples: 2000, ..Bootstrap::default() };
    let a1 = stats::bootstrap_ci(&[&five], Statistic::Iqm, &b).unwrap();
    let a2 = stats::bootstrap_ci(&[&five], Statistic::Iqm, &b).unwrap();
    let other = stats::bootstrap_ci(&[&five], Statistic::Iqm, &Bootstrap { seed: 1, ..b }).unwrap();
    assert_eq!(a1, a2);
    assert_ne!((a1.lo, a1.hi), (other.lo, other.hi));
    assert!(a1.lo <= a1.estimate && a1.estimate <= a1.hi);
    // Profiles are seeded the same way.
    let taus = [0.0, 100.0, 200.0];
    assert_eq!(stats::performance_profile(&[&five], &taus, &b).unwrap(), stats::performance_profile(&[&five], &taus, &b).unwrap());
}

#[wasm_bindgen_test(unsupported = test)]
fn empty_and_non_finite_inputs_are_errors() {
    assert_eq!(stats::mean(&[]), Err(StatsError::Empty));
    assert_eq!(stats::iqm(&[]), Err(StatsError::Empty));
    assert_eq!(stats::median(&[]), Err(StatsError::Empty));
    assert!(matches!(stats::median(&[1.0, f64::NAN]), Err(StatsError::NonFinite { index: 1, .. })));
    assert!(matches!(stats::iqm(&[f64::INFINITY]), Err(StatsError::NonFinite { index: 0, .. })));
    assert!(matches!(stats::quantile(&[1.0], 1.5), Err(StatsError::Invalid(_))));
    assert!(matches!(stats::quantile(&[1.0], f64::NAN), Err(StatsError::Invalid(_))));
    assert!(matches!(stats::trim_mean(&[1.0], 0.5), Err(StatsError::Invalid(_))));
    let b = Bootstrap::default();
    assert_eq!(stats::bootstrap_ci(&[], Statistic::Mean, &b), Err(StatsError::Empty));
    assert_eq!(stats::bootstrap_ci(&[&[1.0][..], &[]], Statistic::Mean, &b), Err(StatsError::Empty));
    assert!(matches!(stats::bootstrap_ci(&[&[1.0, f64::NAN]], Statistic::Mean, &b), Err(StatsError::NonFinite { .. })));
    assert!(matches!(stats::bootstrap_ci(&[&[1.0]], Statistic::ShareAtLeast(f64::NAN), &b), Err(StatsError::Invalid(_))));
    for bad in [Bootstrap { resamples: 0, ..b }, Bootstrap { resamples: usize::MAX, ..b }, Bootstrap { confidence: 1.0, ..b }, Bootstrap { confidence: f64::NAN, ..b }] {
        assert!(matches!(stats::bootstrap_ci(&[&[1.0, 2.0]], Statistic::Mean, &bad), Err(StatsError::Invalid(_))), "{bad:?}");
    }
    assert!(matches!(stats::performance_profile(&[&[1.0]], &[], &b), Err(StatsError::Invalid(_))));
    assert!(matches!(stats::performance_profile(&[&[1.0]], &[f64::NAN], &b), Err(StatsError::NonFinite { .. })));
    assert_eq!(stats::to_threshold(&[]), Err(StatsError::Empty));
    assert!(matches!(stats::to_threshold(&[Some(f64::NAN)]), Err(StatsError::NonFinite { .. })));
    // Given index sets that do not fit the strata are refused, not indexed out of bounds.
    let data: [&[f64]; 1] = [&[1.0, 2.0]];
    assert!(matches!(stats::bootstrap_ci_with(&data, Statistic::Mean, &[vec![vec![0, 2]]], 0.95), Err(StatsError::Invalid(_))));
    assert!(matches!(stats::bootstrap_ci_with(&data, Statistic::Mean, &[vec![vec![0]]], 0.95), Err(StatsError::Invalid(_))));
    assert!(matches!(stats::bootstrap_ci_with(&data, Statistic::Mean, &[vec![]], 0.95), Err(StatsError::Invalid(_))));
    assert!(matches!(stats::bootstrap_ci_with(&data, Statistic::Mean, &[], 0.95), Err(StatsError::Invalid(_))));
}

#[wasm_bindgen_test(unsupported = test)]
fn a_single_run_has_a_zero_width_interval() {
    let ci = stats::bootstrap_ci(&[&[42.5]], Statistic::Iqm, &Bootstrap { resamples: 100, ..Bootstrap::default() }).unwrap();
    assert_eq!((ci.estimate, ci.lo, ci.hi), (42.5, 42.5, 42.5));
    assert_eq!(stats::to_threshold(&[None]).unwrap().median, None);
}
