//! Goal-Conditioned Supervised Learning (Ghosh et al. 2019, "Learning to Reach Goals via Iterated
//! Supervised Learning").
//!
//! ```text
//! buffer D <- {}                       (+ demonstrations relabelled with their own final states)
//! repeat:
//!     g <- a commanded goal: the pad, or a random flat spot of this episode's terrain
//!     run one episode with a ~ uniform random    for the first `random_episodes` episodes,
//!                          a ~ pi(. | s_t, g, h_t) afterwards           (h_t = time left)
//!     D <- D + episode
//!     for updates_per_step * len(episode) gradient steps:
//!         sample an episode from D, t1 < t2 uniformly in it                (hindsight relabelling)
//!         (s, a, g', h) = (s_t1, a_t1, goal(s_t2), t2 - t1)
//!         maximise log pi(a | s, g', h)                                    (cross-entropy)
//! ```
//!
//! Every trajectory is an expert demonstration for reaching the states it did reach, so GCSL needs
//! no reward: the env's reward is only logged.
//!
//! **What a goal means.** The default goal space is (x, y, at rest): the at-rest flag of a
//! hindsight goal is 1 only for the final state of an episode the env ended as `Landed` (the
//! lander's island fell asleep), so the commanded goal (x, y, 1) asks for an arrival that comes
//! to rest there, not for a touchdown at any speed. The older spaces (position, angle and legs;
//! the whole observation) stay available and checkpoints made with them keep loading and flying;
//! their commanded goal is "upright on both legs" at the same spot.
//!
//! **Where the data comes from.** Two choices differ from the paper's defaults (figures in the
//! README's GCSL section): half the relabelled goals are the episode's *final* state
//! (`final_goal_share`), and a share of them (`rest_share`) is drawn from the episodes that came to
//! rest, so the few gentle arrivals are not drowned among the crashes (`rest_speed` loosens "at
//! rest" to any slow state on both legs, for runs that never fall asleep). Horizon conditioning is
//! off by default: the page's pilot is not told where episodes start and it made training
//! unstable. `demo_episodes > 0` is the "GCSL + demonstrations" variant: before training, the
//! heuristic expert (steered to each flight's commanded spot, [`heuristic_to`]) flies that many
//! episodes, which stay in the buffer for good and are relabelled like the agent's own. It is no
//! longer reward- or demonstration-free and is reported apart.
//!
//! **Goals anywhere.** [`flat_spans`] finds where on an episode's terrain both legs can rest
//! ([`MAX_GOAL_SLOPE`]); [`Gcsl::set_goal`] commands such a spot (the page's click) and
//! [`Gcsl::evaluate_goals`] scores the pad and random spots.
//!
//! Discrete actions only. Tensor names: `policy.{i}.weight|bias`.

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use super::{
    Agent, AgentError, DivergenceGuard, EpisodeSummary, GoalCommand, Identity, Metrics, PolicyView, Progress,
};
use crate::demos::{Episode, EpisodeRecorder, Source};
use crate::env::{
    self, Action, H, LEG_AWAY, LunarLander, N_DISCRETE_ACTIONS, OBS_DIM, Obs, Outcome, SCALE, Terrain, W, random_action,
};
use crate::eval::Stats;
use crate::nn::optim::{Adam, AdamConfig};
use crate::nn::{Activation, DEVICE, Mlp, categorical};
use super::hyperparams::{Hyperparameter, ParamType, hyperparameters};
use super::state::{StateReader, StateWriter};
use crate::rng::Rng;

const AGENT: &str = "gcsl";

// ---- Where a lander can rest ----------------------------------------------------------------

/// Steepest terrain (rise over run) a goal may lie on. The moon's friction is 0.1 and the legs'
/// 0.2 (mixed: 0.14), so on steeper ground a lander on its legs slides and never falls asleep.
pub const MAX_GOAL_SLOPE: f64 = 0.1;
/// Half the distance between the feet, plus a margin (world units): the ground under
/// `x ± FOOT_REACH` must be flat for both legs.
pub const FOOT_REACH: f64 = LEG_AWAY / SCALE + 0.1;
/// Goals stay this far (in observation x) inside the screen edge, where the episode ends.
pub const EDGE_MARGIN: f32 = 0.1;
/// Observation y of a lander resting on the pad (both legs on the ground, hull origin above it).
pub const PAD_REST_Y: f32 = 0.0;

/// Observation x of a world x, and back.
pub fn obs_x(world_x: f64) -> f32 {
    ((world_x - W / 2.0) / (W / 2.0)) as f32
}

pub fn world_x(obs_x: f32) -> f64 {
    obs_x as f64 * (W / 2.0) + W / 2.0
}

/// Height of the terrain polyline at world x (clamped to the screen).
pub fn ground_height(terrain: &Terrain, x: f64) -> f64 {
    let xs = &terrain.chunk_x;
    let i = xs.iter().rposition(|&cx| cx <= x).unwrap_or(0).min(xs.len() - 2);
    let t = ((x - xs[i]) / (xs[i + 1] - xs[i])).clamp(0.0, 1.0);
    terrain.smooth_y[i] + t * (terrain.smooth_y[i + 1] - terrain.smooth_y[i])
}

/// Why a spot cannot be a landing goal.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum GoalError {
    #[error("goal x {0} is off the terrain (it spans x from -1 to 1, and goals keep {EDGE_MARGIN} from the edges)")]
    OffTerrain(f32),
    #[error("the ground at x {x:.2} is too steep for both legs (slope {slope:.2}, at most {MAX_GOAL_SLOPE} is flat enough)")]
    TooSteep { x: f32, slope: f32 },
}

/// The steepest terrain segment under both feet of a lander centred at world x.
fn steepest_under(terrain: &Terrain, x: f64) -> f64 {
    let xs = &terrain.chunk_x;
    (0..xs.len() - 1)
        .filter(|&i| xs[i + 1] > x - FOOT_REACH && xs[i] < x + FOOT_REACH)
        .map(|i| (terrain.smooth_y[i + 1] - terrain.smooth_y[i]) / (xs[i + 1] - xs[i]))
        .fold(0.0f64, |a, s| if s.abs() > a.abs() { s } else { a })
}

/// The goal (observation x, resting observation y) for a landing at observation x, or why there
/// is none.
pub fn goal_at(terrain: &Terrain, x: f32) -> Result<(f32, f32), GoalError> {
    if !x.is_finite() || x.abs() > 1.0 - EDGE_MARGIN {
        return Err(GoalError::OffTerrain(x));
    }
    let wx = world_x(x);
    let slope = steepest_under(terrain, wx);
    if slope.abs() > MAX_GOAL_SLOPE {
        return Err(GoalError::TooSteep { x, slope: slope as f32 });
    }
    let pad_ground = ground_height(terrain, W / 2.0);
    Ok((x, PAD_REST_Y + ((ground_height(terrain, wx) - pad_ground) / (H / 2.0)) as f32))
}

/// The intervals of observation x where a lander can come to rest (`goal_at` succeeds), left to
/// right. The pad is always one of them.
pub fn flat_spans(terrain: &Terrain) -> Vec<(f32, f32)> {
    // Segment ends and the foot reach around them are where flatness can change; between two
    // such points it cannot, so testing the midpoints decides every piece.
    let lo = world_x(-(1.0 - EDGE_MARGIN));
    let hi = world_x(1.0 - EDGE_MARGIN);
    let mut cuts = vec![lo, hi];
    for &cx in &terrain.chunk_x {
        cuts.extend([cx - FOOT_REACH, cx + FOOT_REACH].into_iter().filter(|c| (lo..=hi).contains(c)));
    }
    cuts.sort_by(f64::total_cmp);
    let mut spans: Vec<(f32, f32)> = Vec::new();
    for w in cuts.windows(2) {
        if w[1] - w[0] < 1e-9 || steepest_under(terrain, (w[0] + w[1]) / 2.0).abs() > MAX_GOAL_SLOPE {
            continue;
        }
        let (a, b) = (obs_x(w[0]), obs_x(w[1]));
        match spans.last_mut() {
            Some(last) if (last.1 - a).abs() < 1e-6 => last.1 = b,
            _ => spans.push((a, b)),
        }
    }
    spans
}

/// A uniformly random point of the flat spans (the pad centre if there were none, which the pad
/// rules out). `off_pad`: only points more than `pad_clearance` from the pad centre (`None` when
/// this terrain has none).
pub fn random_goal(terrain: &Terrain, off_pad: Option<f32>, rng: &mut Rng) -> Option<(f32, f32)> {
    let mut spans = flat_spans(terrain);
    if let Some(clear) = off_pad {
        spans = spans
            .into_iter()
            .flat_map(|(a, b)| [(a, b.min(-clear)), (a.max(clear), b)])
            .filter(|(a, b)| b - a > 1e-4)
            .collect();
    }
    let total: f32 = spans.iter().map(|(a, b)| b - a).sum();
    if total <= 0.0 {
        return if off_pad.is_some() { None } else { Some((0.0, PAD_REST_Y)) };
    }
    let mut u = rng.unit_f32() * total;
    for &(a, b) in &spans {
        if u <= b - a {
            return goal_at(terrain, a + u).ok();
        }
        u -= b - a;
    }
    let (a, b) = *spans.last().expect("non-empty");
    goal_at(terrain, (a + b) / 2.0).ok()
}

/// The heuristic expert steered to land at (x, y) instead of the pad: it sees the observation
/// shifted so that the goal is its origin, with the x error doubled. Gymnasium's heuristic only
/// aims between the flags (its x gain settles it up to ~0.7 off centre), while coming to rest
/// within `tolerance` (0.2) of a goal needs a stiffer pull: over 200 seeds the doubled error
/// rests on the pad 187 times against 150, and gains of 1.5, 2.5 or 3 did worse off the pad.
pub fn heuristic_to(obs: &Obs, goal: (f32, f32)) -> Action {
    let mut shifted = *obs;
    shifted[0] = (obs[0] - goal.0) * 2.0;
    shifted[1] -= goal.1 - PAD_REST_Y;
    env::heuristic(&shifted, false)
}

/// Whether an episode that ended in `outcome` at `final_obs` came to rest within `tolerance` of
/// goal x (the env's `Landed` outcome: the lander fell asleep, which ends the episode).
pub fn at_rest_on(final_obs: &Obs, outcome: Option<Outcome>, goal_x: f32, tolerance: f32) -> bool {
    outcome == Some(Outcome::Landed) && (final_obs[0] - goal_x).abs() < tolerance
}

/// Touchdown on the pad: both legs down with |x| < `success_x`, at any speed (the older, weaker
/// success test; kept in the reports beside the at-rest one).
pub fn landed_on_pad(final_obs: &Obs, success_x: f32) -> bool {
    final_obs[0].abs() < success_x && final_obs[6] > 0.5 && final_obs[7] > 0.5
}

// ---- Goals and relabelling --------------------------------------------------------------------

/// Which coordinates of a state make its goal.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GoalSpace {
    /// (x, y).
    Position,
    /// (x, y, angle, left leg contact, right leg contact).
    PositionAngleLegs,
    /// The whole observation.
    Full,
    /// (x, y, at rest): the flag is 1 for the final state of an episode that came to rest.
    PositionRest,
}

impl GoalSpace {
    pub fn dim(self) -> usize {
        match self {
            GoalSpace::Position => 2,
            GoalSpace::PositionAngleLegs => 5,
            GoalSpace::Full => OBS_DIM,
            GoalSpace::PositionRest => 3,
        }
    }

    /// The goal a state achieves; `at_rest`: it is the final state of an episode that came to rest.
    pub fn goal_of(self, obs: &Obs, at_rest: bool) -> Vec<f32> {
        match self {
            GoalSpace::Position => vec![obs[0], obs[1]],
            GoalSpace::PositionAngleLegs => vec![obs[0], obs[1], obs[4], obs[6], obs[7]],
            GoalSpace::Full => obs.to_vec(),
            GoalSpace::PositionRest => vec![obs[0], obs[1], at_rest as u8 as f32],
        }
    }

    /// The commanded goal: at rest at (x, y) (upright and on both legs, for the spaces without a
    /// rest flag).
    pub fn command(self, x: f32, y: f32) -> Vec<f32> {
        self.goal_of(&[x, y, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0], true)
    }

    /// The landing goal: pad centre, at rest.
    pub fn landing_goal(self) -> Vec<f32> {
        self.command(0.0, PAD_REST_Y)
    }
}

/// One relabelled training example.
#[derive(Clone, Debug, PartialEq)]
pub struct Relabelled {
    pub state: Obs,
    pub action: Action,
    pub goal: Vec<f32>,
    pub horizon: usize,
}

/// Whether state `t` of the episode is one at rest: its final state, when the env ended it as
/// `Landed`; with `rest_speed > 0` also any state on both legs slower than that (observation
/// units), a looser test that gentle touchdowns pass before the lander falls asleep.
fn rests_at(episode: &Episode, t: usize, rest_speed: f64) -> bool {
    if t == episode.len() && episode.outcome == Some(Outcome::Landed) {
        return true;
    }
    let s = episode.state(t);
    rest_speed > 0.0 && s[6] > 0.5 && s[7] > 0.5 && ((s[2] * s[2] + s[3] * s[3]).sqrt() as f64) < rest_speed
}

/// The latest state of the episode at rest, if any.
fn last_rest(episode: &Episode, rest_speed: f64) -> Option<usize> {
    (1..=episode.len()).rev().find(|&t| rests_at(episode, t, rest_speed))
}

/// Hindsight relabelling of one (t1, t2) pair: the state at `t2` becomes the goal of the action
/// taken at `t1`, reached `t2 - t1` steps later. Requires `t1 < t2 <= episode.len()` (state
/// `len()` is the episode's final observation).
pub fn relabel(episode: &Episode, t1: usize, t2: usize, goals: GoalSpace) -> Relabelled {
    relabel_with(episode, t1, t2, goals, 0.0)
}

/// [`relabel`] with the at-rest test's speed threshold (see [`GcslConfig::rest_speed`]).
pub fn relabel_with(episode: &Episode, t1: usize, t2: usize, goals: GoalSpace, rest_speed: f64) -> Relabelled {
    assert!(t1 < t2 && t2 <= episode.len(), "relabel needs t1 < t2 <= len, got {t1}, {t2}, {}", episode.len());
    Relabelled {
        state: episode.obs[t1],
        action: episode.actions[t1],
        goal: goals.goal_of(episode.state(t2), rests_at(episode, t2, rest_speed)),
        horizon: t2 - t1,
    }
}

/// Draws t1 uniformly from the episode's steps, then t2 uniformly from the states after it.
pub fn sample_relabelled(episode: &Episode, goals: GoalSpace, rng: &mut Rng) -> Relabelled {
    sample_mixed(episode, goals, 0.0, 0.0, rng)
}

/// Like [`sample_relabelled`], but with probability `final_share` the goal is the episode's final
/// state (t2 = len). The landing goal is always a final state (touching down ends the episode one
/// way or another), so these examples are the ones that teach where an episode *ends*.
pub fn sample_relabelled_mixed(episode: &Episode, goals: GoalSpace, final_share: f64, rng: &mut Rng) -> Relabelled {
    sample_mixed(episode, goals, final_share, 0.0, rng)
}

fn sample_mixed(episode: &Episode, goals: GoalSpace, final_share: f64, rest_speed: f64, rng: &mut Rng) -> Relabelled {
    let to_final = final_share > 0.0 && rng.unit_f64() < final_share;
    let t1 = rng.below(episode.len() as u64) as usize;
    let t2 = if to_final { episode.len() } else { t1 + 1 + rng.below((episode.len() - t1) as u64) as usize };
    relabel_with(episode, t1, t2, goals, rest_speed)
}

// ---- Config -----------------------------------------------------------------------------------

hyperparameters! {
    /// GCSL's hyperparameters.
    pub struct GcslConfig(agent = AGENT, budget = "total_steps") {
        /// The demonstrations' steps not counted.
        total_steps: u64 = 600_000, "length of the whole run, in environment steps" .from(1.0);
        hidden: Vec<usize> = vec![128, 128], "hidden layer widths of the goal-conditioned policy" .layers().tune_among(&["[64, 64]", "[256, 256]"]);
        activation: Activation = Activation::Relu, "non-linearity between layers";
        learning_rate: f64 = 5e-4, "size of each gradient step" .above(0.0).tune_log(1e-5, 1e-2);
        batch_size: usize = 256, "relabelled examples per gradient step" .from(1.0).tune_among(&["64", "128", "256", "512"]);
        updates_per_step: f64 = 0.1, "gradient steps per env step collected (done after each episode)" .from(0.0);
        /// GCSL's exploration.
        random_episodes: usize = 100, "episodes of random actions before the policy takes over" .from(0.0);
        buffer_episodes: usize = 2000, "most recent episodes kept for relabelling (and as many that came to rest)" .from(1.0).to(100_000.0);
        /// 0 is the paper's uniform t2.
        final_goal_share: f64 = 0.5, "share of examples whose goal is the episode's final state (0: a uniform later state)" .from(0.0).to(1.0);
        /// When there are any; 0 is every episode alike.
        rest_share: f64 = 0.25, "share of examples drawn from episodes that came to rest, their final state the goal" .from(0.0).to(1.0);
        goal_space: GoalSpace = GoalSpace::PositionRest, "which parts of the state a goal names";
        /// In observation units; 0: only the final state of an episode the env ended as `Landed`.
        rest_speed: f64 = 0.0, "a state on both legs slower than this also counts as at rest (0: only a landing the env ended)" .from(0.0).to(10.0);
        /// A random flat spot of their terrain.
        random_goal_share: f64 = 0.5, "share of exploration flights commanded to a random flat spot rather than the pad" .from(0.0).to(1.0);
        /// Where the terrain has flat ground there: the pad is most of the flat ground, so uniform
        /// goals alone would rarely leave it.
        off_pad_share: f64 = 0.5, "share of those random goals drawn off the pad" .from(0.0).to(1.0);
        /// A curriculum: `random_goal_share` grows linearly from 0.
        curriculum_steps: u64 = 0, "env steps over which the random-goal share grows from 0 (0: at once)" .from(0.0);
        /// "GCSL + demonstrations", each flight to its commanded goal.
        demo_episodes: usize = 0, "heuristic-expert flights added to the buffer for good before training (0: pure GCSL)" .from(0.0).to(MAX_DEMO_EPISODES as f64);
        /// Default off (see the module docs).
        horizon_conditioning: bool = false, "tell the policy the time left to reach its goal";
        /// The policy sees max(this - t, 1).
        command_horizon: usize = 250, "time allowed for the landing goal when it is commanded" .from(1.0);
        success_x: f64 = 0.2, "distance (observation x) from the goal within which a landing counts as on it" .from(0.0).to(1.0);
    }
}

/// More would take minutes to record before training starts (and memory in the page's worker).
pub const MAX_DEMO_EPISODES: u64 = 5000;

impl Hyperparameter for GoalSpace {
    const TYPE: ParamType = ParamType::Choice;
    const CHOICES: &'static [&'static str] = &["position", "position_angle_legs", "full", "position_rest"];
}

// ---- Evaluation records -----------------------------------------------------------------------

/// Landing-goal evaluation: env statistics and the share of episodes that reached the goal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LandingStats {
    /// Share of episodes that came to rest on the pad (env outcome `Landed`, |x| < `success_x`).
    pub success_rate: f32,
    /// Share that touched down on the pad with both legs, at any speed.
    pub touchdown_rate: f32,
    pub env: Stats,
}

/// Which goals an evaluation commands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GoalChoice {
    /// The pad centre.
    Pad,
    /// A uniformly random point of the episode's flat ground (the pad included).
    Random,
    /// A random point of flat ground more than 0.25 from the pad centre (seeds whose terrain has
    /// none are skipped).
    OffPad,
}

/// Off-pad goals keep this far from the pad centre: beyond the pad's own span of 0.2, so a
/// landing on the pad does not count.
const OFF_PAD_CLEARANCE: f32 = 0.25;

/// A goal-reaching evaluation: one greedy episode per goal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GoalStats {
    pub goals: GoalChoice,
    /// Share of episodes at rest within `success_x` of their goal.
    pub success_rate: f32,
    /// Mean |final x - goal x|.
    pub mean_distance: f32,
    pub env: Stats,
}

/// The goal an evaluation episode on `seed` commands (the same for every agent).
pub fn evaluation_goal(terrain: &Terrain, choice: GoalChoice, seed: u64) -> Option<(f32, f32)> {
    let mut rng = Rng::new(seed ^ 0x9E37_79B9_7F4A_7C15);
    match choice {
        GoalChoice::Pad => Some((0.0, PAD_REST_Y)),
        GoalChoice::Random => random_goal(terrain, None, &mut rng),
        GoalChoice::OffPad => random_goal(terrain, Some(OFF_PAD_CLEARANCE), &mut rng),
    }
}

// ---- The agent --------------------------------------------------------------------------------

pub struct Gcsl {
    config: GcslConfig,
    env_config: env::Config,
    policy: Mlp,
    optimizer: Adam,
    env: LunarLander,
    buffer: std::collections::VecDeque<Episode>,
    /// The most recent buffer episodes that came to rest (copies, with their latest state at rest),
    /// for `rest_share`.
    resting: std::collections::VecDeque<(Episode, usize)>,
    /// Demonstrations, kept for good; recorded at the first `train_for`.
    demos: Vec<Episode>,
    /// (demonstration, its latest state at rest).
    demos_resting: Vec<(usize, usize)>,
    demos_recorded: bool,
    rng: Rng,
    act_rng: Rng,
    env_steps: u64,
    updates: u64,
    episodes_done: u64,
    /// Step index inside the episode `act` is being called for (see [`Agent::act`]).
    act_clock: usize,
    /// The goal `act` and `policy_view` command (`None`: the pad).
    commanded: Option<(f32, f32)>,
    diverged: DivergenceGuard,
}

impl Gcsl {
    pub fn new(config: GcslConfig, env_config: env::Config, seed: u64) -> Result<Self, AgentError> {
        config.validate()?;
        if env_config.continuous {
            return Err(AgentError::Unsupported("GCSL here is written for the discrete lander".into()));
        }
        let mut rng = Rng::new(seed);
        let mut init_rng = rng.split();
        let act_rng = rng.split();
        let mut sizes = vec![OBS_DIM + config.goal_space.dim() + config.horizon_conditioning as usize];
        sizes.extend(&config.hidden);
        sizes.push(N_DISCRETE_ACTIONS);
        let policy = Mlp::new("policy", &sizes, config.activation, 0.01, &mut init_rng)?;
        let optimizer = Adam::new(policy.params().clone(), AdamConfig { lr: config.learning_rate, ..AdamConfig::default() });
        let env = LunarLander::new(env_config.clone())?;
        Ok(Self {
            config,
            env_config,
            policy,
            optimizer,
            env,
            buffer: Default::default(),
            resting: Default::default(),
            demos: Vec::new(),
            demos_resting: Vec::new(),
            demos_recorded: false,
            rng,
            act_rng,
            env_steps: 0,
            updates: 0,
            episodes_done: 0,
            act_clock: 0,
            commanded: None,
            diverged: DivergenceGuard::default(),
        })
    }

    pub fn config(&self) -> &GcslConfig {
        &self.config
    }

    /// Commands a landing at observation x of `terrain` for `act` and `policy_view` (the page's
    /// click); returns the goal (x, resting y). An unsuitable spot keeps the previous goal.
    pub fn set_goal(&mut self, terrain: &Terrain, x: f32) -> Result<(f32, f32), GoalError> {
        let goal = goal_at(terrain, x)?;
        self.commanded = Some(goal);
        Ok(goal)
    }

    /// Back to the pad.
    pub fn clear_goal(&mut self) {
        self.commanded = None;
    }

    /// The goal `act` commands: (x, y) in observation coordinates.
    pub fn goal(&self) -> (f32, f32) {
        self.commanded.unwrap_or((0.0, PAD_REST_Y))
    }

    /// The policy's input row for (state, goal, horizon).
    fn input(&self, obs: &Obs, goal: &[f32], horizon: usize, row: &mut Vec<f32>) {
        row.extend_from_slice(obs);
        row.extend_from_slice(goal);
        if self.config.horizon_conditioning {
            row.push(horizon as f32 / self.env_config.max_episode_steps as f32);
        }
    }

    fn logits(&self, obs: &Obs, goal: &[f32], horizon: usize) -> Result<Vec<f32>, AgentError> {
        let mut row = Vec::with_capacity(self.policy.input_dim());
        self.input(obs, goal, horizon, &mut row);
        Ok(self.policy.forward_rows(&row)?.remove(0))
    }

    /// Time left when commanding the landing goal at step `t`.
    fn command_horizon_at(&self, t: usize) -> usize {
        self.config.command_horizon.saturating_sub(t).max(1)
    }

    /// The goal an exploration (or demonstration) episode commands on the env's current terrain.
    fn exploration_goal(&mut self) -> (f32, f32) {
        let ramp = match self.config.curriculum_steps {
            0 => 1.0,
            n => (self.env_steps as f64 / n as f64).min(1.0),
        };
        if self.rng.unit_f64() < self.config.random_goal_share * ramp {
            let off_pad = self.rng.unit_f64() < self.config.off_pad_share;
            off_pad
                .then(|| random_goal(self.env.terrain(), Some(OFF_PAD_CLEARANCE), &mut self.rng))
                .flatten()
                .or_else(|| random_goal(self.env.terrain(), None, &mut self.rng))
                .unwrap_or((0.0, PAD_REST_Y))
        } else {
            (0.0, PAD_REST_Y)
        }
    }

    /// One episode on a fresh seed towards an exploration goal, by `pilot` (None: GCSL's own
    /// exploration, uniform random actions first, then actions sampled from the policy). Returns
    /// it with its goal.
    fn run_episode(&mut self, heuristic: bool) -> Result<(Episode, (f32, f32)), AgentError> {
        let seed = self.rng.next_u64();
        let source = if heuristic { Source::Heuristic } else { Source::Agent(AGENT.into()) };
        let mut recorder = EpisodeRecorder::new(source, seed, self.env.reset(seed));
        let goal = self.exploration_goal();
        let command = self.config.goal_space.command(goal.0, goal.1);
        let random = !heuristic && self.episodes_done < self.config.random_episodes as u64;
        let mut obs = self.env.obs();
        while !recorder.is_done() {
            let action = if heuristic {
                heuristic_to(&obs, goal)
            } else if random {
                random_action(&mut self.rng, false)
            } else {
                let logits = self.logits(&obs, &command, self.command_horizon_at(recorder.len()))?;
                Action::Discrete(categorical::sample(&categorical::probs(&logits), &mut self.rng) as u8)
            };
            let step = self.env.step(action);
            recorder.record(action, &step).map_err(|e| AgentError::Unsupported(e.to_string()))?;
            obs = step.obs;
        }
        let episode = recorder.finish().map_err(|e| AgentError::Unsupported(e.to_string()))?;
        Ok((episode, goal))
    }

    fn record_demos(&mut self) -> Result<(), AgentError> {
        self.demos_recorded = true;
        for _ in 0..self.config.demo_episodes {
            let (episode, _) = self.run_episode(true)?;
            if let Some(t) = last_rest(&episode, self.config.rest_speed) {
                self.demos_resting.push((self.demos.len(), t));
            }
            self.demos.push(episode);
        }
        Ok(())
    }

    /// One relabelled example: from a resting episode with probability `rest_share` (goal: its
    /// final state), else from any episode of the buffer or the demonstrations.
    fn sample_example(&mut self) -> Relabelled {
        let n_resting = self.resting.len() + self.demos_resting.len();
        let goals = self.config.goal_space;
        if n_resting > 0 && self.config.rest_share > 0.0 && self.rng.unit_f64() < self.config.rest_share {
            let i = self.rng.below(n_resting as u64) as usize;
            let (episode, t2) = match self.resting.get(i) {
                Some((e, t)) => (e, *t),
                None => {
                    let (d, t) = self.demos_resting[i - self.resting.len()];
                    (&self.demos[d], t)
                }
            };
            let t1 = self.rng.below(t2 as u64) as usize;
            return relabel_with(episode, t1, t2, goals, self.config.rest_speed);
        }
        let i = self.rng.below((self.buffer.len() + self.demos.len()) as u64) as usize;
        let episode = match self.buffer.get(i) {
            Some(e) => e,
            None => &self.demos[i - self.buffer.len()],
        };
        sample_mixed(episode, goals, self.config.final_goal_share, self.config.rest_speed, &mut self.rng)
    }

    /// One cross-entropy step on a batch of relabelled examples from the buffer.
    fn gradient_step(&mut self) -> Result<f32, AgentError> {
        let mut rows = Vec::with_capacity(self.config.batch_size * self.policy.input_dim());
        let mut actions = Vec::with_capacity(self.config.batch_size);
        for _ in 0..self.config.batch_size {
            let example = self.sample_example();
            self.input(&example.state, &example.goal, example.horizon, &mut rows);
            actions.push(match example.action {
                Action::Discrete(a) => a as u32,
                Action::Continuous(_) => unreachable!("GCSL only records discrete episodes"),
            });
        }
        let x = Tensor::from_vec(rows, (actions.len(), self.policy.input_dim()), &DEVICE)?;
        let y = Tensor::from_vec(actions, self.config.batch_size, &DEVICE)?;
        let loss = candle_nn::loss::cross_entropy(&self.policy.forward(&x)?, &y)?;
        let value = loss.to_scalar::<f32>()?;
        // Adam refuses a non-finite loss or gradient before the weights change; the guard then
        // stops training for good.
        self.optimizer.backward_step(&loss).map_err(|e| self.diverged.network_error(self.updates + 1, e))?;
        self.updates += 1;
        Ok(value)
    }

    /// One greedy episode on `seed` commanded to `goal` (None: this terrain has no such goal).
    fn fly_greedy(
        &self,
        env: &mut LunarLander,
        seed: u64,
        choice: GoalChoice,
    ) -> Result<Option<(f32, u32, Option<Outcome>, Obs, (f32, f32))>, AgentError> {
        let mut obs = env.reset(seed);
        let Some(goal) = evaluation_goal(env.terrain(), choice, seed) else { return Ok(None) };
        let command = self.config.goal_space.command(goal.0, goal.1);
        let (mut ret, mut t) = (0.0f64, 0usize);
        loop {
            let logits = self.logits(&obs, &command, self.command_horizon_at(t))?;
            let step = env.step(Action::Discrete(categorical::argmax(&logits) as u8));
            ret += step.reward as f64;
            t += 1;
            obs = step.obs;
            if step.terminated || step.truncated {
                return Ok(Some((ret as f32, t as u32, step.outcome, obs, goal)));
            }
        }
    }

    /// Greedy episodes commanded to land on the pad, one per seed.
    pub fn evaluate_landing(&self, seeds: &[u64]) -> Result<LandingStats, AgentError> {
        let mut env = LunarLander::new(self.env_config.clone())?;
        let (mut episodes, mut rest, mut touch) = (Vec::with_capacity(seeds.len()), 0usize, 0usize);
        let tol = self.config.success_x as f32;
        for &seed in seeds {
            let (ret, len, outcome, last, _) = self.fly_greedy(&mut env, seed, GoalChoice::Pad)?.expect("the pad is always a goal");
            rest += at_rest_on(&last, outcome, 0.0, tol) as usize;
            touch += landed_on_pad(&last, tol) as usize;
            episodes.push((ret, len, outcome));
        }
        let n = seeds.len().max(1) as f32;
        Ok(LandingStats { success_rate: rest as f32 / n, touchdown_rate: touch as f32 / n, env: Stats::from_episodes(&episodes) })
    }

    /// Greedy episodes commanded to `choice`'s goals: one per seed from `first_seed` until
    /// `episodes` had a goal (only off-pad goals can be missing on a terrain).
    pub fn evaluate_goals(&self, choice: GoalChoice, first_seed: u64, episodes: usize) -> Result<GoalStats, AgentError> {
        let mut env = LunarLander::new(self.env_config.clone())?;
        let tol = self.config.success_x as f32;
        let (mut done, mut hits, mut distance) = (Vec::with_capacity(episodes), 0usize, 0.0f64);
        let mut seed = first_seed;
        // A terrain has an off-pad flat spot about two times in three; the cap only guards the loop.
        while done.len() < episodes && seed < first_seed + 20 * episodes as u64 + 20 {
            if let Some((ret, len, outcome, last, goal)) = self.fly_greedy(&mut env, seed, choice)? {
                hits += at_rest_on(&last, outcome, goal.0, tol) as usize;
                distance += (last[0] - goal.0).abs() as f64;
                done.push((ret, len, outcome));
            }
            seed += 1;
        }
        let n = done.len().max(1);
        Ok(GoalStats {
            goals: choice,
            success_rate: hits as f32 / n as f32,
            mean_distance: (distance / n as f64) as f32,
            env: Stats::from_episodes(&done),
        })
    }

    fn finished(&self) -> bool {
        self.env_steps >= self.config.total_steps
    }

    fn command_now(&self) -> Vec<f32> {
        let (x, y) = self.goal();
        self.config.goal_space.command(x, y)
    }
}

impl Agent for Gcsl {
    fn identity(&self) -> Identity<'_> {
        Identity { name: AGENT, config: &self.config, env: &self.env_config }
    }

    /// `budget` counts env steps, rounded up to whole episodes. The first call records the
    /// demonstrations first (their steps are not counted). After divergence every call fails:
    /// the weights stay those of the last finite update.
    fn train_for(&mut self, budget: u64) -> Result<Progress, AgentError> {
        self.diverged.check()?;
        if !self.demos_recorded {
            self.record_demos()?;
        }
        let mut episodes = Vec::new();
        let mut metrics = Metrics::default();
        let start = self.env_steps;
        let tol = self.config.success_x as f32;
        while !self.finished() && (self.env_steps == start || self.env_steps - start < budget) {
            let (episode, goal) = self.run_episode(false)?;
            self.episodes_done += 1;
            self.env_steps += episode.len() as u64;
            episodes.push(EpisodeSummary {
                ret: episode.ret(),
                len: episode.len() as u32,
                outcome: episode.outcome.unwrap_or(Outcome::TimeLimit),
                at_env_step: self.env_steps,
            });
            metrics.add("landing_success", landed_on_pad(&episode.final_obs, tol) as u8 as f32);
            metrics.add("goal_success", at_rest_on(&episode.final_obs, episode.outcome, goal.0, tol) as u8 as f32);
            let n_updates = (episode.len() as f64 * self.config.updates_per_step).round() as usize;
            if self.buffer.len() == self.config.buffer_episodes {
                self.buffer.pop_front();
            }
            if let Some(t) = last_rest(&episode, self.config.rest_speed) {
                if self.resting.len() == self.config.buffer_episodes {
                    self.resting.pop_front();
                }
                self.resting.push_back((episode.clone(), t));
            }
            self.buffer.push_back(episode);
            for _ in 0..n_updates {
                let loss = self.gradient_step()?;
                metrics.add("loss", loss);
            }
        }
        Ok(Progress { episodes, metrics: metrics.means(), ..self.progress() })
    }

    fn progress(&self) -> Progress {
        Progress {
            learning_rate: self.config.learning_rate,
            finished: self.finished(),
            ..Progress::of_env_steps(self.env_steps, self.config.total_steps, self.updates)
        }
    }

    /// Commands the goal set by [`Gcsl::set_goal`] (the pad by default). Without horizon
    /// conditioning (the default) the input has no clock, so on the pad this is exactly
    /// [`Gcsl::evaluate_landing`]'s policy. With it, `act` is not told where episodes start, so
    /// the time left comes from a clock advanced by every call and wrapped at `command_horizon`.
    fn act(&mut self, obs: &Obs, greedy: bool) -> Result<Action, AgentError> {
        let logits = self.logits(obs, &self.command_now(), self.command_horizon_at(self.act_clock))?;
        self.act_clock = (self.act_clock + 1) % self.config.command_horizon;
        let a = if greedy {
            categorical::argmax(&logits)
        } else {
            categorical::sample(&categorical::probs(&logits), &mut self.act_rng)
        };
        Ok(Action::Discrete(a as u8))
    }

    /// Greedy: commanded to land with the exact time left in each episode, the landing success
    /// reported as `goal_success`.
    fn evaluate(&mut self, seeds: &[u64], greedy: bool) -> Result<Stats, AgentError> {
        if !greedy {
            let config = self.env_config.clone();
            return crate::eval::evaluate(&mut |obs: &Obs| self.act(obs, false), &config, seeds);
        }
        let landing = self.evaluate_landing(seeds)?;
        Ok(Stats { goal_success: Some(landing.success_rate), ..landing.env })
    }

    fn policy_view(&self, obs: &Obs) -> Result<PolicyView, AgentError> {
        let logits = self.logits(obs, &self.command_now(), self.config.command_horizon)?;
        Ok(PolicyView::of_logits(&logits, None))
    }

    fn weights(&self) -> &crate::nn::ParamSet {
        self.policy.params()
    }

    /// State tensors: `state.adam.policy.{m,v}.*` and the episode sets `state.{buffer,resting,
    /// demos}.*`; JSON: the same keys (per episode its source, seed, length, ending),
    /// `resting_at`, `demos_resting`, and its `Record`. Training stops between episodes, so no
    /// episode is in flight.
    fn write_state(&self, w: &mut StateWriter) -> Result<(), AgentError> {
        w.adam("policy", &self.optimizer, self.policy.params());
        w.episodes("buffer", &self.buffer);
        w.episodes("resting", self.resting.iter().map(|(e, _)| e));
        w.value("resting_at", &self.resting.iter().map(|(_, t)| *t).collect::<Vec<_>>());
        w.episodes("demos", &self.demos);
        w.value("demos_resting", &self.demos_resting);
        let counters = GcslCounters { env_steps: self.env_steps, updates: self.updates, episodes: self.episodes_done, act_clock: self.act_clock };
        w.record(&Record {
            rng: self.rng.clone(),
            act_rng: self.act_rng.clone(),
            counters,
            commanded: self.commanded.map(|(x, y)| (x.to_bits(), y.to_bits())),
            demos_recorded: self.demos_recorded,
            diverged: self.diverged.clone(),
        });
        Ok(())
    }

    fn read_state(&mut self, r: &StateReader) -> Result<(), AgentError> {
        r.adam("policy", &mut self.optimizer, self.policy.params())?;
        let max = self.config.buffer_episodes;
        self.buffer = r.episodes("buffer", false, max)?.into();
        let resting = r.episodes("resting", false, max)?;
        let resting_at: Vec<usize> = r.value("resting_at")?;
        if resting_at.len() != resting.len() || resting.iter().zip(&resting_at).any(|(e, &t)| t > e.len()) {
            return Err(AgentError::Unsupported("the saved resting episodes and their states at rest do not match".into()));
        }
        self.resting = resting.into_iter().zip(resting_at).collect();
        self.demos = r.episodes("demos", false, MAX_DEMO_EPISODES as usize)?;
        self.demos_resting = r.value("demos_resting")?;
        if self.demos_resting.iter().any(|&(d, t)| self.demos.get(d).is_none_or(|e| t > e.len())) {
            return Err(AgentError::Unsupported("the saved demonstrations at rest do not match the demonstrations".into()));
        }
        let Record { rng, act_rng, counters: c, commanded, demos_recorded, diverged } = r.record()?;
        self.commanded = commanded.map(|(x, y)| (f32::from_bits(x), f32::from_bits(y)));
        (self.rng, self.act_rng, self.demos_recorded, self.diverged) = (rng, act_rng, demos_recorded, diverged);
        (self.env_steps, self.updates, self.episodes_done) = (c.env_steps, c.updates, c.episodes);
        self.act_clock = c.act_clock % self.config.command_horizon;
        Ok(())
    }

    fn goal_command(&mut self) -> Option<&mut dyn GoalCommand> {
        Some(self)
    }
}

/// What GCSL's training state holds beside its tensors and episode sets, by name.
#[derive(Serialize, Deserialize)]
struct Record {
    rng: Rng,
    act_rng: Rng,
    counters: GcslCounters,
    /// The commanded goal as f32 bit patterns: a JSON round trip of floats is not exact.
    commanded: Option<(u32, u32)>,
    demos_recorded: bool,
    /// Absent from files saved before GCSL had the guard: not diverged.
    #[serde(default)]
    diverged: DivergenceGuard,
}

/// Files saved before the counters had names hold them as an array in this order.
#[derive(Serialize, Deserialize)]
struct GcslCounters {
    env_steps: u64,
    updates: u64,
    /// Episodes finished.
    episodes: u64,
    /// Steps since the goal was last commanded in `act`.
    act_clock: usize,
}

impl GoalCommand for Gcsl {
    fn set_goal(&mut self, terrain: &Terrain, x: f32) -> Result<(f32, f32), GoalError> {
        Gcsl::set_goal(self, terrain, x)
    }

    fn clear_goal(&mut self) {
        Gcsl::clear_goal(self)
    }

    fn goal(&self) -> (f32, f32) {
        Gcsl::goal(self)
    }

    fn evaluate_goals(&self, choice: GoalChoice, first_seed: u64, episodes: usize) -> Result<GoalStats, AgentError> {
        Gcsl::evaluate_goals(self, choice, first_seed, episodes)
    }

    fn goal_tolerance(&self) -> f64 {
        self.config.success_x
    }
}
