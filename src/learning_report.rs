//! The learning benchmark's report: experiment records (`crate::experiment`) of several agents
//! turned into one JSON document, a Markdown table and two SVG figures (curves with their
//! interquartile bands, and a performance profile of the final means).
//!
//! Everything here is a pure function of the records, so the committed JSON regenerates the
//! table and figures without rerunning the benchmark (`lunar learning-report --from-json`).
//! The statistics are `crate::stats`' (IQM with a stratified bootstrap interval, work to a
//! threshold with the unreached runs counted, profiles); nothing is recomputed by hand here.

use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

use crate::agents::WorkUnit;
use crate::experiment::{self, CurvePoint, Record, Summary};
use crate::stats::{self, Bootstrap, Interval, ProfilePoint, StatsError};

pub const FORMAT: &str = "lunar-lab-learning-benchmark/1";

/// Where the figures came from, written by the benchmark script.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    pub commit: String,
    pub machine: String,
    pub date: String,
}

/// One configuration of the benchmark.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub name: String,
    pub agent: String,
    pub continuous: bool,
    /// `--config` as given (over the agent's defaults).
    pub config: serde_json::Value,
    pub unit: WorkUnit,
    pub total: u64,
    pub seeds: Vec<u64>,
    pub eval_episodes: usize,
    pub summary: Summary,
    /// GCSL only: each run's final share of flights at rest on the pad (its landing-goal success).
    pub final_goal_success: Option<Vec<f64>>,
    pub goal_success_iqm: Option<Interval>,
    pub curve: Vec<CurvePoint>,
    /// Each run's evaluations: (work, env steps, greedy mean, goal success if any).
    pub runs: Vec<RunCurve>,
    /// Where this row was run, when it was added to a report made elsewhere ([`merge`]); `None`:
    /// the report's own provenance.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<Provenance>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunCurve {
    pub seed: u64,
    pub at: Vec<u64>,
    pub env_steps: Vec<u64>,
    pub mean: Vec<f32>,
    pub goal_success: Option<Vec<f32>>,
    pub train_cpu_seconds: Option<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub format: String,
    pub provenance: Provenance,
    pub rows: Vec<Row>,
    /// The final means' performance profile per row: share of runs above each τ, with its band.
    pub profile_taus: Vec<f64>,
    pub profiles: Vec<Vec<ProfilePoint>>,
    /// Rows whose experiment had not finished when the report was made: (name, evaluations
    /// done of the plan's, over all runs).
    #[serde(default)]
    pub unfinished: Vec<(String, usize, usize)>,
}

#[derive(Debug)]
pub enum ReportError {
    Unfinished(String),
    Stats(StatsError),
    Experiment(String),
}

impl std::fmt::Display for ReportError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Unfinished(name) => write!(f, "the experiment `{name}` has no runs yet: rerun the benchmark to start it"),
            Self::Stats(e) => write!(f, "statistics: {e}"),
            Self::Experiment(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for ReportError {}

impl From<StatsError> for ReportError {
    fn from(e: StatsError) -> Self {
        Self::Stats(e)
    }
}

/// The profile's thresholds: every 10 from −300 to 300.
fn taus() -> Vec<f64> {
    (-30..=30).map(|k| f64::from(k) * 10.0).collect()
}

/// The report of `records` (name, record), each finished.
pub fn build(records: &[(String, Record)], provenance: Provenance) -> Result<Report, ReportError> {
    let mut rows = Vec::with_capacity(records.len());
    let mut unfinished = Vec::new();
    for (name, record) in records {
        if record.runs.is_empty() {
            return Err(ReportError::Unfinished(name.clone()));
        }
        if record.runs.iter().any(|r| !r.done) {
            let planned = (record.total / record.plan.eval_every.max(1) + 1) as usize * record.runs.len();
            unfinished.push((name.clone(), record.runs.iter().map(|r| r.evaluations.len()).sum(), planned));
            continue;
        }
        let summary = experiment::summarize(&record.runs).map_err(|e| ReportError::Experiment(e.to_string()))?;
        let final_goal_success: Option<Vec<f64>> =
            record.runs.iter().map(|r| r.evaluations.last().and_then(|e| e.goal_success).map(f64::from)).collect();
        let goal_success_iqm = match &final_goal_success {
            Some(values) => Some(stats::bootstrap_ci(&[values], stats::Statistic::Iqm, &Bootstrap::default())?),
            None => None,
        };
        let runs = record
            .runs
            .iter()
            .map(|r| RunCurve {
                seed: r.seed,
                at: r.evaluations.iter().map(|e| e.at).collect(),
                env_steps: r.evaluations.iter().map(|e| e.env_steps).collect(),
                mean: r.evaluations.iter().map(|e| e.mean).collect(),
                goal_success: r.evaluations.iter().map(|e| e.goal_success).collect(),
                train_cpu_seconds: r.evaluations.last().and_then(|e| e.train_cpu_seconds),
            })
            .collect();
        rows.push(Row {
            name: name.clone(),
            agent: record.plan.agent.clone(),
            continuous: record.plan.env.continuous,
            config: record.plan.config.clone(),
            unit: record.unit,
            total: record.total,
            seeds: record.plan.seeds.clone(),
            eval_episodes: record.plan.eval_episodes,
            curve: experiment::curve(&record.runs)?,
            summary,
            final_goal_success,
            goal_success_iqm,
            runs,
            provenance: None,
        });
    }
    let profile_taus = taus();
    let profiles = rows
        .iter()
        .map(|row| stats::performance_profile(&[&row.summary.final_means], &profile_taus, &Bootstrap::default()))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Report { format: FORMAT.to_string(), provenance, rows, profile_taus, profiles, unfinished })
}

/// `base` with `added`'s rows, each marked with `added`'s provenance: a row of the same name is
/// replaced in place, a new one goes after the last row of its agent (else at the end). The
/// other rows, and the report's own provenance, stay as they were.
pub fn merge(mut base: Report, added: Report) -> Report {
    for (mut row, profile) in added.rows.into_iter().zip(added.profiles) {
        row.provenance = Some(added.provenance.clone());
        base.unfinished.retain(|(name, _, _)| *name != row.name);
        if let Some(i) = base.rows.iter().position(|r| r.name == row.name) {
            base.rows[i] = row;
            base.profiles[i] = profile;
        } else {
            let at = base.rows.iter().rposition(|r| r.agent == row.agent).map_or(base.rows.len(), |i| i + 1);
            base.rows.insert(at, row);
            base.profiles.insert(at, profile);
        }
    }
    base.unfinished.extend(added.unfinished);
    base
}

/// Where the table's figures come from: the report's run, and each row added from another.
pub fn source_line(report: &Report) -> String {
    let describe = |p: &Provenance| format!("commit {} on {} ({})", p.commit, p.machine, p.date);
    let mut line = format!(
        "From `./build.sh bench --learning` at {}; seeds {} per row, {} greedy evaluation episodes each from seed 1000000.",
        describe(&report.provenance),
        report.rows.first().map_or(0, |r| r.seeds.len()),
        report.rows.first().map_or(0, |r| r.eval_episodes)
    );
    for row in &report.rows {
        if let Some(p) = &row.provenance {
            let _ = write!(line, " Row `{}`: `./build.sh bench --learning --only {}` at {}.", row.name, row.name, describe(p));
        }
    }
    line.push('\n');
    line
}

fn work(unit: WorkUnit, n: f64) -> String {
    let suffix = if unit == WorkUnit::Updates { " updates" } else { "" };
    if n >= 1e6 && (n / 1e5).fract() == 0.0 {
        format!("{}M{suffix}", n / 1e6)
    } else if n >= 1e3 && (n / 1e3).fract() == 0.0 {
        format!("{}k{suffix}", n / 1e3)
    } else if n >= 1e4 {
        // A median between two runs' first steps at 200 need not be round (GCSL's episodes end
        // anywhere); a tenth of a thousand is as much as a column of medians can tell.
        format!("{:.1}k{suffix}", n / 1e3)
    } else {
        format!("{n:.0}{suffix}")
    }
}

fn label(row: &Row) -> String {
    let mut label = match row.agent.as_str() {
        "dqn" => "DQN".to_string(),
        "ddqn" => "Double DQN".to_string(),
        "ppo" if row.continuous => "PPO, continuous".to_string(),
        "ppo" => "PPO".to_string(),
        "bc" => "BC".to_string(),
        "gail" => "GAIL".to_string(),
        "gcsl" => "GCSL".to_string(),
        "dagger" => "DAgger (heuristic expert)".to_string(),
        other => other.to_string(),
    };
    // Only what differs from the agent's defaults: a preset's record holds its whole configuration.
    let defaults = crate::agents::registry::info(&row.agent).map(|a| (a.defaults)()).unwrap_or_default();
    if let Some(config) = row.config.as_object() {
        let overrides: Vec<String> = config.iter().filter(|(k, v)| defaults.get(k.as_str()) != Some(*v)).map(|(k, v)| format!("{k} {v}")).collect();
        if !overrides.is_empty() {
            let _ = write!(label, " ({})", overrides.join(", "));
        }
    }
    label
}

fn threshold(t: &stats::ToThreshold, show: &dyn Fn(f64) -> String) -> String {
    match t.median {
        Some(m) => format!("{} ({}/{})", show(m), t.reached, t.runs),
        None => format!("not reached ({}/{})", t.reached, t.runs),
    }
}

/// The Markdown table of the report (one line per configuration).
pub fn markdown(report: &Report) -> String {
    let mut out = String::new();
    out.push_str(
        "| agent (its default hyperparameters, but for those in brackets) | budget | seeds | IQM of final means [95 % CI] | median | runs ending ≥ 200 | median work to a first mean ≥ 200 (runs that got there) | median training CPU s to 200 |\n",
    );
    out.push_str("|---|---|---|---|---|---|---|---|\n");
    for row in &report.rows {
        let s = &row.summary;
        let mut iqm = format!("{:.1} [{:.1}, {:.1}]", s.iqm.estimate, s.iqm.lo, s.iqm.hi);
        if let Some(g) = &row.goal_success_iqm {
            let _ = write!(iqm, "; at rest on the pad {:.0} % [{:.0}, {:.0}]", 100.0 * g.estimate, 100.0 * g.lo, 100.0 * g.hi);
        }
        let seeds = match (row.seeds.first(), row.seeds.last()) {
            (Some(a), Some(b)) if row.seeds.len() > 1 => format!("{a}..{b}"),
            _ => format!("{:?}", row.seeds),
        };
        let cpu = s.cpu_seconds_to_200.as_ref().map_or("—".to_string(), |t| threshold(t, &|v| format!("{v:.0} s")));
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {:.1} | {:.0} % | {} | {} |",
            label(row),
            work(row.unit, row.total as f64),
            seeds,
            iqm,
            s.median,
            100.0 * s.solved_share,
            threshold(&s.to_200, &|v| work(row.unit, v)),
            cpu,
        );
    }
    for (name, done, planned) in &report.unfinished {
        let _ = writeln!(out, "| {name} | not finished when this table was made ({done} of about {planned} evaluations) | | | | | | |");
    }
    out
}

const COLOURS: [&str; 9] = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#17becf"];
const Y_MIN: f64 = -400.0;
const Y_MAX: f64 = 320.0;

fn y_px(v: f64, top: f64, height: f64) -> f64 {
    top + height * (Y_MAX - v.clamp(Y_MIN, Y_MAX)) / (Y_MAX - Y_MIN)
}

/// Small multiples, one panel per configuration: each run's greedy mean (thin), the median
/// (thick) and the interquartile band, against the work in the run's own unit; the dashed line is
/// the solved score, 200.
pub fn curves_svg(report: &Report) -> String {
    let (cols, pw, ph, pad) = (3usize, 300.0, 190.0, 46.0);
    let rows = report.rows.len().div_ceil(cols);
    let (w, h) = (cols as f64 * (pw + pad) + pad, rows as f64 * (ph + pad + 20.0) + pad);
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w:.0}\" height=\"{h:.0}\" font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    );
    for (i, row) in report.rows.iter().enumerate() {
        let (left, top) = (pad + (i % cols) as f64 * (pw + pad), pad + (i / cols) as f64 * (ph + pad + 20.0));
        let x_max = row.total.max(1) as f64;
        let x_px = |x: f64| left + pw * (x / x_max).clamp(0.0, 1.0);
        let colour = COLOURS[i % COLOURS.len()];
        let _ = writeln!(svg, "<text x=\"{left:.0}\" y=\"{:.0}\" font-weight=\"bold\">{}</text>", top - 8.0, xml(&label(row)));
        let _ = writeln!(svg, "<rect x=\"{left:.0}\" y=\"{top:.0}\" width=\"{pw}\" height=\"{ph}\" fill=\"none\" stroke=\"#999\"/>");
        for tick in [-400.0, -200.0, 0.0, 200.0] {
            let y = y_px(tick, top, ph);
            let _ = writeln!(svg, "<text x=\"{:.0}\" y=\"{:.1}\" text-anchor=\"end\">{tick}</text>", left - 4.0, y + 4.0);
        }
        let solved = y_px(200.0, top, ph);
        let _ = writeln!(svg, "<line x1=\"{left:.0}\" x2=\"{:.0}\" y1=\"{solved:.1}\" y2=\"{solved:.1}\" stroke=\"#444\" stroke-dasharray=\"4 3\"/>", left + pw);
        let _ = writeln!(svg, "<text x=\"{:.0}\" y=\"{:.0}\" text-anchor=\"end\">{}</text>", left + pw, top + ph + 14.0, xml(&work(row.unit, x_max)));
        let _ = writeln!(svg, "<text x=\"{left:.0}\" y=\"{:.0}\">0</text>", top + ph + 14.0);
        if !row.curve.is_empty() {
            let upper: Vec<String> = row.curve.iter().map(|p| format!("{:.1},{:.1}", x_px(p.at), y_px(p.q75, top, ph))).collect();
            let lower: Vec<String> = row.curve.iter().rev().map(|p| format!("{:.1},{:.1}", x_px(p.at), y_px(p.q25, top, ph))).collect();
            let _ = writeln!(svg, "<polygon points=\"{} {}\" fill=\"{colour}\" fill-opacity=\"0.25\" stroke=\"none\"/>", upper.join(" "), lower.join(" "));
        }
        for run in &row.runs {
            let points: Vec<String> =
                run.at.iter().zip(&run.mean).map(|(&a, &m)| format!("{:.1},{:.1}", x_px(a as f64), y_px(f64::from(m), top, ph))).collect();
            let _ = writeln!(svg, "<polyline points=\"{}\" fill=\"none\" stroke=\"{colour}\" stroke-opacity=\"0.45\" stroke-width=\"0.8\"/>", points.join(" "));
        }
        let median: Vec<String> = row.curve.iter().map(|p| format!("{:.1},{:.1}", x_px(p.at), y_px(p.median, top, ph))).collect();
        let _ = writeln!(svg, "<polyline points=\"{}\" fill=\"none\" stroke=\"{colour}\" stroke-width=\"2.2\"/>", median.join(" "));
    }
    svg.push_str("</svg>\n");
    svg
}

/// The performance profile of the final means: for each τ, the share of runs whose final greedy
/// mean is above τ, with its 95 % bootstrap band (Agarwal et al. 2021, Fig. 5 style).
pub fn profile_svg(report: &Report) -> String {
    let (left, top, pw, ph) = (56.0, 20.0, 560.0, 300.0);
    let legend = 20.0 * report.rows.len() as f64;
    let (w, h) = (left + pw + 250.0, top + ph + 50.0f64.max(legend - ph + 60.0));
    let (t0, t1) = (report.profile_taus.first().copied().unwrap_or(-300.0), report.profile_taus.last().copied().unwrap_or(300.0));
    let x_px = |t: f64| left + pw * (t - t0) / (t1 - t0).max(1e-9);
    let y = |share: f64| top + ph * (1.0 - share);
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w:.0}\" height=\"{h:.0}\" font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    );
    let _ = writeln!(svg, "<rect x=\"{left}\" y=\"{top}\" width=\"{pw}\" height=\"{ph}\" fill=\"none\" stroke=\"#999\"/>");
    for share in [0.0, 0.25, 0.5, 0.75, 1.0] {
        let _ = writeln!(svg, "<text x=\"{:.0}\" y=\"{:.1}\" text-anchor=\"end\">{share}</text>", left - 4.0, y(share) + 4.0);
    }
    for tau in [-300.0, -200.0, -100.0, 0.0, 100.0, 200.0, 300.0] {
        let _ = writeln!(svg, "<text x=\"{:.1}\" y=\"{:.0}\" text-anchor=\"middle\">{tau}</text>", x_px(tau), top + ph + 14.0);
    }
    let _ = writeln!(
        svg,
        "<text x=\"{:.0}\" y=\"{:.0}\" text-anchor=\"middle\">τ: final greedy mean return; y: share of runs above τ</text>",
        left + pw / 2.0,
        top + ph + 32.0
    );
    for (i, (row, profile)) in report.rows.iter().zip(&report.profiles).enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let upper: Vec<String> = profile.iter().map(|p| format!("{:.1},{:.1}", x_px(p.tau), y(p.share.hi))).collect();
        let lower: Vec<String> = profile.iter().rev().map(|p| format!("{:.1},{:.1}", x_px(p.tau), y(p.share.lo))).collect();
        let _ = writeln!(svg, "<polygon points=\"{} {}\" fill=\"{colour}\" fill-opacity=\"0.12\" stroke=\"none\"/>", upper.join(" "), lower.join(" "));
        let line: Vec<String> = profile.iter().map(|p| format!("{:.1},{:.1}", x_px(p.tau), y(p.share.estimate))).collect();
        let _ = writeln!(svg, "<polyline points=\"{}\" fill=\"none\" stroke=\"{colour}\" stroke-width=\"2\"/>", line.join(" "));
        let ly = top + 10.0 + 20.0 * i as f64;
        let _ = writeln!(svg, "<line x1=\"{:.0}\" x2=\"{:.0}\" y1=\"{ly:.0}\" y2=\"{ly:.0}\" stroke=\"{colour}\" stroke-width=\"3\"/>", left + pw + 14.0, left + pw + 34.0);
        let _ = writeln!(svg, "<text x=\"{:.0}\" y=\"{:.0}\">{}</text>", left + pw + 40.0, ly + 4.0, xml(&label(row)));
    }
    svg.push_str("</svg>\n");
    svg
}

fn xml(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// Replaces the text between `<!-- begin NAME -->` and `<!-- end NAME -->` in `doc` with
/// `content` (the markers stay). `None` when the markers are missing.
pub fn replace_between_markers(doc: &str, name: &str, content: &str) -> Option<String> {
    let begin = format!("<!-- begin {name} -->");
    let end = format!("<!-- end {name} -->");
    let start = doc.find(&begin)? + begin.len();
    let stop = start + doc[start..].find(&end)?;
    Some(format!("{}\n{}{}", &doc[..start], content, &doc[stop..]))
}
