//! Lunar Lab: Gymnasium's LunarLander-v3 re-made on rapier2d, with reinforcement- and
//! imitation-learning agents on candle, built once for native and for wasm32.
//!
//! Data flows one way: `env`, `eval` <- `nn` <- `agents` <- `session`, `pretrain`, `sb3` <- (`wasm`
//! facade | `lunar` CLI) <- `www/`.

pub mod agents;
pub mod demos;
pub mod env;
pub mod eval;
pub mod experiment;
pub mod nn;
pub mod pretrain;
pub mod rng;
pub mod sb3;
pub mod session;
pub mod stats;
#[cfg(target_arch = "wasm32")]
pub mod wasm;
