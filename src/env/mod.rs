//! LunarLander-v3 on rapier2d. See `src/env/README.md` for what differs from Box2D and why.
//!
//! CONTRACT (filled in by the environment work; other modules code against these signatures):
//!
//! ```ignore
//! #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)] #[serde(default, deny_unknown_fields)]
//! pub struct Config { pub continuous: bool, pub gravity: f32, pub enable_wind: bool,
//!                     pub wind_power: f32, pub turbulence_power: f32, pub max_episode_steps: u32 }
//! impl Default for Config  // Gymnasium's defaults: false, -10, false, 15, 1.5, 1000
//! impl Config { pub fn validate(&self) -> Result<(), EnvError> }
//! #[derive(Debug, thiserror::Error)] pub enum EnvError { .. }   // clear messages
//!
//! #[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
//! pub enum Action { Discrete(u8), Continuous([f32; 2]) }
//! pub const OBS_DIM: usize = 8; pub const N_DISCRETE_ACTIONS: usize = 4; pub const CONT_ACTION_DIM: usize = 2;
//! pub type Obs = [f32; OBS_DIM];
//! #[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
//! pub enum Outcome { Landed, Crashed, OutOfBounds, TimeLimit }
//! #[derive(Clone, Copy, Debug)]
//! pub struct Step { pub obs: Obs, pub reward: f32, pub terminated: bool, pub truncated: bool,
//!                   pub outcome: Option<Outcome> }
//! pub struct LunarLander;
//! impl LunarLander {
//!     pub fn new(config: Config) -> Result<Self, EnvError>;
//!     pub fn config(&self) -> &Config;
//!     pub fn reset(&mut self, seed: u64) -> Obs;
//!     pub fn step(&mut self, action: Action) -> Step;   // panics only on a wrong action kind
//!     pub fn render_state(&self) -> RenderState;        // render.rs, Serialize
//! }
//! pub fn heuristic(obs: &Obs, continuous: bool) -> Action;   // heuristic.rs
//! pub fn random_action(rng: &mut crate::rng::Rng, continuous: bool) -> Action;
//!
//! // vec_env.rs: N envs stepped together with auto-reset; env i of a VecEnv seeded with `seed`
//! // uses episode seeds derived deterministically from (seed, i, episode index).
//! pub struct VecStep { pub step: Step, pub next_obs: Obs, pub episode: Option<EpisodeEnd> }
//! //   next_obs = the reset observation when the episode ended, else step.obs
//! pub struct EpisodeEnd { pub ret: f32, pub len: u32, pub outcome: Outcome }
//! pub struct VecEnv;
//! impl VecEnv { pub fn new(config: Config, n: usize, seed: u64) -> Result<Self, EnvError>;
//!               pub fn len(&self) -> usize; pub fn obs(&self) -> &[Obs];
//!               pub fn step(&mut self, actions: &[Action]) -> Vec<VecStep>; }
//! ```
//!
//! crate::rng::Rng: `Rng::new(seed: u64)`, `next_u64`, `uniform_f64(lo, hi)`, `uniform_f32(lo, hi)`,
//! `below(n: u64) -> u64`, `normal_f32() -> f32`, `split(&mut self) -> Rng` — platform-independent.
