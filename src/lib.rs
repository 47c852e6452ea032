//! Lunar Lab: Gymnasium's LunarLander-v3 re-made on rapier2d, with reinforcement- and
//! imitation-learning agents on candle, built once for native and for wasm32.
//!
//! Modules import downward only (`tests/structure.rs` prints the edges and fails on a cycle):
//! `rng` at the bottom; `env` on it, `eval` and `demos` on `env`, `nn` beside them on `rng`;
//! `agents` on all of those; `session` and `sb3` on `agents`; `pretrain` on `session`; the `wasm`
//! facade and the `lunar` CLI on top, and `www/` over the facade. `stats` and `tune` (samplers and
//! pruners) are leaves; `experiment` (runs over seeds) and `study` (hyperparameter searches) sit on
//! `session`.

pub mod agents;
pub mod demos;
pub mod env;
pub mod eval;
pub mod experiment;
pub mod learning_report;
pub mod nn;
pub mod pretrain;
pub mod rng;
pub mod sb3;
pub mod session;
pub mod stats;
pub mod study;
pub mod tune;
#[cfg(target_arch = "wasm32")]
pub mod wasm;
