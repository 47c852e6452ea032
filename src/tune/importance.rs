//! How much each parameter seems to matter: a rank statistic per parameter between its values and
//! the objective of the complete trials.
//!
//! - An ordered parameter (a real or integer range, or a categorical whose values are all
//!   numbers, such as batch sizes or discounts): Spearman's ρ, the correlation of the ranks of
//!   the parameter's values and of the objectives (tied values share their mean rank). Its sign
//!   says which way is better: ρ > 0, larger values went with larger returns.
//! - An unordered categorical (activations, layer lists, booleans): the correlation ratio η of
//!   the objectives' ranks grouped by the parameter's value, √(between-group sum of squares /
//!   total sum of squares), from 0 (every value does as well) to 1 (the value decides the rank).
//!   For two values η is |ρ| with the values coded 0 and 1, so both measures read on one scale.
//!
//! Rank statistics, because returns are heavy-tailed (one diverged trial at −2000 would swamp a
//! linear correlation) and a log-scaled parameter ranks the same as its logarithm. They are
//! marginal: a parameter that matters only together with another may show little. Pruned,
//! failed and running trials have no objective and do not count.

use serde::Serialize;
use serde_json::Value;

use super::{Dist, Space, Trial, TrialState};

/// Fewer complete trials than this give no figure (a correlation of two points is ±1).
pub const MIN_TRIALS: usize = 3;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Measure {
    Spearman,
    CorrelationRatio,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Importance {
    pub name: String,
    pub measure: Measure,
    /// ρ in [−1, 1] or η in [0, 1]; `None` with fewer than [`MIN_TRIALS`] complete trials or when
    /// the parameter took a single value among them.
    pub value: Option<f64>,
    /// The complete trials it is computed over.
    pub trials: usize,
}

/// One figure per dimension of `space`, in its order.
pub fn importance(space: &Space, trials: &[Trial]) -> Vec<Importance> {
    let complete: Vec<&Trial> = trials.iter().filter(|t| t.state == TrialState::Complete && t.value.is_some_and(f64::is_finite)).collect();
    space
        .iter()
        .map(|d| {
            let pairs: Vec<(&Value, f64)> = complete.iter().filter_map(|t| Some((t.params.get(&d.name)?, t.value?))).collect();
            let ordered = match &d.dist {
                Dist::Categorical { values } => values.iter().all(Value::is_number),
                _ => true,
            };
            let enough = pairs.len() >= MIN_TRIALS;
            let objective_ranks = ranks(&pairs.iter().map(|p| p.1).collect::<Vec<_>>());
            let (measure, value) = if ordered {
                let xs: Vec<f64> = pairs.iter().map(|p| p.0.as_f64().unwrap_or(f64::NAN)).collect();
                (Measure::Spearman, if enough { pearson(&ranks(&xs), &objective_ranks) } else { None })
            } else {
                let groups: Vec<&Value> = pairs.iter().map(|p| p.0).collect();
                (Measure::CorrelationRatio, if enough { correlation_ratio(&groups, &objective_ranks) } else { None })
            };
            Importance { name: d.name.clone(), measure, value, trials: pairs.len() }
        })
        .collect()
}

/// Ranks 1..=n, ties sharing their mean rank.
pub fn ranks(xs: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..xs.len()).collect();
    order.sort_by(|&a, &b| xs[a].total_cmp(&xs[b]));
    let mut out = vec![0.0; xs.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && xs[order[j + 1]] == xs[order[i]] {
            j += 1;
        }
        let mean_rank = (i + j) as f64 / 2.0 + 1.0;
        for &k in &order[i..=j] {
            out[k] = mean_rank;
        }
        i = j + 1;
    }
    out
}

fn pearson(x: &[f64], y: &[f64]) -> Option<f64> {
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let sxx: f64 = x.iter().map(|a| (a - mx) * (a - mx)).sum();
    let syy: f64 = y.iter().map(|b| (b - my) * (b - my)).sum();
    (sxx > 0.0 && syy > 0.0).then(|| (sxy / libm::sqrt(sxx * syy)).clamp(-1.0, 1.0))
}

fn correlation_ratio(groups: &[&Value], y: &[f64]) -> Option<f64> {
    let n = y.len() as f64;
    let mean = y.iter().sum::<f64>() / n;
    let total: f64 = y.iter().map(|v| (v - mean) * (v - mean)).sum();
    let mut distinct: Vec<&Value> = Vec::new();
    for g in groups {
        if !distinct.contains(g) {
            distinct.push(g);
        }
    }
    if distinct.len() < 2 || total <= 0.0 {
        return None;
    }
    let between: f64 = distinct
        .iter()
        .map(|value| {
            let members: Vec<f64> = groups.iter().zip(y).filter(|(g, _)| *g == value).map(|(_, v)| *v).collect();
            let m = members.iter().sum::<f64>() / members.len() as f64;
            members.len() as f64 * (m - mean) * (m - mean)
        })
        .sum();
    Some(libm::sqrt((between / total).clamp(0.0, 1.0)))
}
