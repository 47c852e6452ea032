//! Exact snapshots of an environment, and the timeline of one flight that any of its steps can be
//! brought back from.
//!
//! A [`Snapshot`] is the whole environment at one moment: the rapier world (see `World`'s `Clone`),
//! the episode RNG, the previous potential, the wind phases and the counters. Restoring it and
//! stepping on with the same actions gives the same observations, rewards and outcome bit for bit,
//! natively and in wasm32 (tests/snapshot.rs).
//!
//! A flight is its seed and its actions, so any step of it can also be rebuilt by replaying them
//! from reset. A [`Timeline`] combines both: it keeps a snapshot every [`CHECKPOINT_EVERY`] steps
//! and replays at most that many actions from the nearest one (docs/timeline.md has the figures
//! behind the choice).

use super::{Action, Config, EnvError, LunarLander, Obs, Step};

/// Steps between a [`Timeline`]'s snapshots: a seek replays fewer than this many steps.
pub const CHECKPOINT_EVERY: usize = 10;

/// An environment at one moment, to [`LunarLander::restore`] later. Opaque; cloning it is cheap
/// compared with replaying (about 29 KB of rapier state).
#[derive(Clone)]
pub struct Snapshot {
    env: Box<LunarLander>,
}

impl Snapshot {
    /// Steps since the reset the snapshot's episode started with.
    pub fn episode_steps(&self) -> u32 {
        self.env.episode_steps()
    }

    /// The observation at the snapshot.
    pub fn obs(&self) -> Obs {
        self.env.obs()
    }

    pub fn config(&self) -> &Config {
        self.env.config()
    }
}

impl LunarLander {
    /// The environment as it is now.
    pub fn snapshot(&self) -> Snapshot {
        Snapshot { env: Box::new(self.clone()) }
    }

    /// Puts the environment back to `snapshot`. The snapshot must come from an environment with
    /// the same config (another config is another task); nothing changes on error.
    pub fn restore(&mut self, snapshot: &Snapshot) -> Result<(), EnvError> {
        if snapshot.env.config() != self.config() {
            return Err(EnvError::Snapshot(format!(
                "it was taken in an environment with other settings ({:?}, this one has {:?})",
                snapshot.env.config(),
                self.config()
            )));
        }
        *self = (*snapshot.env).clone();
        Ok(())
    }
}

/// One flight (a seed and the actions flown from its reset) that can be put back to any of its
/// steps and flown on from there.
///
/// Flying on from an earlier step (a "retry from here") drops the steps after it: the timeline
/// always holds one line of steps, the new branch. A caller that keeps the parent flight keeps
/// its own copy of the actions (or another `Timeline`).
#[derive(Clone)]
pub struct Timeline {
    seed: u64,
    reset_obs: Obs,
    actions: Vec<Action>,
    steps: Vec<Step>,
    /// `checkpoints[i]`: the env after `i * CHECKPOINT_EVERY` actions.
    checkpoints: Vec<Snapshot>,
    /// The env after `position` actions.
    env: LunarLander,
    position: usize,
}

impl Timeline {
    /// A flight of `config` just reset with `seed`, no step taken.
    pub fn new(config: Config, seed: u64) -> Result<Self, EnvError> {
        let mut env = LunarLander::new(config)?;
        let reset_obs = env.reset(seed);
        Ok(Timeline {
            seed,
            reset_obs,
            actions: Vec::new(),
            steps: Vec::new(),
            checkpoints: vec![env.snapshot()],
            env,
            position: 0,
        })
    }

    /// The flight of `actions` from `reset(seed)`, positioned at its end. An action the env
    /// rejects, or actions beyond the step that ended the episode, are an error naming the step.
    pub fn record(config: Config, seed: u64, actions: &[Action]) -> Result<Self, EnvError> {
        let mut timeline = Timeline::new(config, seed)?;
        for (t, action) in actions.iter().enumerate() {
            if timeline.env.is_done() {
                return Err(EnvError::Replay(format!(
                    "the flight of seed {seed} ends after {t} steps, {} actions were given",
                    actions.len()
                )));
            }
            timeline.step(*action).map_err(|e| EnvError::Replay(format!("step {t}: {e}")))?;
        }
        Ok(timeline)
    }

    /// Takes `action` from the current position. Before the end of the flight, the steps after
    /// the current position are dropped first (the flight branches here). Nothing changes on error.
    pub fn step(&mut self, action: Action) -> Result<Step, EnvError> {
        let step = self.env.try_step(action)?;
        self.actions.truncate(self.position);
        self.steps.truncate(self.position);
        self.checkpoints.truncate(self.position / CHECKPOINT_EVERY + 1);
        self.actions.push(action);
        self.steps.push(step);
        self.position += 1;
        if self.position % CHECKPOINT_EVERY == 0 {
            self.checkpoints.push(self.env.snapshot());
        }
        Ok(step)
    }

    /// Puts the env back to just after step `k` (0: the reset), restoring the nearest snapshot
    /// at or before `k` and replaying the rest. `k` beyond the flight's length is an error.
    pub fn seek(&mut self, k: usize) -> Result<&LunarLander, EnvError> {
        if k > self.actions.len() {
            return Err(EnvError::Replay(format!("step {k} is past the flight's end (it has {} steps)", self.actions.len())));
        }
        if k != self.position {
            let base = (k / CHECKPOINT_EVERY).min(self.checkpoints.len() - 1);
            // Stepping on from the current position is cheaper when it is closer than the snapshot.
            let from_here = self.position < k && self.position >= base * CHECKPOINT_EVERY;
            if !from_here {
                self.env.restore(&self.checkpoints[base])?;
                self.position = base * CHECKPOINT_EVERY;
            }
            for t in self.position..k {
                self.env.try_step(self.actions[t])?;
            }
            self.position = k;
        }
        Ok(&self.env)
    }

    /// The env at the current position.
    pub fn env(&self) -> &LunarLander {
        &self.env
    }

    /// Steps taken from the reset to the current position.
    pub fn position(&self) -> usize {
        self.position
    }

    /// Steps in the flight.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The observation `reset(seed)` returned.
    pub fn reset_obs(&self) -> Obs {
        self.reset_obs
    }

    /// The flight's actions from its reset.
    pub fn actions(&self) -> &[Action] {
        &self.actions
    }

    /// What each action produced (observation, reward and its terms, termination).
    pub fn steps(&self) -> &[Step] {
        &self.steps
    }
}
