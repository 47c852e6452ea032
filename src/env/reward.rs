//! Gymnasium's reward in its terms, and the weights of the reward-shaping lab.
//!
//! Gymnasium's step reward is the change of a potential (closer to the pad, slower, more upright,
//! legs down are better) minus the fuel burnt, replaced by -100 on a crash or by +100 when the
//! lander comes to rest (spec §4.6–7). [`RewardTerms`] splits it: each part of the potential
//! contributes its own difference, each engine its fuel, and the terminal step its ±100 alone
//! (Gymnasium discards the potential's change and the fuel there, so those terms are 0 on it).

use serde::{Deserialize, Serialize};

use super::{EnvError, OBS_DIM, Outcome};

/// Gymnasium's potential, part by part (spec §4.6), at one state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShapingParts {
    /// -100 × distance from the pad's centre (in observation units).
    pub distance: f64,
    /// -100 × speed.
    pub speed: f64,
    /// -100 × |angle|.
    pub angle: f64,
    /// +10 per leg on the ground.
    pub legs: f64,
}

impl ShapingParts {
    /// The parts of `super::shaping(state)`, with its expressions (their sum is that potential up
    /// to the order of the additions).
    pub fn of(state: &[f64; OBS_DIM]) -> Self {
        ShapingParts {
            distance: -100.0 * libm::sqrt(state[0] * state[0] + state[1] * state[1]),
            speed: -100.0 * libm::sqrt(state[2] * state[2] + state[3] * state[3]),
            angle: -100.0 * state[4].abs(),
            legs: 10.0 * state[6] + 10.0 * state[7],
        }
    }
}

/// One step's Gymnasium reward, term by term. Their sum ([`RewardTerms::sum`]) is the step's
/// standard reward; a reshaped env's reward is [`RewardTerms::weighted_sum`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RewardTerms {
    /// Change of the potential's distance part (positive when the lander got closer to the pad).
    pub distance: f64,
    /// Change of its speed part (positive when the lander slowed down).
    pub speed: f64,
    /// Change of its angle part (positive when the lander became more upright).
    pub angle: f64,
    /// Change of its leg-contact part (+10 per leg that touched down, -10 per leg that lifted).
    pub legs: f64,
    /// Main-engine fuel: -0.30 × throttle.
    pub main_engine: f64,
    /// Side-engine fuel: -0.03 × throttle.
    pub side_engine: f64,
    /// -100 when the hull touched the ground or the lander left the screen (the step's whole reward).
    pub crash: f64,
    /// +100 when the lander came to rest (the step's whole reward).
    pub rest: f64,
}

/// How much each [`RewardTerms`] term counts in the env's reward: 1 everywhere is Gymnasium's
/// reward (the default), 0 leaves a term out, 2 doubles it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardWeights {
    pub distance: f32,
    pub speed: f32,
    pub angle: f32,
    pub legs: f32,
    pub main_engine: f32,
    pub side_engine: f32,
    pub crash: f32,
    pub rest: f32,
}

/// Largest weight magnitude accepted: beyond it one term drowns the rest (and a crash would cost
/// more than 10,000), which is a typo rather than an experiment.
pub const MAX_REWARD_WEIGHT: f32 = 100.0;

/// A term's name (as in [`RewardTerms`], [`RewardWeights`] and their JSON) and what Gymnasium's
/// reward gives for it, for help texts and the page.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RewardTermInfo {
    pub name: &'static str,
    pub about: &'static str,
    /// The family a person reads the term in (the page's totals, e.g. "rest +100, shaping +142,
    /// fuel -24"): `shaping` for the potential's parts, `fuel` for the engines, `crash`, `rest`.
    pub group: &'static str,
}

/// The terms in the order of [`RewardTerms::to_array`].
pub const REWARD_TERMS: [RewardTermInfo; 8] = [
    RewardTermInfo { name: "distance", about: "closer to the pad: the change of -100 x distance", group: "shaping" },
    RewardTermInfo { name: "speed", about: "slower: the change of -100 x speed", group: "shaping" },
    RewardTermInfo { name: "angle", about: "more upright: the change of -100 x |angle|", group: "shaping" },
    RewardTermInfo { name: "legs", about: "legs down: +10 per leg touching, -10 per leg lifting", group: "shaping" },
    RewardTermInfo { name: "main_engine", about: "main-engine fuel: -0.30 x throttle per step", group: "fuel" },
    RewardTermInfo { name: "side_engine", about: "side-engine fuel: -0.03 x throttle per step", group: "fuel" },
    RewardTermInfo { name: "crash", about: "hull touches the ground or the lander leaves the screen: -100, the whole reward of that step", group: "crash" },
    RewardTermInfo { name: "rest", about: "the lander comes to rest: +100, the whole reward of that step", group: "rest" },
];

impl RewardTerms {
    /// A step's fuel terms (the shaping terms 0, as on the step after reset).
    pub(super) fn fuel(main_power: f64, side_power: f64) -> Self {
        // 0 - x, not -x: an engine that did not fire costs +0, not -0 (which JSON and the page show as "-0").
        RewardTerms { main_engine: 0.0 - main_power * 0.30, side_engine: 0.0 - side_power * 0.03, ..Self::default() }
    }

    /// Sets the shaping terms to the change of each part from `prev` to `now`.
    pub(super) fn set_shaping(&mut self, now: &ShapingParts, prev: &ShapingParts) {
        self.distance = now.distance - prev.distance;
        self.speed = now.speed - prev.speed;
        self.angle = now.angle - prev.angle;
        self.legs = now.legs - prev.legs;
    }

    /// The terms of a step that ended the episode: its ±100 replaces everything else.
    pub(super) fn terminal(outcome: Outcome) -> Self {
        match outcome {
            Outcome::Landed => RewardTerms { rest: 100.0, ..Self::default() },
            Outcome::Crashed | Outcome::OutOfBounds => RewardTerms { crash: -100.0, ..Self::default() },
            Outcome::TimeLimit => Self::default(),
        }
    }

    /// The terms in the order of [`REWARD_TERMS`].
    pub fn to_array(&self) -> [f64; 8] {
        [self.distance, self.speed, self.angle, self.legs, self.main_engine, self.side_engine, self.crash, self.rest]
    }

    /// Gymnasium's reward of the step, summed in the order of [`REWARD_TERMS`].
    pub fn sum(&self) -> f64 {
        self.to_array().iter().sum()
    }

    /// The reshaped reward: each term times its weight, summed in the order of [`REWARD_TERMS`].
    pub fn weighted_sum(&self, weights: &RewardWeights) -> f64 {
        self.to_array().iter().zip(weights.to_array()).map(|(t, w)| t * w as f64).sum()
    }

    /// Adds another step's terms (a flight's totals).
    pub fn add(&mut self, other: &RewardTerms) {
        self.distance += other.distance;
        self.speed += other.speed;
        self.angle += other.angle;
        self.legs += other.legs;
        self.main_engine += other.main_engine;
        self.side_engine += other.side_engine;
        self.crash += other.crash;
        self.rest += other.rest;
    }
}

impl Default for RewardWeights {
    fn default() -> Self {
        Self::STANDARD
    }
}

impl RewardWeights {
    /// Gymnasium's reward: every term at weight 1.
    pub const STANDARD: RewardWeights = RewardWeights {
        distance: 1.0,
        speed: 1.0,
        angle: 1.0,
        legs: 1.0,
        main_engine: 1.0,
        side_engine: 1.0,
        crash: 1.0,
        rest: 1.0,
    };

    pub fn is_standard(&self) -> bool {
        *self == Self::STANDARD
    }

    /// The weights in the order of [`REWARD_TERMS`].
    pub fn to_array(&self) -> [f32; 8] {
        [self.distance, self.speed, self.angle, self.legs, self.main_engine, self.side_engine, self.crash, self.rest]
    }

    /// Weights from JSON such as `{"main_engine": 0, "side_engine": 0}` (terms not named keep
    /// weight 1), validated; an unknown term name is an error.
    pub fn from_json(text: &str) -> Result<Self, EnvError> {
        let value: serde_json::Value = serde_json::from_str(text).map_err(|e| EnvError::RewardWeights(e.to_string()))?;
        // Serde would also take a bare list of numbers, positionally: not something to guess at.
        if !value.is_object() {
            return Err(EnvError::RewardWeights("expected a JSON object of term names and weights".into()));
        }
        let weights: RewardWeights = serde_json::from_value(value).map_err(|e| EnvError::RewardWeights(e.to_string()))?;
        weights.validate()?;
        Ok(weights)
    }

    /// Every weight a finite number of magnitude at most [`MAX_REWARD_WEIGHT`].
    pub fn validate(&self) -> Result<(), EnvError> {
        const FIELDS: [&str; 8] = [
            "reward_weights.distance",
            "reward_weights.speed",
            "reward_weights.angle",
            "reward_weights.legs",
            "reward_weights.main_engine",
            "reward_weights.side_engine",
            "reward_weights.crash",
            "reward_weights.rest",
        ];
        for (field, w) in FIELDS.into_iter().zip(self.to_array()) {
            if !(w.is_finite() && w.abs() <= MAX_REWARD_WEIGHT) {
                return Err(EnvError::InvalidConfig {
                    field,
                    value: w.to_string(),
                    expected: "a finite number in [-100, 100] (1 is Gymnasium's weight)",
                });
            }
        }
        Ok(())
    }
}
