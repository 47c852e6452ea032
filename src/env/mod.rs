//! Gymnasium's LunarLander-v3 (and LunarLanderContinuous-v3) re-made on rapier2d.
//!
//! The behaviour follows the written specification of the original (constants, reset, terrain,
//! legs and joints, engine impulses and their dispersion, observation, reward shaping,
//! termination, wind) formula by formula; `src/env/README.md` lists what differs from Box2D and
//! why. The shape of the API is Gymnasium's:
//!
//! ```
//! use lunar_lab::env::{heuristic, Config, LunarLander};
//! let mut env = LunarLander::new(Config::default()).unwrap();
//! let mut obs = env.reset(0);
//! let mut ret = 0.0;
//! loop {
//!     let step = env.step(heuristic(&obs, false));
//!     ret += step.reward;
//!     obs = step.obs;
//!     if step.terminated || step.truncated { break; }
//! }
//! assert!(ret > 0.0);
//! ```
//!
//! Determinism: the only randomness is the episode's [`Rng`] seeded by `reset(seed)`, drawn in the
//! original's order (12 terrain heights, the two components of the initial push, the two wind
//! phases if wind is on, then two dispersion numbers every step). The step path uses `libm` for
//! its trigonometry and rapier's `enhanced-determinism`, so the same seed and actions give
//! bit-identical observations natively and in wasm32.

mod heuristic;
mod physics;
mod render;
mod reward;
mod snapshot;
mod soak;
mod terrain;
mod vec_env;

use serde::{Deserialize, Serialize};

use crate::rng::Rng;
pub use heuristic::heuristic;
pub use physics::{ANGULAR_SLEEP_TOLERANCE, LINEAR_SLEEP_TOLERANCE, TIME_TO_SLEEP};
pub use soak::{RandomRun, random_run};
pub use render::{EngineFiring, Engines, RenderState};
pub use reward::{MAX_REWARD_WEIGHT, REWARD_TERMS, RewardTermInfo, RewardTerms, RewardWeights, ShapingParts};
pub use snapshot::{CHECKPOINT_EVERY, Snapshot, Timeline};
pub use terrain::{CHUNKS, Terrain};
pub use vec_env::{EpisodeEnd, ReplayState, VecEnv, VecStep, episode_seed};

use physics::World;

// ---- The original's constants (spec §1), by their names there. ----------------------------------

/// Control rate; one physics step of 1/FPS s per env step.
pub const FPS: f64 = 50.0;
/// Pixels per world unit.
pub const SCALE: f64 = 30.0;
pub const MAIN_ENGINE_POWER: f64 = 13.0;
pub const SIDE_ENGINE_POWER: f64 = 0.6;
/// Largest magnitude of each component of the initial random force on the hull.
pub const INITIAL_RANDOM: f64 = 1000.0;
/// Hull polygon in pixels (divided by `SCALE` for the body).
pub const LANDER_POLY: [(f64, f64); 6] = [
    (-14.0, 17.0),
    (-17.0, 0.0),
    (-17.0, -10.0),
    (17.0, -10.0),
    (17.0, 0.0),
    (14.0, 17.0),
];
pub const LEG_AWAY: f64 = 20.0;
pub const LEG_DOWN: f64 = 18.0;
/// Leg box half-extents in pixels.
pub const LEG_W: f64 = 2.0;
pub const LEG_H: f64 = 8.0;
pub const LEG_SPRING_TORQUE: f64 = 40.0;
pub const SIDE_ENGINE_HEIGHT: f64 = 14.0;
pub const SIDE_ENGINE_AWAY: f64 = 12.0;
pub const MAIN_ENGINE_Y_LOCATION: f64 = 4.0;
pub const VIEWPORT_W: f64 = 600.0;
pub const VIEWPORT_H: f64 = 400.0;
/// World width (20) and height (13.33) in world units.
pub const W: f64 = VIEWPORT_W / SCALE;
pub const H: f64 = VIEWPORT_H / SCALE;

/// The x of the side-engine impulse point uses 17 px where the y uses `SIDE_ENGINE_HEIGHT` (14):
/// an upstream quirk that moves the point with the orientation. Kept, as the spec asks.
const SIDE_ENGINE_X_QUIRK: f64 = 17.0;

pub const OBS_DIM: usize = 8;
pub const N_DISCRETE_ACTIONS: usize = 4;
pub const CONT_ACTION_DIM: usize = 2;
pub type Obs = [f32; OBS_DIM];

/// Gymnasium's observation-space bounds (observations are not clipped to them).
pub const OBS_LOW: Obs = [-2.5, -2.5, -10.0, -10.0, -core::f32::consts::TAU, -10.0, -0.0, -0.0];
pub const OBS_HIGH: Obs = [2.5, 2.5, 10.0, 10.0, core::f32::consts::TAU, 10.0, 1.0, 1.0];

// ---- Configuration ------------------------------------------------------------------------------

/// The range a number of the [`Config`] must lie in: what `validate` checks, and what help texts
/// and the page's settings form show.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Bounds {
    pub min: f32,
    pub max: f32,
    /// Both ends excluded (else both included).
    pub exclusive: bool,
    /// The range in words, as the error message says it.
    pub expected: &'static str,
}

impl Bounds {
    pub fn contains(&self, value: f32) -> bool {
        if self.exclusive { value > self.min && value < self.max } else { (self.min..=self.max).contains(&value) }
    }
}

/// Gymnasium asserts the same range.
pub const GRAVITY_BOUNDS: Bounds = Bounds { min: -12.0, max: 0.0, exclusive: true, expected: "a number strictly between -12 and 0" };
/// Gymnasium only warns beyond these (its documented ranges).
pub const WIND_POWER_BOUNDS: Bounds = Bounds { min: 0.0, max: 20.0, exclusive: false, expected: "a number in [0, 20]" };
pub const TURBULENCE_POWER_BOUNDS: Bounds = Bounds { min: 0.0, max: 2.0, exclusive: false, expected: "a number in [0, 2]" };

/// The constructor arguments of Gymnasium's `LunarLander`, plus the TimeLimit of `gym.make`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// `LunarLanderContinuous-v3` when true: actions are `[main, lateral]` in [-1, 1].
    pub continuous: bool,
    /// Vertical gravity, strictly between -12 and 0 (Gymnasium asserts the same).
    pub gravity: f32,
    /// Adds the original's deterministic wind and turbulence while no leg touches.
    pub enable_wind: bool,
    /// Peak wind force, in [0, 20].
    pub wind_power: f32,
    /// Peak turbulence torque, in [0, 2].
    pub turbulence_power: f32,
    /// Episodes are truncated after this many steps (the reset's own step not counted).
    pub max_episode_steps: u32,
    /// A multiplier per reward term (all 1: Gymnasium's reward). Left out of the serialised form
    /// while standard, so configs and files written before the weights existed read the same.
    #[serde(skip_serializing_if = "RewardWeights::is_standard")]
    pub reward_weights: RewardWeights,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            continuous: false,
            gravity: -10.0,
            enable_wind: false,
            wind_power: 15.0,
            turbulence_power: 1.5,
            max_episode_steps: 1000,
            reward_weights: RewardWeights::default(),
        }
    }
}

impl Config {
    /// Rejects values the original rejects (gravity) or only warns about (wind and turbulence
    /// beyond their documented ranges): a silently odd environment is worse than an error.
    pub fn validate(&self) -> Result<(), EnvError> {
        let check = |field: &'static str, value: f32, bounds: Bounds| {
            if value.is_finite() && bounds.contains(value) {
                Ok(())
            } else {
                Err(EnvError::InvalidConfig {
                    field,
                    value: value.to_string(),
                    expected: bounds.expected,
                })
            }
        };
        check("gravity", self.gravity, GRAVITY_BOUNDS)?;
        check("wind_power", self.wind_power, WIND_POWER_BOUNDS)?;
        check("turbulence_power", self.turbulence_power, TURBULENCE_POWER_BOUNDS)?;
        if self.max_episode_steps == 0 {
            return Err(EnvError::InvalidConfig {
                field: "max_episode_steps",
                value: "0".into(),
                expected: "at least 1",
            });
        }
        self.reward_weights.validate()
    }
}

/// What can go wrong when building or driving an environment.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvError {
    #[error("invalid environment config: {field} = {value}, expected {expected}")]
    InvalidConfig {
        field: &'static str,
        value: String,
        expected: &'static str,
    },
    #[error("a {got} action was given to a {expected} environment")]
    WrongActionKind {
        expected: &'static str,
        got: &'static str,
    },
    #[error("discrete action {0} is out of range (the actions are 0, 1, 2, 3)")]
    ActionOutOfRange(u8),
    #[error("a vectorised environment needs at least one environment")]
    NoEnvironments,
    #[error("expected one action per environment ({expected}), got {got}")]
    ActionCount { expected: usize, got: usize },
    #[error("cannot rebuild the environments from a saved state: {0}")]
    Replay(String),
    #[error("reward weights: {0} (the terms are distance, speed, angle, legs, main_engine, side_engine, crash, rest)")]
    RewardWeights(String),
    #[error("cannot restore a snapshot: {0}")]
    Snapshot(String),
}

// ---- Actions, steps, outcomes -------------------------------------------------------------------

/// An action for either variant of the environment.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Action {
    /// 0 no-op, 1 left orientation engine, 2 main engine, 3 right orientation engine.
    Discrete(u8),
    /// `[main throttle, lateral]`, each clipped to [-1, 1]: main fires above 0 (50–100 %),
    /// the lateral engines fire beyond ±0.5.
    Continuous([f32; 2]),
}

impl Action {
    /// The action that fires the engines a pilot holds (the page's keys): in the discrete env one
    /// engine per step — the main engine if it is held, else the left, else the right; in the
    /// continuous env full main throttle when `main` (else off) and full lateral thrust towards
    /// the side engine held (none, or both: no lateral thrust).
    pub fn from_thrusters(main: bool, left: bool, right: bool, continuous: bool) -> Action {
        if continuous {
            let lateral = f32::from(u8::from(right)) - f32::from(u8::from(left));
            Action::Continuous([if main { 1.0 } else { -1.0 }, lateral])
        } else if main {
            Action::Discrete(2)
        } else if left {
            Action::Discrete(1)
        } else if right {
            Action::Discrete(3)
        } else {
            Action::Discrete(0)
        }
    }

    fn kind(&self) -> &'static str {
        match self {
            Action::Discrete(_) => "discrete",
            Action::Continuous(_) => "continuous",
        }
    }
}

/// Why an episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Outcome {
    /// The lander came to rest (+100).
    Landed,
    /// The hull touched the ground (−100).
    Crashed,
    /// |x| ≥ 1: the lander left the screen sideways (−100).
    OutOfBounds,
    /// `max_episode_steps` reached without any of the above.
    TimeLimit,
}

/// The result of one `step`, as Gymnasium's `(obs, reward, terminated, truncated)` plus why the
/// episode ended when it did and what the reward is made of.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    pub obs: Obs,
    /// The reward the env gives: Gymnasium's, or the reshaped one under non-standard
    /// `Config::reward_weights` (the weighted sum of `terms`).
    pub reward: f32,
    /// Gymnasium's reward for this step whatever the weights (equal to `reward` under the
    /// standard weights), so a reshaped run is still scored on the standard task.
    pub standard_reward: f32,
    /// Gymnasium's reward split into its terms (unweighted): they sum to `standard_reward`.
    pub terms: RewardTerms,
    pub terminated: bool,
    pub truncated: bool,
    pub outcome: Option<Outcome>,
}

/// A uniformly random action (what the reference "random actions" figures use).
pub fn random_action(rng: &mut Rng, continuous: bool) -> Action {
    if continuous {
        Action::Continuous([rng.uniform_f32(-1.0, 1.0), rng.uniform_f32(-1.0, 1.0)])
    } else {
        Action::Discrete(rng.below(N_DISCRETE_ACTIONS as u64) as u8)
    }
}

// ---- The formulas of the step, as pure functions (the step uses exactly these) -------------------

/// The un-rounded observation (spec §4.5) from the hull's body-origin position, centre-of-mass
/// velocity, unwrapped angle and angular velocity, and the leg contact flags. The reward is
/// computed from these f64 values, the agent sees them rounded to f32.
pub fn observation_f64(
    position: [f32; 2],
    linvel: [f32; 2],
    angle: f64,
    angvel: f32,
    leg_contact: [bool; 2],
    helipad_y: f64,
) -> [f64; OBS_DIM] {
    [
        (position[0] as f64 - W / 2.0) / (W / 2.0),
        (position[1] as f64 - (helipad_y + LEG_DOWN / SCALE)) / (H / 2.0),
        linvel[0] as f64 * (W / 2.0) / FPS,
        linvel[1] as f64 * (H / 2.0) / FPS,
        angle,
        20.0 * angvel as f64 / FPS,
        if leg_contact[0] { 1.0 } else { 0.0 },
        if leg_contact[1] { 1.0 } else { 0.0 },
    ]
}

/// Rounds an f64 observation to what the agent sees.
pub fn to_obs(state: &[f64; OBS_DIM]) -> Obs {
    core::array::from_fn(|i| state[i] as f32)
}

/// The potential whose increase is the shaped reward (spec §4.6): closer, slower, more upright,
/// and legs on the ground are better.
pub fn shaping(state: &[f64; OBS_DIM]) -> f64 {
    -100.0 * libm::sqrt(state[0] * state[0] + state[1] * state[1])
        - 100.0 * libm::sqrt(state[2] * state[2] + state[3] * state[3])
        - 100.0 * state[4].abs()
        + 10.0 * state[6]
        + 10.0 * state[7]
}

/// Fuel cost of one step: 0.30 per unit of main power, 0.03 per unit of side power.
pub fn fuel_cost(main_power: f64, side_power: f64) -> f64 {
    main_power * 0.30 + side_power * 0.03
}

/// The original's wind and turbulence profile at phase `index`, before scaling by its power:
/// `tanh(sin(0.02 i) + sin(π 0.01 i))`.
pub fn wind_profile(index: i64) -> f64 {
    let i = index as f64;
    libm::tanh(libm::sin(0.02 * i) + libm::sin(core::f64::consts::PI * 0.01 * i))
}

/// Engine throttles decoded from an action: main power, and (direction, power) of the lateral
/// engine.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Throttle {
    main: Option<f64>,
    side: Option<(f64, f64)>,
}

fn decode_action(action: Action, continuous: bool) -> Result<Throttle, EnvError> {
    match (action, continuous) {
        (Action::Discrete(a), false) => match a {
            0 => Ok(Throttle { main: None, side: None }),
            1 | 3 => Ok(Throttle {
                main: None,
                side: Some((a as f64 - 2.0, 1.0)),
            }),
            2 => Ok(Throttle {
                main: Some(1.0),
                side: None,
            }),
            _ => Err(EnvError::ActionOutOfRange(a)),
        },
        (Action::Continuous(a), true) => {
            // NaN compares false everywhere below, so a NaN action fires nothing (as in numpy).
            let main_in = a[0].clamp(-1.0, 1.0) as f64;
            let side_in = a[1].clamp(-1.0, 1.0) as f64;
            let main = (main_in > 0.0).then(|| (main_in.clamp(0.0, 1.0) + 1.0) * 0.5);
            let side =
                (side_in.abs() > 0.5).then(|| (side_in.signum(), side_in.abs().clamp(0.5, 1.0)));
            Ok(Throttle { main, side })
        }
        (other, continuous) => Err(EnvError::WrongActionKind {
            expected: if continuous { "continuous" } else { "discrete" },
            got: other.kind(),
        }),
    }
}

// ---- The environment ----------------------------------------------------------------------------

/// One LunarLander environment. A clone is an independent copy of it at this moment (see
/// [`Snapshot`]).
#[derive(Clone)]
pub struct LunarLander {
    config: Config,
    rng: Rng,
    terrain: Terrain,
    world: World,
    /// Whether far-from-ground steps take the single-substep path (see `physics::World::step`).
    flight_steps: bool,
    prev_shaping: Option<f64>,
    /// The potential's parts at the previous step, whose differences are the shaping terms.
    prev_parts: Option<ShapingParts>,
    wind_idx: i64,
    torque_idx: i64,
    /// Steps since reset, the reset's own step not counted (Gymnasium's TimeLimit count).
    steps: u32,
    done: bool,
    obs: Obs,
    engines: Engines,
    wind: Option<[f32; 2]>,
}

/// What one physics step produced, before the time limit is applied.
struct CoreStep {
    obs: Obs,
    reward: f64,
    standard_reward: f64,
    terms: RewardTerms,
    terminated: bool,
    outcome: Option<Outcome>,
}

impl LunarLander {
    /// A validated environment, already reset with seed 0.
    pub fn new(config: Config) -> Result<Self, EnvError> {
        config.validate()?;
        let mut rng = Rng::new(0);
        let terrain = Terrain::generate(&mut rng);
        let world = World::new(&terrain, config.gravity);
        let mut env = LunarLander {
            config,
            rng,
            terrain,
            world,
            flight_steps: true,
            prev_shaping: None,
            prev_parts: None,
            wind_idx: 0,
            torque_idx: 0,
            steps: 0,
            done: false,
            obs: [0.0; OBS_DIM],
            engines: Engines::default(),
            wind: None,
        };
        env.reset(0);
        Ok(env)
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Starts a new episode: new terrain and a new world from `seed`, the random initial push,
    /// then one no-op step whose observation is returned (as Gymnasium's reset does).
    pub fn reset(&mut self, seed: u64) -> Obs {
        self.rng = Rng::new(seed);
        self.terrain = Terrain::generate(&mut self.rng);
        self.world = World::new(&self.terrain, self.config.gravity);
        self.world.set_flight_steps(self.flight_steps);
        let fx = self.rng.uniform_f64(-INITIAL_RANDOM, INITIAL_RANDOM);
        let fy = self.rng.uniform_f64(-INITIAL_RANDOM, INITIAL_RANDOM);
        self.world.apply_force_to_center([fx as f32, fy as f32]);
        if self.config.enable_wind {
            self.wind_idx = self.rng.range_i64(-9999, 9999);
            self.torque_idx = self.rng.range_i64(-9999, 9999);
        }
        self.prev_shaping = None;
        self.prev_parts = None;
        self.steps = 0;
        self.done = false;
        let noop = if self.config.continuous {
            Action::Continuous([0.0, 0.0])
        } else {
            Action::Discrete(0)
        };
        let first = self
            .advance(noop)
            .expect("the no-op matches the configured action kind");
        self.obs = first.obs;
        self.obs
    }

    /// Advances one step. Panics if the action's kind does not match `config.continuous` or a
    /// discrete action is not in 0..4; use [`LunarLander::try_step`] to get an error instead.
    pub fn step(&mut self, action: Action) -> Step {
        match self.try_step(action) {
            Ok(step) => step,
            Err(e) => panic!("LunarLander::step: {e}"),
        }
    }

    /// Advances one step, or explains why the action is not valid (nothing changes then).
    ///
    /// Stepping on after an episode ended keeps simulating, as Gymnasium does; callers reset.
    pub fn try_step(&mut self, action: Action) -> Result<Step, EnvError> {
        let core = self.advance(action)?;
        self.steps = self.steps.saturating_add(1);
        let truncated = self.steps >= self.config.max_episode_steps;
        let outcome = core
            .outcome
            .or(truncated.then_some(Outcome::TimeLimit));
        self.done |= core.terminated || truncated;
        self.obs = core.obs;
        Ok(Step {
            obs: core.obs,
            reward: core.reward as f32,
            standard_reward: core.standard_reward as f32,
            terms: core.terms,
            terminated: core.terminated,
            truncated,
            outcome,
        })
    }

    /// Gymnasium's `step` without the TimeLimit wrapper (spec §4, in its order).
    fn advance(&mut self, action: Action) -> Result<CoreStep, EnvError> {
        let throttle = decode_action(action, self.config.continuous)?;

        // 1. Wind and turbulence, only while airborne.
        self.wind = None;
        if self.config.enable_wind && !(self.world.leg_contact(0) || self.world.leg_contact(1)) {
            let wind = wind_profile(self.wind_idx) * self.config.wind_power as f64;
            self.wind_idx += 1;
            self.world.apply_force_to_center([wind as f32, 0.0]);
            let torque = wind_profile(self.torque_idx) * self.config.turbulence_power as f64;
            self.torque_idx += 1;
            self.world.apply_torque(torque as f32);
            self.wind = Some([wind as f32, torque as f32]);
        }

        // 3. Engine impulses at the dispersed points, relative to the hull's body origin.
        let (hull, angle) = self.world.hull_state();
        let tip = (libm::sin(angle), libm::cos(angle));
        let side = (-tip.1, tip.0);
        let dispersion = [
            self.rng.uniform_f64(-1.0, 1.0) / SCALE,
            self.rng.uniform_f64(-1.0, 1.0) / SCALE,
        ];
        let p = (hull.position[0] as f64, hull.position[1] as f64);
        self.engines = Engines::default();

        let mut main_power = 0.0;
        if let Some(m) = throttle.main {
            let ox = tip.0 * (MAIN_ENGINE_Y_LOCATION / SCALE + 2.0 * dispersion[0])
                + side.0 * dispersion[1];
            let oy = -tip.1 * (MAIN_ENGINE_Y_LOCATION / SCALE + 2.0 * dispersion[0])
                - side.1 * dispersion[1];
            let point = [(p.0 + ox) as f32, (p.1 + oy) as f32];
            let impulse = [
                (-ox * MAIN_ENGINE_POWER * m) as f32,
                (-oy * MAIN_ENGINE_POWER * m) as f32,
            ];
            self.world.apply_impulse_at(impulse, point);
            self.engines.main = Some(EngineFiring {
                point,
                impulse,
                power: m as f32,
            });
            main_power = m;
        }

        let mut side_power = 0.0;
        if let Some((direction, s)) = throttle.side {
            let lateral = 3.0 * dispersion[1] + direction * SIDE_ENGINE_AWAY / SCALE;
            let ox = tip.0 * dispersion[0] + side.0 * lateral;
            let oy = -tip.1 * dispersion[0] - side.1 * lateral;
            let point = [
                (p.0 + ox - tip.0 * SIDE_ENGINE_X_QUIRK / SCALE) as f32,
                (p.1 + oy + tip.1 * SIDE_ENGINE_HEIGHT / SCALE) as f32,
            ];
            let impulse = [
                (-ox * SIDE_ENGINE_POWER * s) as f32,
                (-oy * SIDE_ENGINE_POWER * s) as f32,
            ];
            self.world.apply_impulse_at(impulse, point);
            let firing = Some(EngineFiring {
                point,
                impulse,
                power: s as f32,
            });
            if direction < 0.0 {
                self.engines.left = firing;
            } else {
                self.engines.right = firing;
            }
            side_power = s;
        }

        // 4. Physics.
        self.world.step();

        // 5.–6. Observation and shaped reward. The reward is Gymnasium's formula as written (the
        // potential's difference); its terms are the differences of the potential's parts, whose
        // sum differs from it by f64 rounding only (tests/reward_terms.rs).
        let state = self.state_f64();
        let shaping_now = shaping(&state);
        let parts_now = ShapingParts::of(&state);
        let mut reward = match self.prev_shaping {
            Some(prev) => shaping_now - prev,
            None => 0.0,
        };
        let mut terms = RewardTerms::fuel(main_power, side_power);
        if let Some(prev) = self.prev_parts {
            terms.set_shaping(&parts_now, &prev);
        }
        self.prev_shaping = Some(shaping_now);
        self.prev_parts = Some(parts_now);
        reward -= fuel_cost(main_power, side_power);

        // 7. Termination; coming to rest overrides a crash in the same step, as in the original.
        let mut terminated = false;
        let mut outcome = None;
        if self.world.game_over() || state[0].abs() >= 1.0 {
            terminated = true;
            reward = -100.0;
            outcome = Some(if self.world.game_over() {
                Outcome::Crashed
            } else {
                Outcome::OutOfBounds
            });
        }
        if !self.world.awake() {
            terminated = true;
            reward = 100.0;
            outcome = Some(Outcome::Landed);
        }
        if let Some(outcome) = outcome {
            terms = RewardTerms::terminal(outcome);
        }
        let weights = &self.config.reward_weights;
        let shaped = if weights.is_standard() { reward } else { terms.weighted_sum(weights) };
        Ok(CoreStep {
            obs: to_obs(&state),
            reward: shaped,
            standard_reward: reward,
            terms,
            terminated,
            outcome,
        })
    }

    fn state_f64(&self) -> [f64; OBS_DIM] {
        let (hull, angle) = self.world.hull_state();
        observation_f64(
            hull.position,
            hull.linvel,
            angle,
            hull.angvel,
            [self.world.leg_contact(0), self.world.leg_contact(1)],
            self.terrain.helipad_y,
        )
    }

    /// The latest observation (of the last reset or step).
    pub fn obs(&self) -> Obs {
        self.obs
    }

    /// Steps taken since the last reset.
    pub fn episode_steps(&self) -> u32 {
        self.steps
    }

    /// Whether the current episode has terminated or been truncated.
    pub fn is_done(&self) -> bool {
        self.done
    }

    pub fn terrain(&self) -> &Terrain {
        &self.terrain
    }

    /// Wind force and turbulence torque applied during the last step (`None` when wind is off or
    /// a leg touched the ground at the start of the step).
    pub fn last_wind(&self) -> Option<[f32; 2]> {
        self.wind
    }

    /// Box2D's joint angles (leg minus hull minus the reference angle) of both legs, for tests
    /// of the leg mechanics.
    pub fn leg_joint_angles(&self) -> [f32; 2] {
        [self.world.leg_joint_angle(0), self.world.leg_joint_angle(1)]
    }

    /// Masses of hull, legs[0], legs[1] as the physics engine computed them from the densities.
    pub fn body_masses(&self) -> [f32; 3] {
        self.world.masses()
    }

    /// Moves the lander rigidly to a constructed state (world position of the hull's body
    /// origin, angle, the velocity of its centre of mass as Box2D's `linearVelocity`, spin) and
    /// makes the next reward a difference from that state.
    /// For tests and tools; not part of the Gymnasium API.
    #[doc(hidden)]
    pub fn set_hull_state_for_test(
        &mut self,
        position: [f32; 2],
        angle: f32,
        linvel: [f32; 2],
        angvel: f32,
    ) -> Obs {
        self.world.set_hull_state(position, angle, linvel, angvel);
        let state = self.state_f64();
        self.prev_shaping = Some(shaping(&state));
        self.prev_parts = Some(ShapingParts::of(&state));
        self.done = false;
        self.obs = to_obs(&state);
        self.obs
    }

    /// Runs every step with the full substepped solver from the next reset on when `enabled` is
    /// false, instead of the single-substep path far from the ground. For tests and tools that
    /// measure what that path changes; not part of the Gymnasium API.
    #[doc(hidden)]
    pub fn set_flight_steps_for_test(&mut self, enabled: bool) {
        self.flight_steps = enabled;
    }

    /// A serialisable snapshot of the scene for the canvas.
    pub fn render_state(&self) -> RenderState {
        RenderState {
            world_size: [W as f32, H as f32],
            hull: self.world.hull_polygon(),
            legs: [self.world.leg_polygon(0), self.world.leg_polygon(1)],
            leg_contact: [self.world.leg_contact(0), self.world.leg_contact(1)],
            terrain: self
                .terrain
                .chunk_x
                .iter()
                .zip(&self.terrain.smooth_y)
                .map(|(&x, &y)| [x as f32, y as f32])
                .collect(),
            pad_x: [
                self.terrain.helipad_x1 as f32,
                self.terrain.helipad_x2 as f32,
            ],
            pad_y: self.terrain.helipad_y as f32,
            engines: self.engines,
            wind: self.wind,
            step: self.steps,
            done: self.done,
        }
    }
}
