//! The browser's view of the library: thin `#[wasm_bindgen]` shells over the same calls the CLI
//! makes. Values cross as plain JS objects (serde-wasm-bindgen); every error becomes a JS `Error`
//! with the library's message, and input the library would reject by panicking (a wrong action
//! kind) is checked here first, so nothing from the page can trap the module.

use serde::Serialize;
use wasm_bindgen::prelude::*;

use crate::agents::{self, AgentError, AgentSetup, PpoConfig, registry};
use crate::demos::{self, ActionSpace, Actor, Demonstrations, EpisodeRecorder, Selection, Source};
use crate::env::{self, Action, Config, LunarLander, Obs, Outcome, RewardTerms, Step, Timeline, N_DISCRETE_ACTIONS, OBS_DIM};
use crate::session::{Session, SessionConfig, PAGE_EVAL_EPISODES};

fn to_js<T: Serialize + ?Sized>(value: &T) -> Result<JsValue, JsError> {
    // Plain objects, not JS Maps, so the page can read fields directly.
    let serializer = serde_wasm_bindgen::Serializer::new().serialize_maps_as_objects(true);
    value.serialize(&serializer).map_err(|e| JsError::new(&e.to_string()))
}

fn from_js<T: serde::de::DeserializeOwned>(value: JsValue, what: &str) -> Result<T, JsError> {
    serde_wasm_bindgen::from_value(value).map_err(|e| JsError::new(&format!("{what}: {e}")))
}

/// Settings go through JSON so that serde's `deny_unknown_fields` sees every key the page sent
/// (serde-wasm-bindgen only looks up the fields it expects, so a misspelt one would pass silently).
fn from_json<T: serde::de::DeserializeOwned>(value: &JsValue, what: &str) -> Result<T, JsError> {
    let text = js_sys::JSON::stringify(value)
        .ok()
        .and_then(|s| s.as_string())
        .ok_or_else(|| JsError::new(&format!("{what}: not a plain object")))?;
    serde_json::from_str(&text).map_err(|e| JsError::new(&format!("{what}: {e}")))
}

fn err(e: impl std::fmt::Display) -> JsError {
    JsError::new(&e.to_string())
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
    /// The env's reward (reshaped under non-standard reward weights).
    reward: f32,
    /// Gymnasium's reward, whatever the weights.
    standard_reward: f32,
    /// Gymnasium's reward term by term (`env_info().reward_terms` names them); they sum to
    /// `standard_reward`.
    terms: RewardTerms,
    terminated: bool,
    truncated: bool,
    outcome: Option<Outcome>,
}

impl From<&Step> for StepView {
    fn from(step: &Step) -> Self {
        StepView {
            obs: step.obs,
            reward: step.reward,
            standard_reward: step.standard_reward,
            terms: step.terms,
            terminated: step.terminated,
            truncated: step.truncated,
            outcome: step.outcome,
        }
    }
}

/// One step of the flight on the timeline: what `step` returned, and who chose the action.
#[derive(Serialize)]
struct FlightStepView {
    #[serde(flatten)]
    step: StepView,
    /// `"human"`, `"policy"` or `"expert"` where the page named one (`step_by`), else null: the
    /// flight's source, named when it is pushed.
    actor: Option<Actor>,
    /// A person flying while a policy was in charge.
    take_over: bool,
}

/// One LunarLander, for the page's own flight (play, heuristic, policies). Every episode since the
/// last reset is recorded as it is flown (a [`Timeline`]), so it can be put back to any of its
/// steps (`seek`), flown on from there, and become a demonstration.
#[wasm_bindgen]
pub struct Env {
    timeline: Timeline,
    /// Per step of the timeline: who chose the action, and the flying policy's action.
    actors: Vec<(Option<Actor>, Option<Action>)>,
    /// Whether the flight since the last reset is still to be pushed (`Demos.push_flight`).
    recording: bool,
}

#[wasm_bindgen]
impl Env {
    /// `config`: a partial `Config` object (missing fields take Gymnasium's defaults) or undefined.
    #[wasm_bindgen(constructor)]
    pub fn new(config: JsValue) -> Result<Env, JsError> {
        let config: Config = if config.is_undefined() || config.is_null() {
            Config::default()
        } else {
            from_json(&config, "environment settings")?
        };
        let timeline = Timeline::new(config, 0).map_err(err)?;
        Ok(Env { timeline, actors: Vec::new(), recording: false })
    }

    pub fn config(&self) -> Result<JsValue, JsError> {
        to_js(self.inner().config())
    }

    pub fn reset(&mut self, seed: u32) -> Vec<f32> {
        let config = self.inner().config().clone();
        self.timeline = Timeline::new(config, u64::from(seed)).expect("the config was validated when the env was made");
        self.actors.clear();
        self.recording = true;
        self.timeline.reset_obs().to_vec()
    }

    /// Puts the env back to just after step `k` of the flight since the last reset (0: the
    /// reset), exactly as it was then; returns that step's observation. Stepping on from there
    /// replaces the steps after `k` (a retry from here). `k` past the flight's end is an error.
    pub fn seek(&mut self, k: u32) -> Result<Vec<f32>, JsError> {
        Ok(self.timeline.seek(k as usize).map_err(err)?.obs().to_vec())
    }

    /// Steps of the flight the env is at (what `seek` went to, or the last step flown).
    pub fn position(&self) -> u32 {
        self.timeline.position() as u32
    }

    /// Steps in the flight since the last reset.
    pub fn flight_len(&self) -> u32 {
        self.timeline.len() as u32
    }

    /// The seed of the flight's reset.
    pub fn flight_seed(&self) -> f64 {
        self.timeline.seed() as f64
    }

    /// Every step of the flight since the last reset: `[{obs, reward, standard_reward, terms,
    /// terminated, truncated, outcome, actor, take_over}, ...]`, for the timeline strip.
    pub fn flight_steps(&self) -> Result<JsValue, JsError> {
        let views: Vec<FlightStepView> = self
            .timeline
            .steps()
            .iter()
            .zip(&self.actors)
            .map(|(step, (actor, policy_action))| FlightStepView {
                step: StepView::from(step),
                actor: *actor,
                take_over: *actor == Some(Actor::Human) && policy_action.is_some(),
            })
            .collect();
        to_js(&views)
    }

    /// Loads flight `index` of `demos` as this env's flight (seed, actions and actors), positioned
    /// at its end, to scrub or fly on from. The flight is replayed in this env's settings: when it
    /// does not reproduce the recorded rewards and final observation (other settings, or another
    /// version of the env), it is an error and the env keeps its flight.
    pub fn load_demo(&mut self, demos: &Demos, index: usize) -> Result<Vec<f32>, JsError> {
        let episode = demos
            .dataset()
            .episodes()
            .get(index)
            .ok_or_else(|| JsError::new(&format!("there is no flight {index} ({} in the list)", demos.dataset().len())))?;
        let config = self.inner().config().clone();
        let timeline = Timeline::record(config, episode.seed, &episode.actions).map_err(err)?;
        let rewards_match = timeline.steps().len() == episode.rewards.len()
            && timeline.steps().iter().zip(&episode.rewards).all(|(s, r)| s.reward.to_bits() == r.to_bits());
        if !rewards_match || timeline.env().obs() != episode.final_obs {
            return Err(JsError::new(
                "this flight does not replay in this environment (it was flown with other settings or another version of the env)",
            ));
        }
        self.actors = episode.actors.iter().zip(&episode.policy_actions).map(|(a, p)| (Some(*a), *p)).collect();
        self.timeline = timeline;
        self.recording = false;
        Ok(self.inner().obs().to_vec())
    }

    /// `action`: `{Discrete: 0..3}` or `{Continuous: [main, lateral]}`, matching the env's kind.
    /// The step's actor is the source the flight is later pushed with (`Demos.push_flight`).
    pub fn step(&mut self, action: JsValue) -> Result<JsValue, JsError> {
        self.step_as(action, None, None)
    }

    /// Like `step`, recording who chose `action` (`"human"`, `"policy"` or `"expert"`) and the
    /// flying policy's action at this state (`null`/`undefined` where no policy flies). A human
    /// step with a policy action is a take-over step.
    pub fn step_by(&mut self, action: JsValue, actor: &str, policy_action: JsValue) -> Result<JsValue, JsError> {
        let actor: Actor = actor.parse().map_err(|e: String| JsError::new(&e))?;
        let policy_action = if policy_action.is_undefined() || policy_action.is_null() {
            None
        } else {
            let a: Action = from_js(policy_action, "policy action")?;
            check_action(&a, self.inner().config().continuous)?;
            Some(a)
        };
        self.step_as(action, Some(actor), policy_action)
    }

    pub fn render_state(&self) -> Result<JsValue, JsError> {
        to_js(&self.inner().render_state())
    }

    /// The built-in expert's action for `obs`, in this env's action kind.
    pub fn heuristic(&self, obs: &[f32]) -> Result<JsValue, JsError> {
        to_js(&env::heuristic(&obs_from(obs)?, self.inner().config().continuous))
    }
}

impl Env {
    /// The env at the flight's current position.
    fn inner(&self) -> &LunarLander {
        self.timeline.env()
    }

    fn step_as(&mut self, action: JsValue, actor: Option<Actor>, policy_action: Option<Action>) -> Result<JsValue, JsError> {
        let action: Action = from_js(action, "action")?;
        check_action(&action, self.inner().config().continuous)?;
        let position = self.timeline.position();
        let branching = position < self.timeline.len();
        let step = self.timeline.step(action).map_err(err)?;
        self.actors.truncate(position);
        self.actors.push((actor, policy_action));
        // Flying on from an earlier step makes a new flight, to be pushed like any other.
        self.recording |= branching;
        to_js(&StepView::from(&step))
    }

    /// The flight since the last reset as a demonstration being recorded, once: `None` before a
    /// reset and after the flight was taken.
    fn take_recording(&mut self) -> Option<EpisodeRecorder> {
        if !std::mem::take(&mut self.recording) {
            return None;
        }
        let mut recorder = EpisodeRecorder::new(Source::Human, self.timeline.seed(), self.timeline.reset_obs());
        for ((action, step), (actor, policy_action)) in self.timeline.actions().iter().zip(self.timeline.steps()).zip(&self.actors) {
            // Steps after the episode's end (none from the page) are simply not recorded.
            let _ = recorder.record_by(*action, step, *actor, *policy_action);
        }
        Some(recorder)
    }
}

// ---- Flights of an agent on the timeline (an evaluation flight, a clone's flight) -----------

#[wasm_bindgen]
impl Env {
    /// Flies `agent` for one episode from `reset(seed)` in this env, acting greedily (or by
    /// sampling), as this env's flight: every step the policy's, positioned at its end, to scrub
    /// and fly on from (a person flying on is a take-over). It is the episode
    /// `Agent.evaluate(seed, 1, greedy)` scores, step for step: the same env settings (the
    /// agent's must be this env's, else it is an error), the same reset and the same actions —
    /// for every agent whose evaluation is its own `act` (GCSL's greedy evaluation commands a
    /// landing with the time left; here it flies its current command). On an error the env keeps
    /// its flight. Returns the observation at the end.
    pub fn fly_agent(&mut self, agent: &mut Agent, seed: u32, greedy: bool) -> Result<Vec<f32>, JsError> {
        let config = self.inner().config().clone();
        let policy = agent.inner.get_mut();
        if *policy.env_config() != config {
            return Err(JsError::new(
                "this agent was trained and evaluated with other environment settings than the ones on screen: apply its settings first",
            ));
        }
        let mut timeline = Timeline::new(config, u64::from(seed)).map_err(err)?;
        let mut obs = timeline.reset_obs();
        let mut actors = Vec::new();
        loop {
            let step = timeline.step(policy.act(&obs, greedy).map_err(err)?).map_err(err)?;
            actors.push((Some(Actor::Policy), None));
            obs = step.obs;
            if step.terminated || step.truncated {
                break;
            }
        }
        self.timeline = timeline;
        self.actors = actors;
        // A policy's own flight is no demonstration, but a retry from it keeps it as its parent.
        self.recording = true;
        Ok(obs.to_vec())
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

/// The demonstrations dataset the page shows, downloads, uploads and trains BC / GAIL / GCSL on.
#[wasm_bindgen]
pub struct Demos {
    inner: Demonstrations,
}

#[derive(Serialize)]
struct EpisodeSummary {
    source: String,
    seed: u64,
    ret: f32,
    len: usize,
    outcome: Option<Outcome>,
    /// The flight ended `Landed`.
    landed: bool,
    speed: f32,
    included: bool,
    human_steps: usize,
    expert_steps: usize,
    policy_steps: usize,
    /// Take-over segments.
    interventions: usize,
    /// Unique in the set (what a branch's `parent` names).
    id: u64,
    /// The flight this one is a retry of, and the step it branches at (null for a first flight).
    parent: Option<u64>,
    branch_step: Option<usize>,
    /// `[[start, end], ...]`: steps no learner trains on.
    leave_out: Vec<demos::StepRange>,
}

fn space(continuous: bool) -> ActionSpace {
    if continuous { ActionSpace::Continuous } else { ActionSpace::Discrete }
}

#[wasm_bindgen]
impl Demos {
    #[wasm_bindgen(constructor)]
    pub fn new(continuous: bool) -> Demos {
        Demos { inner: Demonstrations::new(space(continuous)) }
    }

    /// Parses and validates a safetensors dataset; on error nothing is created.
    pub fn from_bytes(bytes: &[u8]) -> Result<Demos, JsError> {
        Ok(Demos { inner: Demonstrations::from_safetensors(bytes).map_err(err)? })
    }

    pub fn to_bytes(&self) -> Result<Vec<u8>, JsError> {
        self.inner.to_safetensors().map_err(err)
    }

    pub fn len(&self) -> usize {
        self.inner.len()
    }

    pub fn continuous(&self) -> bool {
        self.inner.action_space().is_continuous()
    }

    /// Moves the episode `env` has flown since its last reset into the dataset. `source`:
    /// "human", "heuristic" or "agent:<name>" (the actor of steps taken with `Env.step`);
    /// `speed`: the slow-motion factor it was flown at (undefined: 1).
    pub fn push_flight(&mut self, env: &mut Env, source: &str, speed: Option<f64>) -> Result<(), JsError> {
        let source = source.parse::<Source>().map_err(|e| JsError::new(&e))?;
        let speed = speed.unwrap_or(1.0);
        if !(speed.is_finite() && speed > 0.0 && speed <= f64::from(demos::MAX_SPEED)) {
            return Err(JsError::new(&format!("speed must be a number in (0, {}], got {speed}", demos::MAX_SPEED)));
        }
        let recorder = env.take_recording().ok_or_else(|| JsError::new("no flight to record: the env was not reset"))?;
        let mut episode = recorder.finish_as(source).map_err(err)?;
        episode.speed = speed as f32;
        self.inner.push(episode).map_err(err)
    }

    /// Records the heuristic expert for `episodes` seeds starting at `first_seed`.
    pub fn record_heuristic(&mut self, config: JsValue, episodes: u32, first_seed: u32) -> Result<(), JsError> {
        let config: Config = from_json(&config, "environment settings")?;
        let seeds: Vec<u64> = (0..u64::from(episodes)).map(|i| u64::from(first_seed) + i).collect();
        self.inner.merge(demos::record_heuristic(&config, &seeds).map_err(err)?).map_err(err)
    }

    /// Drops episode `index` (0-based, in list order).
    pub fn remove(&mut self, index: usize) -> Result<(), JsError> {
        self.inner.remove(index).map(drop).map_err(err)
    }

    /// Includes or excludes episode `index` from training (kept in the file's metadata).
    pub fn set_included(&mut self, index: usize, included: bool) -> Result<(), JsError> {
        self.inner.set_included(index, included).map_err(err)
    }

    /// A new dataset of the included flights that pass `filter` = `{landed_only?, source?:
    /// "human" | "heuristic" | null, min_return?: number | null}` (undefined: every included one).
    pub fn select(&self, filter: JsValue) -> Result<Demos, JsError> {
        let selection: Selection =
            if filter.is_undefined() || filter.is_null() { Selection::default() } else { from_json(&filter, "demonstration filter")? };
        Ok(Demos { inner: self.inner.select(&selection) })
    }

    /// Human and expert steps of the included flights: what BC, GAIL and DAgger train on.
    pub fn learnable_steps(&self) -> usize {
        self.inner.learnable_steps()
    }

    // ---- branches and left-out steps (see the demos module docs) ----

    /// Makes flight `index` a retry of the flight with id `parent` from its state `step`.
    pub fn set_branch(&mut self, index: usize, parent: f64, step: usize) -> Result<(), JsError> {
        self.inner.set_branch(index, parent as u64, step).map_err(err)
    }

    /// Leaves steps `start..end` of flight `index` out of training.
    pub fn leave_out(&mut self, index: usize, start: usize, end: usize) -> Result<(), JsError> {
        self.inner.leave_out(index, start, end).map_err(err)
    }

    /// Puts the left-out steps of flight `index` within `start..end` back into training.
    pub fn keep_steps(&mut self, index: usize, start: usize, end: usize) -> Result<(), JsError> {
        self.inner.keep_steps(index, start, end).map_err(err)
    }

    /// Index of the flight with id `id`, or undefined.
    pub fn index_of(&self, id: f64) -> Option<usize> {
        self.inner.index_of(id as u64)
    }

    /// Flight `index` alone, as the steps it adds to this set (a branch without the prefix its
    /// parent counts): the file an HG-DAgger round learns from.
    pub fn own_steps_bytes(&self, index: usize) -> Result<Vec<u8>, JsError> {
        self.inner.own_steps(index).map_err(err)?.to_safetensors().map_err(err)
    }

    /// One line per episode for the list.
    pub fn summaries(&self) -> Result<JsValue, JsError> {
        let rows: Vec<EpisodeSummary> = self
            .inner
            .episodes()
            .iter()
            .map(|e| EpisodeSummary {
                source: e.source.to_string(),
                seed: e.seed,
                ret: e.ret(),
                len: e.len(),
                outcome: e.outcome,
                landed: e.outcome == Some(Outcome::Landed),
                speed: e.speed,
                included: e.included,
                human_steps: e.steps_by(Actor::Human),
                expert_steps: e.steps_by(Actor::Expert),
                policy_steps: e.steps_by(Actor::Policy),
                interventions: e.intervention_segments(),
                id: e.id,
                parent: e.branch.map(|b| b.parent),
                branch_step: e.branch.map(|b| b.step),
                leave_out: e.leave_out.clone(),
            })
            .collect();
        to_js(&rows)
    }
}

impl Demos {
    pub fn dataset(&self) -> &Demonstrations {
        &self.inner
    }
}

// ---------------------------------------------------------------------------------------------
// Agents

#[derive(Serialize)]
struct ValidationError {
    /// The hyperparameter at fault, when the agent named one.
    field: Option<&'static str>,
    message: String,
}

#[derive(Serialize)]
struct CheckpointInfo {
    agent: String,
    config: serde_json::Value,
    env: Config,
    env_steps: u64,
    updates: u64,
    /// Every metadata entry, JSON-decoded where it is JSON (evaluation scores of pretrained files).
    metadata: std::collections::BTreeMap<String, serde_json::Value>,
}

/// A landing goal in observation coordinates, and its x in the world (where the page draws it).
#[derive(Serialize)]
struct GoalView {
    x: f32,
    y: f32,
    world_x: f64,
}

impl GoalView {
    fn new((x, y): (f32, f32)) -> GoalView {
        GoalView { x, y, world_x: agents::gcsl::world_x(x) }
    }
}

/// A learning agent: in a worker it trains (through a `crate::session::Session`, so a run
/// evaluates itself periodically), on the page it flies and explains itself.
#[wasm_bindgen]
pub struct Agent {
    inner: Inner,
    session: Session,
    /// When the piece of the rollout out with the rollout workers was handed out (`rollout_job`):
    /// its steps per second count the wait for them, not only the learner's own time.
    piece_started: Option<f64>,
}

/// Seconds on the JS clock (`performance.now()` where there is one: workers and pages).
fn now_seconds() -> f64 {
    use wasm_bindgen::JsCast;
    let global = js_sys::global();
    let performance = js_sys::Reflect::get(&global, &"performance".into()).ok().filter(|p| p.is_object());
    let ms = performance.and_then(|p| {
        let now: js_sys::Function = js_sys::Reflect::get(&p, &"now".into()).ok()?.dyn_into().ok()?;
        now.call0(&p).ok()?.as_f64()
    });
    ms.unwrap_or_else(js_sys::Date::now) / 1000.0
}

fn session_for(agent: &dyn agents::Agent, config: SessionConfig) -> Session {
    Session::new(agent, config, Box::new(now_seconds))
}

fn wrap(inner: Inner) -> Agent {
    let session = session_for(inner.get(), SessionConfig::for_agent(inner.get()));
    Agent { inner, session, piece_started: None }
}

/// Any agent; the calls only some agents answer reach them through their capabilities
/// (`aggregate`, `set_expert`: `corrections`; the goal calls: `goal_command`), so an agent built
/// fresh and one resumed from a state file are alike.
struct Inner(Box<dyn agents::Agent>);

impl Inner {
    fn get(&self) -> &dyn agents::Agent {
        self.0.as_ref()
    }

    fn get_mut(&mut self) -> &mut dyn agents::Agent {
        self.0.as_mut()
    }

    fn corrections(&mut self) -> Result<&mut dyn agents::Corrections, JsError> {
        let name = self.0.name();
        self.0
            .corrections()
            .ok_or_else(|| JsError::new(&format!("only an agent that learns from corrections (dagger) aggregates flights, this is `{name}`")))
    }
}

fn build(setup: &AgentSetup) -> Result<Inner, AgentError> {
    agents::build_agent(setup).map(Inner)
}

#[wasm_bindgen]
impl Agent {
    /// `name`: one of `Agent.names()`; `config`: hyperparameters over the defaults; `env`: the
    /// environment settings; `demos`: safetensors bytes of a demonstrations set (BC, GAIL).
    #[wasm_bindgen(constructor)]
    pub fn new(name: &str, config: JsValue, env: JsValue, seed: u32, demos: Option<Vec<u8>>) -> Result<Agent, JsError> {
        let config_json = if config.is_undefined() || config.is_null() {
            None
        } else {
            Some(js_sys::JSON::stringify(&config).ok().and_then(|s| s.as_string()).ok_or_else(|| JsError::new("hyperparameters: not a plain object"))?)
        };
        let env: Config = if env.is_undefined() || env.is_null() { Config::default() } else { from_json(&env, "environment settings")? };
        let setup = AgentSetup { name: name.to_string(), config_json, env, seed: u64::from(seed), demos };
        Ok(wrap(build(&setup).map_err(err)?))
    }

    /// Rebuilds an agent exactly where a training-state file (`save_state`) left it: weights,
    /// optimiser, counters, ε and learning-rate schedules, RNGs, replay buffer, in-flight
    /// episodes. A weights-only file is refused (say so with `has_state`).
    pub fn resume(bytes: &[u8], demos: Option<Vec<u8>>) -> Result<Agent, JsError> {
        Ok(wrap(Inner(agents::resume(bytes, demos, None).map_err(err)?)))
    }

    /// Whether a file holds a training state to resume from (else weights only).
    pub fn has_state(bytes: &[u8]) -> bool {
        crate::nn::checkpoint::Reader::new(bytes).is_ok_and(|r| r.metadata().contains_key(agents::state::STATE_KEY))
    }

    /// Rebuilds an agent from a checkpoint alone (name, hyperparameters and env from its header).
    pub fn from_checkpoint(bytes: &[u8], demos: Option<Vec<u8>>) -> Result<Agent, JsError> {
        let setup = agents::checkpoint_setup(bytes, demos).map_err(err)?;
        let mut inner = build(&setup).map_err(err)?;
        inner.get_mut().load(bytes).map_err(err)?;
        Ok(wrap(inner))
    }

    /// Agent names in menu order.
    pub fn names() -> Result<JsValue, JsError> {
        to_js(&agents::AGENT_NAMES)
    }

    /// The agent table (`agents::registry`), in menu order: per agent `name`, `label`, `about`,
    /// `needs_demos`, `defaults` and `params` (`name`, `doc`, `type`, `min`, `min_exclusive`,
    /// `max`, `choices`), `score`: what picks its best evaluation (`mean_return`, `goal_success`;
    /// the `best` of `train_for`'s evaluations), `pretrained`: the files the page offers to fly
    /// (`pretrain::PLANS`), and `solved_return`, the score a greedy evaluation counts as solved,
    /// and `max_rollout_workers`.
    pub fn registry() -> Result<JsValue, JsError> {
        #[derive(Serialize)]
        struct Table {
            agents: Vec<registry::AgentView>,
            pretrained: Vec<crate::pretrain::Offer>,
            solved_return: f32,
            /// One rollout worker per lander of PPO's default rollout at most (a shard flies at
            /// least one; a run with fewer landers is told so by its validation).
            max_rollout_workers: usize,
        }
        to_js(&Table {
            agents: registry::views(),
            pretrained: crate::pretrain::offers(),
            solved_return: crate::eval::SOLVED_RETURN,
            max_rollout_workers: PpoConfig::default().n_envs,
        })
    }

    pub fn default_config(name: &str) -> Result<JsValue, JsError> {
        to_js(&(registry::info(name).map_err(err)?.defaults)())
    }

    /// `null` when `config` is acceptable, else `{field, message}`.
    pub fn validate(name: &str, config: JsValue) -> Result<JsValue, JsError> {
        let json = js_sys::JSON::stringify(&config).ok().and_then(|s| s.as_string()).unwrap_or_default();
        match registry::info(name).and_then(|a| (a.validate)(&json)) {
            Ok(()) => Ok(JsValue::NULL),
            Err(AgentError::Config(e)) => to_js(&ValidationError { field: Some(e.field), message: e.reason.clone() }),
            Err(e) => to_js(&ValidationError { field: None, message: e.to_string() }),
        }
    }

    /// What a checkpoint file says about itself, without building the agent.
    pub fn checkpoint_info(bytes: &[u8]) -> Result<JsValue, JsError> {
        let header = agents::read_checkpoint_header(bytes).map_err(err)?;
        let reader = crate::nn::checkpoint::Reader::new(bytes).map_err(err)?;
        let metadata = reader
            .metadata()
            .iter()
            .map(|(k, v)| (k.clone(), serde_json::from_str(v).unwrap_or_else(|_| serde_json::Value::String(v.clone()))))
            .collect();
        to_js(&CheckpointInfo {
            agent: header.agent,
            config: serde_json::from_str(&header.config_json).unwrap_or(serde_json::Value::Null),
            env: header.env,
            env_steps: header.env_steps,
            updates: header.updates,
            metadata,
        })
    }

    pub fn name(&self) -> String {
        self.inner.get().name().to_string()
    }

    pub fn env_config(&self) -> Result<JsValue, JsError> {
        to_js(self.inner.get().env_config())
    }

    /// Evaluates the greedy policy every `every` units of work on `episodes` seeds (from
    /// `session::DEFAULT_EVAL_FIRST_SEED`, disjoint from training) during `train_for`; `every`
    /// undefined: a twentieth of the run's budget; `episodes` undefined:
    /// `session::PAGE_EVAL_EPISODES`, 0: no evaluation.
    pub fn evaluate_every(&mut self, every: Option<f64>, episodes: Option<u32>) {
        let total = self.inner.get().progress().total;
        let every = every.map(|e| e.max(1.0) as u64).unwrap_or((total / 20).max(1));
        let episodes = episodes.map_or(PAGE_EVAL_EPISODES, |n| n as usize);
        // Scored as the registry says (GCSL's best evaluation is its goal success).
        let config =
            SessionConfig { eval_every: (episodes > 0).then_some(every), eval_episodes: episodes, ..SessionConfig::for_agent(self.inner.get()) };
        self.session = session_for(self.inner.get(), config);
    }

    /// One bounded chunk of training; returns the agent's `Progress`, with the session's figures
    /// (`train_seconds`, `steps_per_second`, and `evaluation` when one fell due).
    pub fn train_for(&mut self, budget: u32) -> Result<JsValue, JsError> {
        to_js(&self.session.step(self.inner.get_mut(), u64::from(budget)).map_err(err)?)
    }

    pub fn progress(&self) -> Result<JsValue, JsError> {
        to_js(&self.inner.get().progress())
    }

    pub fn act(&mut self, obs: &[f32], greedy: bool) -> Result<JsValue, JsError> {
        to_js(&self.inner.get_mut().act(&obs_from(obs)?, greedy).map_err(err)?)
    }

    pub fn policy_view(&self, obs: &[f32]) -> Result<JsValue, JsError> {
        to_js(&self.inner.get().policy_view(&obs_from(obs)?).map_err(err)?)
    }

    pub fn save(&self) -> Result<Vec<u8>, JsError> {
        self.inner.get().save().map_err(err)
    }

    /// The training state with the weights (what `resume` continues from). It flies and loads
    /// like weights.
    pub fn save_state(&self) -> Result<Vec<u8>, JsError> {
        self.inner.get().save_state().map_err(err)
    }

    /// Replaces the weights; a file for another agent or other shapes changes nothing.
    pub fn load(&mut self, bytes: &[u8]) -> Result<(), JsError> {
        self.inner.get_mut().load(bytes).map_err(err)
    }

    /// HG-DAgger's round (dagger only): adds the human-flown steps of the included flights in
    /// `demos_bytes` (a demonstrations file) to the aggregate dataset; the next `train_for` calls
    /// retrain on it. Returns the number of steps added (0: nothing changes).
    pub fn aggregate(&mut self, demos_bytes: &[u8]) -> Result<usize, JsError> {
        let demos = Demonstrations::from_safetensors(demos_bytes).map_err(err)?;
        self.inner.corrections()?.aggregate(&demos).map_err(err)
    }

    /// Makes a trained policy checkpoint the expert that labels the states DAgger flies (dagger
    /// only).
    pub fn set_expert(&mut self, weights_bytes: &[u8]) -> Result<(), JsError> {
        self.inner.corrections()?.set_expert_checkpoint(weights_bytes).map_err(err)
    }

    /// GCSL: commands a landing at observation x of `env`'s current terrain (the page's click on
    /// the ground); returns the goal `{x, y}`. A spot off the terrain or under a slope too steep
    /// for both legs, or an agent that takes no goals, is an error saying so; the goal stays.
    pub fn set_goal(&mut self, env: &Env, x: f32) -> Result<JsValue, JsError> {
        let goals = self.inner.get_mut().goal_command().ok_or_else(|| JsError::new("only a GCSL agent takes a landing goal"))?;
        to_js(&GoalView::new(goals.set_goal(env.inner().terrain(), x).map_err(err)?))
    }

    /// `set_goal` at world x `world_x` (a click on the scene, in the renderer's world units).
    pub fn set_goal_at_world(&mut self, env: &Env, world_x: f64) -> Result<JsValue, JsError> {
        self.set_goal(env, agents::gcsl::obs_x(world_x))
    }

    /// GCSL: back to the pad.
    pub fn clear_goal(&mut self) {
        if let Some(goals) = self.inner.get_mut().goal_command() {
            goals.clear_goal();
        }
    }

    /// The goal the agent commands itself, `{x, y}` in observation coordinates (`null`: it takes
    /// no goals).
    pub fn goal(&mut self) -> Result<JsValue, JsError> {
        match self.inner.get_mut().goal_command() {
            Some(goals) => to_js(&GoalView::new(goals.goal())),
            None => Ok(JsValue::NULL),
        }
    }

    /// `Agent::evaluate` on seeds `first_seed..first_seed + episodes`: the CLI's evaluation,
    /// so the benchmark's wasm scores compare with the native ones.
    pub fn evaluate(&mut self, first_seed: u32, episodes: u32, greedy: bool) -> Result<JsValue, JsError> {
        let seeds = crate::eval::seeds(u64::from(first_seed), episodes as usize);
        to_js(&self.inner.get_mut().evaluate(&seeds, greedy).map_err(err)?)
    }

    /// Whether a run of agent `name` with hyperparameters `config` learns from the person's
    /// take-overs (HG-DAgger), so the page sends it the flights in which the person took over.
    pub fn learns_from_corrections(name: &str, config: JsValue) -> Result<bool, JsError> {
        let json: serde_json::Value =
            if config.is_undefined() || config.is_null() { serde_json::json!({}) } else { from_json(&config, "hyperparameters")? };
        Ok((registry::info(name).map_err(err)?.learns_from_corrections)(&json.to_string()))
    }

    /// The hyperparameters `config` of agent `name` with its PPO rollout split into `shards`
    /// (one per rollout worker; 1: the training worker collects alone); unchanged for an agent
    /// without a PPO rollout (DQN, BC, GCSL, DAgger).
    pub fn with_rollout_shards(name: &str, config: JsValue, shards: u32) -> Result<JsValue, JsError> {
        let mut json: serde_json::Value =
            if config.is_undefined() || config.is_null() { serde_json::json!({}) } else { from_json(&config, "hyperparameters")? };
        match registry::info(name).map_err(err)?.set_rollout_shards(&mut json, shards as usize) {
            Ok(()) | Err(AgentError::Unsupported(_)) => to_js(&json),
            Err(e) => Err(err(e)),
        }
    }

    /// The next piece of the rollout for the rollout workers, for about `budget` env steps:
    /// `{steps, finish, shards}`; `null` when this agent collects alone (one shard, no PPO
    /// rollout, GAIL's BC pre-training): then `train_for` as usual.
    pub fn rollout_job(&mut self, budget: u32) -> Result<JsValue, JsError> {
        match self.inner.get_mut().sharded_rollout().and_then(|s| s.job(u64::from(budget))) {
            Some(job) => {
                self.piece_started = Some(now_seconds());
                to_js(&job)
            }
            None => Ok(JsValue::NULL),
        }
    }

    fn shards(&mut self) -> Result<agents::rollout::ShardedRollout<'_>, JsError> {
        self.inner.get_mut().sharded_rollout().ok_or_else(|| JsError::new("this agent collects no rollout in shards now"))
    }

    /// What builds rollout shard `k` in a worker (`RolloutShard`): sent when the run starts or
    /// resumes; afterwards each segment carries the shard's state back.
    pub fn shard_spec(&mut self, k: u32) -> Result<Vec<u8>, JsError> {
        self.shards()?.shard_spec(k as usize).map_err(err)
    }

    /// The acting weights the rollout workers are sent for each piece of the rollout.
    pub fn policy_bytes(&mut self) -> Result<Vec<u8>, JsError> {
        self.shards()?.policy_bytes().map_err(err)
    }

    /// Takes in the rollout workers' segments of a `rollout_job` of `steps` steps (an array of
    /// bytes in shard order), then trains on like `train_for` over that piece. A segment that
    /// does not fit is an error naming it, and nothing is taken in.
    pub fn train_with_segments(&mut self, steps: u32, segments: js_sys::Array) -> Result<JsValue, JsError> {
        let bytes: Vec<Vec<u8>> = segments.iter().map(|v| js_sys::Uint8Array::new(&v).to_vec()).collect();
        let refs: Vec<&[u8]> = bytes.iter().map(Vec::as_slice).collect();
        let mut shards = self.shards()?;
        shards.supply_segments(steps as usize, &refs).map_err(err)?;
        let budget = steps as u64 * shards.n_envs() as u64;
        let before = self.inner.get().progress().env_steps;
        let mut progress = self.session.step(self.inner.get_mut(), budget).map_err(err)?;
        if let Some(t0) = self.piece_started.take() {
            let secs = now_seconds() - t0;
            progress.steps_per_second = (secs > 0.0).then(|| (progress.env_steps - before) as f64 / secs);
        }
        to_js(&progress)
    }
}

/// One shard of a PPO rollout in a rollout worker: built from the learner's `shard_spec`, it
/// steps its envs with the weights it is sent and returns its segment of the rollout.
#[wasm_bindgen]
pub struct RolloutShard {
    inner: agents::rollout::RemoteShard,
}

#[wasm_bindgen]
impl RolloutShard {
    #[wasm_bindgen(constructor)]
    pub fn new(spec: &[u8]) -> Result<RolloutShard, JsError> {
        Ok(RolloutShard { inner: agents::rollout::RemoteShard::new(spec).map_err(err)? })
    }

    /// `steps` steps with `weights` (the learner's `policy_bytes`); `finish`: the last piece of
    /// the rollout. Returns the segment's bytes for the learner's `train_with_segments`.
    pub fn collect(&mut self, weights: &[u8], steps: u32, finish: bool) -> Result<Vec<u8>, JsError> {
        self.inner.collect(weights, steps as usize, finish).map_err(err)
    }
}

/// The throughput benchmark's loop (`env::random_run`), for `./build.sh bench` under Node: the
/// same code the native benchmark runs, so the two figures compare. Returns the reward sum.
#[wasm_bindgen]
pub fn bench_env_random(steps: u32, seed: u64, continuous: bool) -> Result<f64, JsError> {
    let config = Config { continuous, ..Config::default() };
    let run = env::random_run(&config, u64::from(steps), seed).map_err(err)?;
    Ok(run.reward_sum)
}

// ---------------------------------------------------------------------------------------------
// Benchmark entries (`./build.sh bench`): the same library calls as `lunar update-time`, timed by
// the JS caller (evaluations go through `Agent::evaluate`, as `lunar train --eval-every` does).

/// One learner's update, timed from JS: PPO at the zoo sizes (a full 16 x 1024 rollout, batch-64
/// minibatches, 64x64 actor and critic) and a Double DQN gradient step at batch 64, 64x64.
#[wasm_bindgen]
pub struct UpdateBench {
    ppo: agents::Ppo,
    dqn: agents::Dqn,
}

#[wasm_bindgen]
impl UpdateBench {
    #[wasm_bindgen(constructor)]
    pub fn new() -> Result<UpdateBench, JsError> {
        let ppo = agents::Ppo::new(PpoConfig::default(), Config::default(), 0).map_err(err)?;
        let dqn = agents::dqn::update_bench_agent(agents::dqn::update_bench_config()).map_err(err)?;
        Ok(UpdateBench { ppo, dqn })
    }

    /// Fills PPO's rollout (not part of the update's time).
    pub fn collect_ppo(&mut self) -> Result<(), JsError> {
        self.ppo.collect(u64::MAX).map_err(err)?;
        Ok(())
    }

    /// One PPO update over the collected rollout; returns the number of minibatch steps.
    pub fn update_ppo(&mut self) -> Result<u32, JsError> {
        let rewards = vec![0.0f32; self.ppo.rollout().len()];
        Ok(self.ppo.update(&rewards).map_err(err)?.minibatches)
    }

    pub fn dqn_steps(&mut self, steps: u32) -> Result<(), JsError> {
        for _ in 0..steps {
            self.dqn.gradient_step().map_err(err)?;
        }
        Ok(())
    }
}

// ---- Stable-Baselines3 models (src/sb3) -------------------------------------------------------

/// An SB3 `model.save()` zip as one of our checkpoints, for everything that takes weights
/// (`Agent.from_checkpoint`, `Agent.load`, `Agent.checkpoint_info`).
#[wasm_bindgen]
pub fn sb3_import(bytes: &[u8]) -> Result<Vec<u8>, JsError> {
    crate::sb3::import(bytes).map_err(err)
}

/// What an SB3 zip holds: algorithm, our agent for it, layer sizes, activation, SB3 version and
/// the steps it was trained for.
#[wasm_bindgen]
pub fn sb3_summary(bytes: &[u8]) -> Result<JsValue, JsError> {
    to_js(&crate::sb3::Sb3Model::from_zip(bytes).map_err(err)?.summary())
}

/// One of our PPO or DQN checkpoints as a zip that SB3's `PPO.load` / `DQN.load` open.
#[wasm_bindgen]
pub fn sb3_export(checkpoint: &[u8]) -> Result<Vec<u8>, JsError> {
    crate::sb3::export(checkpoint).map_err(err)
}

// ---- What the page shows of the env and of experts (so www/ keeps no copy) ---------------------

/// Names of the observation's entries, the discrete actions and the continuous action's axes,
/// as the page labels them; sized by the env's own dimensions, so a change there fails to build
/// here instead of mislabelling the page.
const OBS_LABELS: [&str; OBS_DIM] = ["x", "y", "vx", "vy", "angle", "ang. vel", "right leg", "left leg"];
/// The leg contact flags (0 or 1) among the observation's entries.
const OBS_IS_CONTACT: [bool; OBS_DIM] = [false, false, false, false, false, false, true, true];
const DISCRETE_ACTION_LABELS: [&str; N_DISCRETE_ACTIONS] = ["nothing", "left engine", "main engine", "right engine"];
const CONTINUOUS_ACTION_LABELS: [&str; env::CONT_ACTION_DIM] = ["main", "lateral"];

/// Where the lander's position sits in an observation (what a goal's distance is measured on).
#[derive(Serialize)]
struct ObsIndex {
    x: usize,
    y: usize,
}

/// How the page names an outcome; `kind`: `"success"`, `"failure"` or `"neither"` (its colour).
#[derive(Serialize)]
struct OutcomeInfo {
    name: Outcome,
    label: &'static str,
    kind: &'static str,
}

fn outcome_info(outcome: Outcome) -> OutcomeInfo {
    let (label, kind) = match outcome {
        Outcome::Landed => ("Landed!", "success"),
        Outcome::Crashed => ("Crashed", "failure"),
        Outcome::OutOfBounds => ("Out of bounds", "failure"),
        Outcome::TimeLimit => ("Time limit", "neither"),
    };
    OutcomeInfo { name: outcome, label, kind }
}

/// The settings form's bounded numbers, by their `Config` field names.
#[derive(Serialize)]
struct ConfigBounds {
    gravity: env::Bounds,
    wind_power: env::Bounds,
    turbulence_power: env::Bounds,
}

#[derive(Serialize)]
struct EnvInfo {
    /// Env steps per second of flight (`env::FPS`).
    fps: f64,
    /// Pixels of Gymnasium's 600 x 400 viewport per world unit (`env::SCALE`).
    scale: f64,
    /// The hull polygon in pixels (`env::LANDER_POLY`), in the order of the RenderState's `hull`.
    lander_poly: [(f64, f64); 6],
    obs_labels: [&'static str; OBS_DIM],
    obs_is_contact: [bool; OBS_DIM],
    discrete_action_labels: [&'static str; N_DISCRETE_ACTIONS],
    continuous_action_labels: [&'static str; env::CONT_ACTION_DIM],
    /// The reward's terms, in the order the page lists them: `{name, about}`, `name` being the
    /// key in a step's `terms` and in the config's `reward_weights`.
    reward_terms: [env::RewardTermInfo; 8],
    /// Gymnasium's weights (1 each), the default of `Config.reward_weights`.
    standard_reward_weights: env::RewardWeights,
    /// The largest weight magnitude a config accepts.
    max_reward_weight: f32,
    /// The settings an env gets when none are given (Gymnasium's).
    default_config: Config,
    config_bounds: ConfigBounds,
    /// Every way an episode ends, in the order of `Outcome`.
    outcomes: [OutcomeInfo; 4],
    obs_index: ObsIndex,
}

/// The env's constants the page draws and labels with.
#[wasm_bindgen]
pub fn env_info() -> Result<JsValue, JsError> {
    to_js(&EnvInfo {
        fps: env::FPS,
        scale: env::SCALE,
        lander_poly: env::LANDER_POLY,
        obs_labels: OBS_LABELS,
        obs_is_contact: OBS_IS_CONTACT,
        discrete_action_labels: DISCRETE_ACTION_LABELS,
        continuous_action_labels: CONTINUOUS_ACTION_LABELS,
        reward_terms: env::REWARD_TERMS,
        standard_reward_weights: env::RewardWeights::STANDARD,
        max_reward_weight: env::MAX_REWARD_WEIGHT,
        default_config: Config::default(),
        config_bounds: ConfigBounds {
            gravity: env::GRAVITY_BOUNDS,
            wind_power: env::WIND_POWER_BOUNDS,
            turbulence_power: env::TURBULENCE_POWER_BOUNDS,
        },
        outcomes: [Outcome::Landed, Outcome::Crashed, Outcome::OutOfBounds, Outcome::TimeLimit].map(outcome_info),
        obs_index: ObsIndex { x: 0, y: 1 },
    })
}

/// The action that fires the engines a pilot holds (`Action::from_thrusters`): the page's keys
/// and touch buttons, in either kind of env.
#[wasm_bindgen]
pub fn thruster_action(main: bool, left: bool, right: bool, continuous: bool) -> Result<JsValue, JsError> {
    to_js(&Action::from_thrusters(main, left, right, continuous))
}

/// The first seed of the evaluation episodes the library flies by default
/// (`session::DEFAULT_EVAL_FIRST_SEED`: far from the seeds training derives), for the page's own
/// evaluations.
#[wasm_bindgen]
pub fn eval_first_seed() -> u32 {
    const SEED: u64 = crate::session::DEFAULT_EVAL_FIRST_SEED;
    const _: () = assert!(SEED <= u32::MAX as u64, "the page passes seeds as u32");
    SEED as u32
}

#[wasm_bindgen]
impl Demos {
    /// Records `expert` (a trained agent, e.g. an imported SB3 model, acting greedily) for
    /// `episodes` seeds from `first_seed` in the env `config`, every step's actor the expert (what
    /// `lunar demos record --expert` writes); source `agent:<name>`. Nothing is added on error.
    pub fn record_expert(&mut self, expert: &mut Agent, config: JsValue, episodes: u32, first_seed: u32) -> Result<(), JsError> {
        let config: Config = from_json(&config, "environment settings")?;
        let agent = expert.inner.get_mut();
        if agent.env_config().continuous != config.continuous {
            return Err(JsError::new("the expert's action kind differs from this environment's"));
        }
        let source = Source::Agent(agent.name().to_string());
        let seeds = crate::eval::seeds(u64::from(first_seed), episodes as usize);
        let mut flights = demos::try_record(&config, &seeds, source, |obs| agent.act(obs, true).map_err(err))?;
        flights.set_actor(Actor::Expert);
        self.inner.merge(flights).map_err(err)
    }
}

/// The aggregate of an experiment's runs (`experiment::summarize`: IQM of the final means with
/// its seeded bootstrap interval, median, share solved, work to a mean of 200 with the unreached
/// runs counted), the same figures `lunar experiment` prints. `runs`: the record's `runs` array
/// (each run's `seed` and `evaluations`; its last evaluation is its final one).
#[wasm_bindgen]
pub fn experiment_summary(runs: JsValue) -> Result<JsValue, JsError> {
    let runs: Vec<crate::experiment::RunRecord> = from_json(&runs, "experiment runs")?;
    to_js(&crate::experiment::summarize(&runs).map_err(err)?)
}

/// An experiment's curve for the page's chart: [`crate::experiment::curve`]. `runs`: as for
/// [`experiment_summary`].
#[wasm_bindgen]
pub fn experiment_curve(runs: JsValue) -> Result<JsValue, JsError> {
    let runs: Vec<crate::experiment::RunRecord> = from_json(&runs, "experiment runs")?;
    to_js(&crate::experiment::curve(&runs).map_err(err)?)
}

// ---- Hyperparameter search (src/study.rs over src/tune) -----------------------------------------
// The page's Tune panel holds a `TuneStudy` (ask, report, finish, the study file) on the main
// thread; each trial trains in a worker as a `TuneTrial`, the same `study::TrialRun` that
// `lunar tune` runs.

use crate::study::{self, Study};
use crate::tune::{Pruner, Sampler};

#[derive(Serialize)]
struct TuneDefaults {
    /// The agents a study can tune (those with an env-step budget), in menu order.
    agents: Vec<&'static str>,
    eval_episodes: usize,
    last_k: usize,
    /// By name: the sampler and pruner objects a study's settings take, with their defaults.
    samplers: std::collections::BTreeMap<&'static str, Sampler>,
    pruners: std::collections::BTreeMap<&'static str, Pruner>,
}

/// What the Tune panel offers before a study exists; `eval_every`: the study's, which is ASHA's
/// first rung by default.
#[wasm_bindgen]
pub fn tune_defaults(eval_every: f64) -> Result<JsValue, JsError> {
    let every = if eval_every.is_finite() && eval_every >= 1.0 { eval_every as u64 } else { 1 };
    let agents = agents::AGENT_NAMES.iter().copied().filter(|n| registry::info(n).is_ok_and(|i| i.budget.is_some())).collect();
    let samplers = [Sampler::Random, Sampler::tpe()].into_iter().map(|s| (s.name(), s)).collect();
    let pruners = [Pruner::None, Pruner::median(), Pruner::asha(every)].into_iter().map(|p| (p.name(), p)).collect();
    to_js(&TuneDefaults { agents, eval_episodes: study::DEFAULT_EVAL_EPISODES, last_k: crate::tune::DEFAULT_LAST_K, samplers, pruners })
}

/// The registry's default search space of agent `name`: `[{name, kind, low, high, log} |
/// {name, kind: "categorical", values}]`, in the order a study draws them.
#[wasm_bindgen]
pub fn tune_space(name: &str) -> Result<JsValue, JsError> {
    to_js(&study::default_space(registry::info(name).map_err(err)?))
}

/// A hyperparameter study (see `study::Study`).
#[wasm_bindgen]
pub struct TuneStudy {
    inner: Study,
}

#[derive(Serialize)]
struct TuneAsk {
    number: usize,
    params: crate::tune::Params,
    config: serde_json::Value,
    seed: u64,
}

#[derive(Serialize)]
struct TuneView<'a> {
    settings: &'a study::Settings,
    space: &'a crate::tune::Space,
    fixed: &'a crate::tune::Params,
    trials: &'a [crate::tune::Trial],
    /// The trials given before the sampler's (trial n < its length runs `enqueued[n]`).
    enqueued: &'a [crate::tune::Params],
    /// The best complete trial's number.
    best: Option<usize>,
    complete: usize,
    pruned: usize,
    failed: usize,
    running: usize,
    importance: Vec<crate::tune::importance::Importance>,
}

#[wasm_bindgen]
impl TuneStudy {
    /// `settings`: a `study::Settings` object; `space`: the text of a space file (as
    /// `lunar tune --space` reads) or undefined for the registry's defaults.
    #[wasm_bindgen(constructor)]
    pub fn new(settings: JsValue, space: Option<String>) -> Result<TuneStudy, JsError> {
        let settings: study::Settings = from_json(&settings, "study settings")?;
        Ok(TuneStudy { inner: Study::new(settings, space.as_deref()).map_err(err)? })
    }

    /// A study file (`to_json`, or `lunar tune`'s study.json) read back for agent `agent`;
    /// its running trials are run again first.
    pub fn from_json(text: &str, agent: &str) -> Result<TuneStudy, JsError> {
        Ok(TuneStudy { inner: Study::from_json(text, agent).map_err(err)? })
    }

    pub fn to_json(&self) -> String {
        self.inner.to_json()
    }

    pub fn agent(&self) -> String {
        self.inner.settings.agent.clone()
    }

    /// The next trial `{number, params, config, seed}` to run, or null once `n_trials` have been
    /// handed out.
    pub fn ask(&mut self, n_trials: u32) -> Result<JsValue, JsError> {
        match self.inner.ask(n_trials as usize).map_err(err)? {
            Some(a) => {
                if a.seed > u64::from(u32::MAX) {
                    return Err(JsError::new(&format!("trial {} would train with seed {}, beyond the page's 32-bit seeds", a.number, a.seed)));
                }
                to_js(&TuneAsk { number: a.number, params: a.params, config: a.config, seed: a.seed })
            }
            None => Ok(JsValue::NULL),
        }
    }

    /// Records trial `number`'s evaluation (the `evaluation` a `TuneTrial` returned); true: the
    /// pruner stops the trial.
    pub fn report(&mut self, number: usize, step: f64, value: f64) -> bool {
        self.inner.report(number, step.max(0.0) as u64, value)
    }

    /// Ends trial `number`: `outcome` "complete" or "pruned"; `error`: it failed, with this reason.
    pub fn finish(&mut self, number: usize, outcome: &str, error: Option<String>) -> Result<(), JsError> {
        let outcome = match (outcome, error) {
            (_, Some(e)) => Err(e),
            ("complete", None) => Ok(study::Ended::Complete),
            ("pruned", None) => Ok(study::Ended::Pruned),
            (other, None) => return Err(JsError::new(&format!("a trial ends complete or pruned, not `{other}`"))),
        };
        self.inner.finish(number, outcome);
        Ok(())
    }

    /// Queues a trial of `values` (an object of searched parameters; `{}`: the agent's defaults)
    /// before the sampler's, as `lunar tune --enqueue` (see `study::Study::enqueue`).
    pub fn enqueue(&mut self, values: JsValue) -> Result<(), JsError> {
        let values: serde_json::Value = from_json(&values, "an enqueued trial")?;
        self.inner.enqueue(&values).map_err(err)
    }

    /// The running trials' workers were stopped: they run again first, from scratch.
    pub fn interrupt(&mut self) {
        self.inner.interrupt();
    }

    /// Everything the panel shows: settings, space, fixed values, trials, the best trial's
    /// number, counts per state and the parameters' importance (`tune::importance`).
    pub fn view(&self) -> Result<JsValue, JsError> {
        let (complete, pruned, failed, running) = self.inner.counts();
        to_js(&TuneView {
            settings: &self.inner.settings,
            space: &self.inner.space,
            fixed: &self.inner.fixed,
            trials: &self.inner.trials,
            enqueued: &self.inner.enqueued,
            best: self.inner.best().map(|t| t.number),
            complete,
            pruned,
            failed,
            running,
            importance: self.inner.importance(),
        })
    }

    /// The hyperparameters a trial with `params` trains with: the study's fixed values and
    /// `params` over the agent's defaults, with the budget set to the study's steps.
    pub fn config_of(&self, params: JsValue) -> Result<JsValue, JsError> {
        let params: crate::tune::Params = from_json(&params, "trial parameters")?;
        to_js(&self.inner.config_of(&params).map_err(err)?)
    }

    /// The best trial's hyperparameters (what a normal run of it trains with), or null.
    pub fn best_config(&self) -> Result<JsValue, JsError> {
        match self.inner.best_config() {
            Some(config) => to_js(&config.map_err(err)?),
            None => Ok(JsValue::NULL),
        }
    }
}

/// One trial training in a worker (`study::TrialRun`).
#[wasm_bindgen]
pub struct TuneTrial {
    inner: study::TrialRun,
}

#[wasm_bindgen]
impl TuneTrial {
    /// `settings`: the study's; `config`, `seed`: what `TuneStudy.ask` handed out.
    #[wasm_bindgen(constructor)]
    pub fn new(settings: JsValue, config: JsValue, seed: u32, demos: Option<Vec<u8>>) -> Result<TuneTrial, JsError> {
        let settings: study::Settings = from_json(&settings, "study settings")?;
        let config: serde_json::Value = from_json(&config, "hyperparameters")?;
        let inner = study::TrialRun::new(&settings, &config, u64::from(seed), demos, Box::new(now_seconds)).map_err(|e| JsError::new(&e))?;
        Ok(TuneTrial { inner })
    }

    /// About `budget` env steps (never past the next evaluation): `{env_steps, total,
    /// evaluation: {step, value} | null, finished, steps_per_second}`.
    pub fn advance(&mut self, budget: u32) -> Result<JsValue, JsError> {
        to_js(&self.inner.advance(u64::from(budget)).map_err(|e| JsError::new(&e))?)
    }
}
