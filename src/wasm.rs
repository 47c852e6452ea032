//! The browser's view of the library: thin `#[wasm_bindgen]` shells over the same calls the CLI
//! makes. Values cross as plain JS objects (serde-wasm-bindgen); every error becomes a JS `Error`
//! with the library's message, and input the library would reject by panicking (a wrong action
//! kind) is checked here first, so nothing from the page can trap the module.

use serde::Serialize;
use wasm_bindgen::prelude::*;

use crate::env::{self, Action, Config, LunarLander, Obs, Outcome, N_DISCRETE_ACTIONS, OBS_DIM};

fn to_js<T: Serialize + ?Sized>(value: &T) -> Result<JsValue, JsError> {
    // Plain objects, not JS Maps, so the page can read fields directly.
    let serializer = serde_wasm_bindgen::Serializer::new().serialize_maps_as_objects(true);
    value.serialize(&serializer).map_err(|e| JsError::new(&e.to_string()))
}

fn from_js<T: serde::de::DeserializeOwned>(value: JsValue, what: &str) -> Result<T, JsError> {
    serde_wasm_bindgen::from_value(value).map_err(|e| JsError::new(&format!("{what}: {e}")))
}

fn obs_from(values: &[f32]) -> Result<Obs, JsError> {
    values.try_into().map_err(|_| JsError::new(&format!("an observation has {OBS_DIM} values, got {}", values.len())))
}

/// A panic inside the module would otherwise surface as a bare "unreachable"; this puts the
/// message on the console so a report can say what went wrong.
#[wasm_bindgen(start)]
pub fn start() {
    std::panic::set_hook(Box::new(|info| web_sys::console::error_1(&info.to_string().into())));
}

#[derive(Serialize)]
struct StepView {
    obs: Obs,
    reward: f32,
    terminated: bool,
    truncated: bool,
    outcome: Option<Outcome>,
}

/// One LunarLander, for the page's own flight (play, heuristic, policies).
#[wasm_bindgen]
pub struct Env {
    inner: LunarLander,
}

#[wasm_bindgen]
impl Env {
    /// `config`: a partial `Config` object (missing fields take Gymnasium's defaults) or undefined.
    #[wasm_bindgen(constructor)]
    pub fn new(config: JsValue) -> Result<Env, JsError> {
        let config: Config = if config.is_undefined() || config.is_null() {
            Config::default()
        } else {
            from_js(config, "environment settings")?
        };
        let inner = LunarLander::new(config).map_err(|e| JsError::new(&e.to_string()))?;
        Ok(Env { inner })
    }

    pub fn config(&self) -> Result<JsValue, JsError> {
        to_js(self.inner.config())
    }

    pub fn reset(&mut self, seed: u32) -> Vec<f32> {
        self.inner.reset(u64::from(seed)).to_vec()
    }

    /// `action`: `{Discrete: 0..3}` or `{Continuous: [main, lateral]}`, matching the env's kind.
    pub fn step(&mut self, action: JsValue) -> Result<JsValue, JsError> {
        let action: Action = from_js(action, "action")?;
        check_action(&action, self.inner.config().continuous)?;
        let step = self.inner.step(action);
        to_js(&StepView {
            obs: step.obs,
            reward: step.reward,
            terminated: step.terminated,
            truncated: step.truncated,
            outcome: step.outcome,
        })
    }

    pub fn render_state(&self) -> Result<JsValue, JsError> {
        to_js(&self.inner.render_state())
    }

    /// The built-in expert's action for `obs`, in this env's action kind.
    pub fn heuristic(&self, obs: &[f32]) -> Result<JsValue, JsError> {
        to_js(&env::heuristic(&obs_from(obs)?, self.inner.config().continuous))
    }
}

fn check_action(action: &Action, continuous: bool) -> Result<(), JsError> {
    match (action, continuous) {
        (Action::Discrete(a), false) if usize::from(*a) < N_DISCRETE_ACTIONS => Ok(()),
        (Action::Discrete(a), false) => Err(JsError::new(&format!("discrete action {a} is not in 0..{N_DISCRETE_ACTIONS}"))),
        (Action::Continuous(a), true) if a.iter().all(|v| v.is_finite()) => Ok(()),
        (Action::Continuous(_), true) => Err(JsError::new("continuous action values must be finite numbers")),
        (_, true) => Err(JsError::new("this environment takes continuous actions")),
        (_, false) => Err(JsError::new("this environment takes discrete actions")),
    }
}
