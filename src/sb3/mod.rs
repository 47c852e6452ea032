//! Stable-Baselines3 models in and out: a `model.save()` zip becomes one of our checkpoints, and
//! our PPO and DQN checkpoints become zips that SB3's `PPO.load()` / `DQN.load()` open.
//!
//! Read: the zip's `data` (SB3's attributes as JSON: algorithm, spaces, readable `policy_kwargs`)
//! and `policy.pth` (the policy's state dict, see [`torch`]). Supported: PPO and A2C `MlpPolicy`,
//! discrete or continuous, any `net_arch` of Linear layers (shared trunk or separate `pi` / `vf`),
//! tanh or ReLU; DQN `MlpPolicy`. Layer sizes come from the tensors, the activation from
//! `policy_kwargs` (SB3's defaults where absent: tanh for PPO/A2C, ReLU for DQN). The spaces must
//! be LunarLander's (8 floats; 4 actions or 2 continuous), v2 and v3 alike.
//!
//! Mapping (SB3 state dict -> our tensor names, see `agents::ppo` and `agents::dqn`):
//!
//! | SB3                                                           | ours                    |
//! |---------------------------------------------------------------|-------------------------|
//! | `mlp_extractor.shared_net.{i}` ++ `policy_net.{i}`, `action_net` | `actor.{0..}`         |
//! | `mlp_extractor.shared_net.{i}` ++ `value_net.{i}`, `value_net`   | `critic.{0..}`        |
//! | `log_std` `[2]`                                               | `actor.log_std`         |
//! | `q_net.q_net.{i}` (`q_net_target` is dropped: ours is a copy)  | `q.{0..}`               |
//!
//! A shared trunk (SB3 < 1.8) is copied into both networks: the forward pass is the same, and
//! fine-tuning then trains the two copies apart. A2C's policy is SB3's `ActorCriticPolicy`, the
//! same as PPO's, so an A2C model becomes a PPO agent (and fine-tunes with PPO).

pub mod archive;
pub mod torch;

use serde::Serialize;
use serde_json::{Map, Value, json};

use crate::agents::{self, AgentError, DqnConfig, PpoConfig, config_from_json, read_checkpoint_header};
use crate::env::{self, CONT_ACTION_DIM, N_DISCRETE_ACTIONS, OBS_DIM};
use crate::nn::Activation;
use crate::nn::checkpoint::{self, Reader, TensorData};
use archive::Archive;
use torch::{PickleWriter, StateTensor};

/// Widest layer and most layers of an imported network (rl-zoo's LunarLander models are 256 wide
/// and 2 deep).
pub const MAX_WIDTH: usize = 1024;
pub const MAX_LAYERS: usize = 8;

#[derive(Debug, thiserror::Error)]
pub enum Sb3Error {
    #[error("not a Stable-Baselines3 model: {0}")]
    NotSb3(String),
    #[error("{0}")]
    Archive(String),
    #[error("{0}")]
    Missing(String),
    #[error("policy.pth: refused pickle: {0}")]
    Pickle(String),
    #[error("policy.pth: tensor `{name}` {reason}")]
    Tensor { name: String, reason: String },
    #[error("`data`: {0}")]
    Data(String),
    #[error("unsupported model: {0}")]
    Unsupported(String),
    #[error("export: {0}")]
    Export(String),
    #[error(transparent)]
    Agent(#[from] AgentError),
}

/// SB3's algorithms that map onto ours.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Algorithm {
    #[serde(rename = "PPO")]
    Ppo,
    #[serde(rename = "A2C")]
    A2c,
    #[serde(rename = "DQN")]
    Dqn,
}

impl Algorithm {
    pub fn name(self) -> &'static str {
        match self {
            Algorithm::Ppo => "PPO",
            Algorithm::A2c => "A2C",
            Algorithm::Dqn => "DQN",
        }
    }
}

/// One `torch.nn.Linear`: `weight` `[out, input]` row-major, `bias` `[out]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Linear {
    pub out: usize,
    pub input: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

/// An SB3 policy in our terms: the layers of each network in order.
#[derive(Clone, Debug, PartialEq)]
pub struct Sb3Model {
    pub algorithm: Algorithm,
    pub continuous: bool,
    pub activation: Activation,
    /// PPO/A2C: policy layers then `action_net`; DQN: the Q-network.
    pub actor: Vec<Linear>,
    /// PPO/A2C: value layers then `value_net`; DQN: empty.
    pub critic: Vec<Linear>,
    /// Continuous PPO/A2C only.
    pub log_std: Option<Vec<f32>>,
    pub sb3_version: Option<String>,
    pub num_timesteps: Option<u64>,
}

/// What the page and the CLI say about an imported model.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub algorithm: Algorithm,
    pub agent: &'static str,
    pub action_space: String,
    pub actor_hidden: Vec<usize>,
    pub critic_hidden: Vec<usize>,
    pub activation: Activation,
    pub sb3_version: Option<String>,
    pub num_timesteps: Option<u64>,
}

/// A zip archive's first bytes (a local file header, or the end record of an empty archive).
pub fn is_zip(bytes: &[u8]) -> bool {
    bytes.starts_with(b"PK\x03\x04") || bytes.starts_with(b"PK\x05\x06")
}

/// An SB3 zip as one of our checkpoints (safetensors bytes that every loader of weights takes).
pub fn import(bytes: &[u8]) -> Result<Vec<u8>, Sb3Error> {
    Sb3Model::from_zip(bytes)?.to_checkpoint()
}

/// Our checkpoint, or an SB3 zip converted into one: for every place a weights file is read.
pub fn checkpoint_bytes(bytes: Vec<u8>) -> Result<Vec<u8>, Sb3Error> {
    if is_zip(&bytes) { import(&bytes) } else { Ok(bytes) }
}

/// Our PPO or DQN checkpoint as an SB3 zip.
pub fn export(checkpoint: &[u8]) -> Result<Vec<u8>, Sb3Error> {
    Sb3Model::from_checkpoint(checkpoint)?.to_zip()
}

fn hidden(layers: &[Linear]) -> Vec<usize> {
    layers[..layers.len().saturating_sub(1)].iter().map(|l| l.out).collect()
}

// ---------------------------------------------------------------------------------------------
// Reading SB3's `data`

fn unsupported(text: String) -> Sb3Error {
    Sb3Error::Unsupported(text)
}

/// The class name inside SB3's readable form of a class, e.g. `<class 'torch.nn.modules.activation.ReLU'>`
/// or `<function ActorCriticPolicy.__init__ at 0x...>`.
fn class_path(text: &str) -> &str {
    let inner = text.trim_start_matches("<class '").trim_start_matches("<function ");
    inner.split(['\'', ' ', '>']).next().unwrap_or(inner)
}

/// `(module, class)` of the saved policy class.
fn policy_class(data: &Map<String, Value>) -> Result<(String, String), Sb3Error> {
    match data.get("policy_class") {
        Some(Value::String(alias)) => Ok((String::new(), alias.clone())),
        Some(Value::Object(o)) => {
            let module = o.get("__module__").and_then(Value::as_str).unwrap_or_default().to_string();
            let init = o.get("__init__").and_then(Value::as_str).unwrap_or_default();
            let class = class_path(init).split('.').next().unwrap_or_default().to_string();
            if class.is_empty() {
                return Err(Sb3Error::Data("`policy_class` names no class (no readable `__init__`)".into()));
            }
            Ok((module, class))
        }
        _ => Err(Sb3Error::Data("no `policy_class`".into())),
    }
}

fn algorithm(data: &Map<String, Value>) -> Result<Algorithm, Sb3Error> {
    let (module, class) = policy_class(data)?;
    let family = module.split('.').nth(1).unwrap_or_default();
    let found = if module.is_empty() { format!("`{class}`") } else { format!("`{module}.{class}`") };
    match (family, class.as_str()) {
        ("common" | "", "ActorCriticPolicy" | "MlpPolicy") if !data.contains_key("exploration_rate") => {
            // PPO saves its clipping range; A2C has none.
            Ok(if data.contains_key("clip_range") { Algorithm::Ppo } else { Algorithm::A2c })
        }
        ("dqn", "DQNPolicy") => Ok(Algorithm::Dqn),
        ("", "MlpPolicy") => Ok(Algorithm::Dqn),
        (_, "ActorCriticCnnPolicy" | "CnnPolicy") => Err(unsupported(format!(
            "policy class {found} is a CnnPolicy (image observations); LunarLander models use MlpPolicy"
        ))),
        (_, c) if c.contains("MultiInput") => Err(unsupported(format!(
            "policy class {found} is a MultiInputPolicy (dict observations); LunarLander models use MlpPolicy"
        ))),
        _ => {
            let algo = if family.is_empty() || family == "common" { "this algorithm".to_string() } else { family.to_uppercase() };
            Err(unsupported(format!(
                "policy class {found} ({algo}) is not supported; PPO, A2C and DQN with MlpPolicy are"
            )))
        }
    }
}

fn space_type(space: &Value) -> String {
    space.get(":type:").and_then(Value::as_str).map(|t| class_path(t).to_string()).unwrap_or_else(|| "unknown".into())
}

fn space_shape(space: &Value) -> Option<Vec<u64>> {
    space.get("_shape")?.as_array()?.iter().map(Value::as_u64).collect()
}

/// SB3 writes numpy integers as strings (`"4"`), plain ones as numbers.
fn space_int(space: &Value, key: &str) -> Option<i64> {
    match space.get(key)? {
        Value::Number(n) => n.as_i64(),
        Value::String(s) => s.trim().parse().ok(),
        _ => None,
    }
}

fn describe_space(space: &Value) -> String {
    let kind = space_type(space);
    let short = kind.rsplit('.').next().unwrap_or(&kind).to_string();
    match (short.as_str(), space_int(space, "n"), space_shape(space)) {
        ("Discrete", Some(n), _) => format!("Discrete({n})"),
        (_, _, Some(shape)) => format!("{short} of shape {shape:?}"),
        _ => short,
    }
}

/// Whether the action space is continuous, after checking both spaces are LunarLander's.
fn check_spaces(data: &Map<String, Value>) -> Result<bool, Sb3Error> {
    let obs = data.get("observation_space").ok_or_else(|| Sb3Error::Data("no `observation_space`".into()))?;
    let act = data.get("action_space").ok_or_else(|| Sb3Error::Data("no `action_space`".into()))?;
    let obs_ok = space_type(obs).ends_with(".Box")
        && space_shape(obs) == Some(vec![OBS_DIM as u64])
        && obs.get("dtype").and_then(Value::as_str).is_none_or(|d| d.starts_with("float"));
    if !obs_ok {
        return Err(unsupported(format!(
            "the observation space is {}, LunarLander's is Box of shape [8] (float32): a model of another env",
            describe_space(obs)
        )));
    }
    let kind = space_type(act);
    if kind.ends_with(".Discrete") && space_int(act, "n") == Some(N_DISCRETE_ACTIONS as i64) && space_int(act, "start").unwrap_or(0) == 0 {
        return Ok(false);
    }
    if kind.ends_with(".Box") && space_shape(act) == Some(vec![CONT_ACTION_DIM as u64]) {
        return Ok(true);
    }
    Err(unsupported(format!(
        "the action space is {}, LunarLander's is Discrete(4) or Box of shape [2]: a model of another env",
        describe_space(act)
    )))
}

fn activation(data: &Map<String, Value>, algorithm: Algorithm) -> Result<Activation, Sb3Error> {
    let kwargs = data.get("policy_kwargs").and_then(Value::as_object);
    if let Some(extractor) = kwargs.and_then(|k| k.get("features_extractor_class")).and_then(Value::as_str)
        && !extractor.contains("FlattenExtractor")
    {
        return Err(unsupported(format!("features extractor `{}`; only MlpPolicy's FlattenExtractor is read", class_path(extractor))));
    }
    if data.get("use_sde").and_then(Value::as_bool) == Some(true) {
        return Err(unsupported("gSDE (`use_sde=True`) policies are not supported".into()));
    }
    match kwargs.and_then(|k| k.get("activation_fn")) {
        None | Some(Value::Null) => Ok(if algorithm == Algorithm::Dqn { Activation::Relu } else { Activation::Tanh }),
        Some(Value::String(text)) => match class_path(text).rsplit('.').next().unwrap_or_default() {
            "Tanh" => Ok(Activation::Tanh),
            "ReLU" => Ok(Activation::Relu),
            other => Err(unsupported(format!("activation `{other}`; tanh and ReLU are supported"))),
        },
        Some(other) => Err(Sb3Error::Data(format!("`policy_kwargs.activation_fn` is {other}, not a class name"))),
    }
}

// ---------------------------------------------------------------------------------------------
// Reading the state dict

/// The Linear layers `{prefix}.{i}.weight|bias` in index order (`Sequential` numbers activations
/// too, so the indices are 0, 2, 4, ...).
fn take_layers(tensors: &mut Vec<(String, StateTensor)>, prefix: &str) -> Result<Vec<Linear>, Sb3Error> {
    let mut indices: Vec<usize> = Vec::new();
    for (name, _) in tensors.iter() {
        if let Some(rest) = name.strip_prefix(prefix).and_then(|r| r.strip_prefix('.')) {
            let index = rest.strip_suffix(".weight").or_else(|| rest.strip_suffix(".bias"));
            let index = index.and_then(|i| i.parse::<usize>().ok());
            let index = index.ok_or_else(|| Sb3Error::Tensor { name: name.clone(), reason: "is not a Linear layer's weight or bias".into() })?;
            if !indices.contains(&index) {
                indices.push(index);
            }
        }
    }
    indices.sort_unstable();
    indices.iter().map(|i| take_linear(tensors, &format!("{prefix}.{i}"))).collect()
}

fn take(tensors: &mut Vec<(String, StateTensor)>, name: &str) -> Option<StateTensor> {
    let at = tensors.iter().position(|(n, _)| n == name)?;
    Some(tensors.remove(at).1)
}

fn take_linear(tensors: &mut Vec<(String, StateTensor)>, prefix: &str) -> Result<Linear, Sb3Error> {
    let missing = |name: String| Sb3Error::Missing(format!("policy.pth has no tensor `{name}`"));
    let weight = take(tensors, &format!("{prefix}.weight")).ok_or_else(|| missing(format!("{prefix}.weight")))?;
    let bias = take(tensors, &format!("{prefix}.bias")).ok_or_else(|| missing(format!("{prefix}.bias")))?;
    let (out, input) = match weight.shape[..] {
        [out, input] if out > 0 && input > 0 => (out, input),
        _ => return Err(Sb3Error::Tensor { name: format!("{prefix}.weight"), reason: format!("has shape {:?}, not [out, in]", weight.shape) }),
    };
    if bias.shape != [out] {
        return Err(Sb3Error::Tensor { name: format!("{prefix}.bias"), reason: format!("has shape {:?}, expected [{out}]", bias.shape) });
    }
    Ok(Linear { out, input, weight: weight.values, bias: bias.values })
}

/// Checks that the layers chain from the observation to `outputs`.
fn check_chain(layers: &[Linear], names: &[String], outputs: usize, what: &str) -> Result<(), Sb3Error> {
    let mut width = OBS_DIM;
    for (layer, name) in layers.iter().zip(names) {
        if layer.input != width {
            return Err(Sb3Error::Tensor {
                name: format!("{name}.weight"),
                reason: format!("takes {} inputs but follows {width} values", layer.input),
            });
        }
        width = layer.out;
    }
    if width != outputs {
        return Err(unsupported(format!("the {what} has {width} outputs, LunarLander needs {outputs}")));
    }
    Ok(())
}

fn check_finite(layers: &[Linear], names: &[String]) -> Result<(), Sb3Error> {
    for (layer, name) in layers.iter().zip(names) {
        for (part, values) in [("weight", &layer.weight), ("bias", &layer.bias)] {
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(Sb3Error::Tensor { name: format!("{name}.{part}"), reason: format!("holds {} at flat index {i}; nothing was loaded", values[i]) });
            }
        }
    }
    Ok(())
}

/// Names of the layers `{prefix}.{0, 2, 4, ...}` for messages.
fn sequential_names(prefix: &str, n: usize) -> Vec<String> {
    (0..n).map(|i| format!("{prefix}.{}", 2 * i)).collect()
}

impl Sb3Model {
    pub fn from_zip(bytes: &[u8]) -> Result<Self, Sb3Error> {
        let mut zip = Archive::open(bytes, "the model zip")?;
        let data = zip.require("data", "SB3's saved attributes; is this a `model.save()` zip?")?;
        let data: Value = serde_json::from_slice(&data).map_err(|e| Sb3Error::Data(format!("not JSON: {e}")))?;
        let Value::Object(data) = data else {
            return Err(Sb3Error::Data("not a JSON object".into()));
        };
        let algorithm = algorithm(&data)?;
        let continuous = check_spaces(&data)?;
        if continuous && algorithm == Algorithm::Dqn {
            return Err(unsupported("a DQN with a continuous action space".into()));
        }
        let activation = activation(&data, algorithm)?;
        let pth = zip.require("policy.pth", "the policy's weights")?;
        let mut tensors = torch::read_state_dict(&pth)?;
        let sb3_version = zip.read("_stable_baselines3_version")?.map(|v| String::from_utf8_lossy(&v).trim().chars().take(32).collect());
        let num_timesteps = data.get("num_timesteps").and_then(Value::as_u64);
        let actions = if continuous { CONT_ACTION_DIM } else { N_DISCRETE_ACTIONS };

        let (actor, critic, log_std) = if algorithm == Algorithm::Dqn {
            let q = take_layers(&mut tensors, "q_net.q_net")?;
            tensors.retain(|(n, _)| !n.starts_with("q_net_target."));
            let names = sequential_names("q_net.q_net", q.len());
            check_chain(&q, &names, actions, "Q-network")?;
            check_finite(&q, &names)?;
            (q, Vec::new(), None)
        } else {
            let shared = take_layers(&mut tensors, "mlp_extractor.shared_net")?;
            let pi = take_layers(&mut tensors, "mlp_extractor.policy_net")?;
            let vf = take_layers(&mut tensors, "mlp_extractor.value_net")?;
            let action_net = take_linear(&mut tensors, "action_net")?;
            let value_net = take_linear(&mut tensors, "value_net")?;
            let mut names = sequential_names("mlp_extractor.shared_net", shared.len());
            let mut actor_names = names.clone();
            actor_names.extend(sequential_names("mlp_extractor.policy_net", pi.len()));
            actor_names.push("action_net".into());
            names.extend(sequential_names("mlp_extractor.value_net", vf.len()));
            names.push("value_net".into());
            let actor: Vec<Linear> = shared.iter().cloned().chain(pi).chain([action_net]).collect();
            let critic: Vec<Linear> = shared.into_iter().chain(vf).chain([value_net]).collect();
            check_chain(&actor, &actor_names, actions, "policy (action_net)")?;
            check_chain(&critic, &names, 1, "value function (value_net)")?;
            check_finite(&actor, &actor_names)?;
            check_finite(&critic, &names)?;
            let log_std = match (take(&mut tensors, "log_std"), continuous) {
                (Some(t), true) if t.shape == [CONT_ACTION_DIM] => {
                    if let Some(i) = t.values.iter().position(|v| !v.is_finite()) {
                        return Err(Sb3Error::Tensor { name: "log_std".into(), reason: format!("holds {} at index {i}; nothing was loaded", t.values[i]) });
                    }
                    Some(t.values)
                }
                (Some(t), true) => {
                    return Err(unsupported(format!("`log_std` has shape {:?} (gSDE?); a diagonal Gaussian has [2]", t.shape)));
                }
                (None, true) => return Err(Sb3Error::Missing("policy.pth has no tensor `log_std` (continuous policy)".into())),
                (Some(_), false) => return Err(Sb3Error::Tensor { name: "log_std".into(), reason: "in a discrete policy".into() }),
                (None, false) => None,
            };
            (actor, critic, log_std)
        };
        let widest = actor.iter().chain(&critic).map(|l| l.out.max(l.input)).max().unwrap_or(0);
        if widest > MAX_WIDTH {
            // Our agents build (orthogonally initialise) the network before loading weights into it.
            return Err(unsupported(format!("a layer of {widest} units; at most {MAX_WIDTH} are read")));
        }
        if actor.len().max(critic.len()) > MAX_LAYERS {
            return Err(unsupported(format!("{} layers; at most {MAX_LAYERS} are read", actor.len().max(critic.len()))));
        }
        if let Some((name, _)) = tensors.first() {
            return Err(Sb3Error::Tensor {
                name: name.clone(),
                reason: format!("is not part of an {} MlpPolicy (a features extractor or another policy?)", algorithm.name()),
            });
        }
        Ok(Self { algorithm, continuous, activation, actor, critic, log_std, sb3_version, num_timesteps })
    }

    pub fn summary(&self) -> Summary {
        Summary {
            algorithm: self.algorithm,
            agent: if self.algorithm == Algorithm::Dqn { "dqn" } else { "ppo" },
            action_space: if self.continuous { "Box(2)".into() } else { "Discrete(4)".into() },
            actor_hidden: hidden(&self.actor),
            critic_hidden: hidden(&self.critic),
            activation: self.activation,
            sb3_version: self.sb3_version.clone(),
            num_timesteps: self.num_timesteps,
        }
    }

    /// Our agent's config and tensors for this model: the agent name, its config JSON and the
    /// named tensors.
    fn our_tensors(&self) -> (&'static str, String, Vec<(String, TensorData)>) {
        let mut tensors = Vec::new();
        let mut push = |prefix: &str, layers: &[Linear]| {
            for (i, l) in layers.iter().enumerate() {
                tensors.push((format!("{prefix}.{i}.weight"), TensorData::f32(&[l.out, l.input], &l.weight)));
                tensors.push((format!("{prefix}.{i}.bias"), TensorData::f32(&[l.out], &l.bias)));
            }
        };
        if self.algorithm == Algorithm::Dqn {
            push("q", &self.actor);
            let config = DqnConfig { hidden: hidden(&self.actor), activation: self.activation, ..DqnConfig::default() };
            return ("dqn", serde_json::to_string(&config).expect("config serialises"), tensors);
        }
        push("actor", &self.actor);
        push("critic", &self.critic);
        if let Some(log_std) = &self.log_std {
            tensors.push(("actor.log_std".into(), TensorData::f32(&[log_std.len()], log_std)));
        }
        let (actor_hidden, critic_hidden) = (hidden(&self.actor), hidden(&self.critic));
        let config = PpoConfig {
            critic_hidden: (critic_hidden != actor_hidden).then_some(critic_hidden),
            hidden: actor_hidden,
            activation: self.activation,
            ..PpoConfig::default()
        };
        ("ppo", serde_json::to_string(&config).expect("config serialises"), tensors)
    }

    /// Our checkpoint: built through the agent (so the metadata is exactly what it writes) and
    /// loaded back into it once, which checks every name and shape.
    pub fn to_checkpoint(&self) -> Result<Vec<u8>, Sb3Error> {
        let (name, config_json, tensors) = self.our_tensors();
        let env = env::Config { continuous: self.continuous, ..env::Config::default() };
        let setup = agents::AgentSetup { config_json: Some(config_json), ..agents::AgentSetup::new(name, env, 0) };
        let mut agent = agents::build_agent(&setup)?;
        let mut metadata = agents::checkpoint_metadata(agent.as_ref());
        let source = json!({
            "from": "stable-baselines3",
            "algorithm": self.algorithm.name(),
            "sb3_version": self.sb3_version,
            "num_timesteps": self.num_timesteps,
        });
        metadata.insert("imported".into(), source.to_string());
        let bytes = checkpoint::write(&tensors, &metadata).map_err(AgentError::from)?;
        agent.load(&bytes)?;
        Ok(bytes)
    }

    /// Reads one of our PPO or DQN checkpoints.
    pub fn from_checkpoint(bytes: &[u8]) -> Result<Self, Sb3Error> {
        let header = read_checkpoint_header(bytes)?;
        let reader = Reader::new(bytes).map_err(AgentError::from)?;
        let layers = |prefix: &str| -> Result<Vec<Linear>, Sb3Error> {
            let mut out = Vec::new();
            while let Ok(shape) = reader.shape(&format!("{prefix}.{}.weight", out.len())) {
                let i = out.len();
                let [o, inp] = shape[..] else {
                    return Err(Sb3Error::Export(format!("`{prefix}.{i}.weight` has shape {shape:?}")));
                };
                let weight = reader.f32(&format!("{prefix}.{i}.weight"), &[o, inp]).map_err(AgentError::from)?;
                let bias = reader.f32(&format!("{prefix}.{i}.bias"), &[o]).map_err(AgentError::from)?;
                out.push(Linear { out: o, input: inp, weight, bias });
            }
            if out.is_empty() {
                return Err(Sb3Error::Export(format!("the checkpoint has no `{prefix}.0.weight`")));
            }
            Ok(out)
        };
        let num_timesteps = Some(header.env_steps);
        match agents::kind_from_name(&header.agent)? {
            agents::AgentKind::Ppo => {
                let config = config_from_json(&PpoConfig::default(), &header.config_json)?;
                let log_std = if header.env.continuous {
                    Some(reader.f32("actor.log_std", &[CONT_ACTION_DIM]).map_err(AgentError::from)?)
                } else {
                    None
                };
                Ok(Self {
                    algorithm: Algorithm::Ppo,
                    continuous: header.env.continuous,
                    activation: config.activation,
                    actor: layers("actor")?,
                    critic: layers("critic")?,
                    log_std,
                    sb3_version: None,
                    num_timesteps,
                })
            }
            agents::AgentKind::Dqn => {
                let config = config_from_json(&DqnConfig::default(), &header.config_json)?;
                Ok(Self {
                    algorithm: Algorithm::Dqn,
                    continuous: false,
                    activation: config.activation,
                    actor: layers("q")?,
                    critic: Vec::new(),
                    log_std: None,
                    sb3_version: None,
                    num_timesteps,
                })
            }
            _ => Err(Sb3Error::Export(format!(
                "`{}` has no Stable-Baselines3 counterpart; PPO and DQN checkpoints export",
                header.agent
            ))),
        }
    }

    /// The SB3 zip: `data`, `policy.pth`, `policy.optimizer.pth` (SB3 loads with `exact_match`,
    /// so an optimiser state must be there; it is a fresh Adam's) and `_stable_baselines3_version`.
    pub fn to_zip(&self) -> Result<Vec<u8>, Sb3Error> {
        let mut state: Vec<(String, StateTensor)> = Vec::new();
        let mut push = |name: String, l: &Linear| {
            state.push((format!("{name}.weight"), StateTensor { shape: vec![l.out, l.input], values: l.weight.clone() }));
            state.push((format!("{name}.bias"), StateTensor { shape: vec![l.out], values: l.bias.clone() }));
        };
        let n_hidden = |layers: &[Linear]| layers.len() - 1;
        if self.algorithm == Algorithm::Dqn {
            for prefix in ["q_net.q_net", "q_net_target.q_net"] {
                for (i, l) in self.actor.iter().enumerate() {
                    push(format!("{prefix}.{}", 2 * i), l);
                }
            }
        } else {
            for (i, l) in self.actor[..n_hidden(&self.actor)].iter().enumerate() {
                push(format!("mlp_extractor.policy_net.{}", 2 * i), l);
            }
            for (i, l) in self.critic[..n_hidden(&self.critic)].iter().enumerate() {
                push(format!("mlp_extractor.value_net.{}", 2 * i), l);
            }
            push("action_net".into(), self.actor.last().expect("checked non-empty"));
            push("value_net".into(), self.critic.last().expect("checked non-empty"));
        }
        if let Some(log_std) = &self.log_std {
            state.insert(0, ("log_std".into(), StateTensor { shape: vec![log_std.len()], values: log_std.clone() }));
        }
        // The optimiser covers the online network only (DQN's target is not trained).
        let trained = if self.algorithm == Algorithm::Dqn { state.len() / 2 } else { state.len() };
        let data = serde_json::to_vec_pretty(&self.sb3_data()).map_err(|e| Sb3Error::Export(e.to_string()))?;
        archive::write_stored(&[
            ("data".into(), data),
            ("policy.optimizer.pth".into(), adam_state(trained, self.learning_rate())?),
            ("policy.pth".into(), torch::write_state_dict(&state)?),
            ("_stable_baselines3_version".into(), b"2.9.2".to_vec()),
        ])
    }

    fn learning_rate(&self) -> f64 {
        if self.algorithm == Algorithm::Dqn { DqnConfig::default().learning_rate } else { PpoConfig::default().learning_rate }
    }

    /// SB3's `data` JSON: what `load()` needs (spaces, policy class and kwargs, as cloudpickle
    /// would write them, plus their readable forms) and the algorithm's hyperparameters.
    fn sb3_data(&self) -> Value {
        let activation = match self.activation {
            Activation::Tanh => "Tanh",
            Activation::Relu => "ReLU",
        };
        let act_class = format!("<class 'torch.nn.modules.activation.{activation}'>");
        let net_arch = if self.algorithm == Algorithm::Dqn {
            json!(hidden(&self.actor))
        } else {
            json!({"pi": hidden(&self.actor), "vf": hidden(&self.critic)})
        };
        let mut kwargs = PickleWriter::new();
        kwargs.op(b'}').mark().string("net_arch");
        match self.algorithm {
            Algorithm::Dqn => pickle_ints(&mut kwargs, &hidden(&self.actor)),
            _ => {
                kwargs.op(b'}').mark().string("pi");
                pickle_ints(&mut kwargs, &hidden(&self.actor));
                kwargs.string("vf");
                pickle_ints(&mut kwargs, &hidden(&self.critic));
                kwargs.op(b'u');
            }
        }
        kwargs.string("activation_fn").global("torch.nn.modules.activation", activation).op(b'u');

        let (module, class) = match self.algorithm {
            Algorithm::Dqn => ("stable_baselines3.dqn.policies", "DQNPolicy"),
            _ => ("stable_baselines3.common.policies", "ActorCriticPolicy"),
        };
        let mut policy = PickleWriter::new();
        policy.global(module, class);

        // Box(low=np.array([...], 'float32'), high=..., shape=None, dtype=np.float32)
        let two_pi = std::f32::consts::TAU as f64;
        let obs_low = [-2.5, -2.5, -10.0, -10.0, -two_pi, -10.0, -0.0, -0.0];
        let obs_high = [2.5, 2.5, 10.0, 10.0, two_pi, 10.0, 1.0, 1.0];
        let obs_space = pickle_box(&obs_low, &obs_high);
        let action_space = if self.continuous {
            pickle_box(&[-1.0, -1.0], &[1.0, 1.0])
        } else {
            let mut p = PickleWriter::new();
            p.global("gymnasium.spaces.discrete", "Discrete").int(N_DISCRETE_ACTIONS as i64).op(0x85).op(b'R');
            p.finish()
        };
        let mut data = json!({
            "policy_class": {
                ":type:": "<class 'abc.ABCMeta'>",
                ":serialized:": base64(&policy.finish()),
                "__module__": module,
                "__init__": format!("<function {class}.__init__>"),
            },
            "policy_kwargs": {
                ":type:": "<class 'dict'>",
                ":serialized:": base64(&kwargs.finish()),
                "net_arch": net_arch,
                "activation_fn": act_class,
            },
            "observation_space": {
                ":type:": "<class 'gymnasium.spaces.box.Box'>",
                ":serialized:": base64(&obs_space),
                "dtype": "float32",
                "_shape": [OBS_DIM],
            },
            "action_space": if self.continuous {
                json!({":type:": "<class 'gymnasium.spaces.box.Box'>", ":serialized:": base64(&action_space), "dtype": "float32", "_shape": [CONT_ACTION_DIM]})
            } else {
                json!({":type:": "<class 'gymnasium.spaces.discrete.Discrete'>", ":serialized:": base64(&action_space), "dtype": "int64", "n": N_DISCRETE_ACTIONS, "start": 0, "_shape": []})
            },
            "n_envs": 1,
            "num_timesteps": self.num_timesteps.unwrap_or(0),
            "use_sde": false,
            "sde_sample_freq": -1,
            "learning_rate": self.learning_rate(),
        });
        let extra = match self.algorithm {
            Algorithm::Dqn => {
                let c = DqnConfig::default();
                json!({
                    "gamma": c.gamma, "batch_size": c.batch_size, "buffer_size": c.buffer_size,
                    "learning_starts": c.learning_starts, "target_update_interval": c.target_update_interval,
                    "exploration_fraction": c.exploration_fraction, "exploration_initial_eps": c.exploration_initial_eps,
                    "exploration_final_eps": c.exploration_final_eps, "max_grad_norm": c.max_grad_norm,
                })
            }
            _ => {
                let c = PpoConfig::default();
                json!({
                    "n_steps": c.n_steps, "batch_size": c.batch_size, "n_epochs": c.n_epochs, "gamma": c.gamma,
                    "gae_lambda": c.gae_lambda, "clip_range": c.clip_range, "clip_range_vf": null,
                    "normalize_advantage": c.normalize_advantage, "ent_coef": c.ent_coef, "vf_coef": c.vf_coef,
                    "max_grad_norm": c.max_grad_norm, "target_kl": null,
                })
            }
        };
        if let (Value::Object(d), Value::Object(e)) = (&mut data, extra) {
            d.extend(e);
        }
        data
    }
}

fn pickle_ints(p: &mut PickleWriter, values: &[usize]) {
    p.op(b']');
    if !values.is_empty() {
        p.mark();
        for &v in values {
            p.int(v as i64);
        }
        p.op(b'e');
    }
}

fn pickle_floats_array(p: &mut PickleWriter, values: &[f64]) {
    p.global("numpy", "array").mark().op(b']').mark();
    for &v in values {
        p.float(v);
    }
    p.op(b'e').string("float32").tuple().op(b'R');
}

fn pickle_box(low: &[f64], high: &[f64]) -> Vec<u8> {
    let mut p = PickleWriter::new();
    p.global("gymnasium.spaces.box", "Box").mark();
    pickle_floats_array(&mut p, low);
    pickle_floats_array(&mut p, high);
    p.none().global("numpy", "float32").tuple().op(b'R');
    p.finish()
}

/// A fresh `torch.optim.Adam` state dict over `n` parameters (SB3's defaults, eps 1e-5).
fn adam_state(n: usize, lr: f64) -> Result<Vec<u8>, Sb3Error> {
    let mut p = PickleWriter::new();
    p.op(b'}').mark().string("state").op(b'}').string("param_groups").op(b']').op(b'}').mark();
    p.string("lr").float(lr);
    p.string("betas").float(0.9).float(0.999).op(0x86);
    p.string("eps").float(1e-5);
    p.string("weight_decay").int(0);
    for flag in ["amsgrad", "maximize", "capturable", "differentiable", "decoupled_weight_decay"] {
        p.string(flag).bool(false);
    }
    p.string("foreach").none().string("fused").none();
    p.string("params");
    pickle_ints(&mut p, &(0..n).collect::<Vec<_>>());
    p.op(b'u').op(b'a').op(b'u');
    torch::write_pth(p.finish(), Vec::new())
}

/// Standard base64 with padding (SB3 decodes `:serialized:` with `base64.b64decode`).
fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for i in 0..4 {
            if i <= chunk.len() {
                out.push(ALPHABET[(n >> (18 - 6 * i) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

// ---------------------------------------------------------------------------------------------
// Comparing with SB3

/// Our networks' raw outputs on a batch of observations, named as the fixtures name SB3's.
#[derive(Clone, Debug, Serialize)]
pub struct Outputs {
    /// `logits` (discrete PPO), `means` (continuous PPO) or `q_values` (DQN).
    pub kind: &'static str,
    pub head: Vec<Vec<f32>>,
    /// The critic's values (PPO only).
    pub values: Option<Vec<f32>>,
    pub log_std: Option<Vec<f32>>,
    /// Greedy actions as the env takes them: an index, or `[main, lateral]` clipped to [-1, 1].
    pub actions: Vec<Value>,
}

/// Forward pass of one of our PPO or DQN checkpoints (or an SB3 zip, converted first).
pub fn forward(bytes: &[u8], obs: &[env::Obs]) -> Result<Outputs, Sb3Error> {
    let bytes = checkpoint_bytes(bytes.to_vec())?;
    let header = read_checkpoint_header(&bytes)?;
    let action = |a: env::Action| match a {
        env::Action::Discrete(i) => json!(i),
        env::Action::Continuous(v) => json!(v),
    };
    match agents::kind_from_name(&header.agent)? {
        agents::AgentKind::Ppo => {
            let config = config_from_json(&PpoConfig::default(), &header.config_json)?;
            let mut ppo = agents::Ppo::new(config, header.env.clone(), 0)?;
            agents::Agent::load(&mut ppo, &bytes)?;
            let (head, values) = ppo.heads_and_values(obs)?;
            let log_std = header.env.continuous.then(|| Reader::new(&bytes).and_then(|r| r.f32("actor.log_std", &[CONT_ACTION_DIM])));
            let log_std = log_std.transpose().map_err(AgentError::from)?;
            let actions = obs.iter().map(|o| agents::Agent::act(&mut ppo, o, true).map(action)).collect::<Result<_, _>>()?;
            let kind = if header.env.continuous { "means" } else { "logits" };
            Ok(Outputs { kind, head, values: Some(values), log_std, actions })
        }
        agents::AgentKind::Dqn => {
            let config = config_from_json(&DqnConfig::default(), &header.config_json)?;
            let mut dqn = agents::Dqn::new(config, header.env.clone(), 0)?;
            agents::Agent::load(&mut dqn, &bytes)?;
            let head = agents::dqn::q_values_batch(&dqn, obs)?;
            let actions = obs.iter().map(|o| agents::Agent::act(&mut dqn, o, true).map(action)).collect::<Result<_, _>>()?;
            Ok(Outputs { kind: "q_values", head, values: None, log_std: None, actions })
        }
        _ => Err(Sb3Error::Unsupported(format!("`{}` is not a PPO or DQN checkpoint", header.agent))),
    }
}
