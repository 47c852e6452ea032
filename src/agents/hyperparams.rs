//! One declaration per hyperparameter: [`hyperparameters!`] turns a list of fields, each with its
//! type, default, one-line doc, bounds and (where it has one) search range, into the agent's
//! config struct, its `Default`, its bound checks and the table the registry shows
//! ([`Hyperparameters::PARAMS`]). Only the checks that relate two fields are written by hand.
//!
//! The bounds are data ([`Param`]): the form shows them as input hints, the search stays inside
//! them, and validation refuses what lies outside them with the messages of [`super::check`].

use serde::Serialize;
use serde::de::DeserializeOwned;

use super::{AgentError, ConfigError};
use crate::nn::Activation;

/// The value type of a hyperparameter, as a form shows it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ParamType {
    Int,
    Float,
    Bool,
    /// Layer widths, e.g. `[64, 64]`.
    Layers,
    /// A number, or `null` for "off".
    OptionalFloat,
    /// One of `choices`.
    Choice,
}

/// One hyperparameter: a name (dotted inside nested configs), a one-line doc, its type and bounds.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Param {
    /// Exported as `ParamView::name` (the registry's), with its prefix inside nested configs.
    #[serde(skip)]
    pub name: &'static str,
    pub doc: &'static str,
    #[serde(rename = "type")]
    pub ty: ParamType,
    /// Smallest accepted value (`min_exclusive`: values must be above it).
    pub min: Option<f64>,
    pub min_exclusive: bool,
    /// Largest accepted value, inclusive.
    pub max: Option<f64>,
    /// The accepted values of a `Choice`.
    pub choices: &'static [&'static str],
    /// Where a hyperparameter search looks by default (`None`: not searched unless asked).
    pub search: Option<SearchRange>,
}

/// A default search range: how `crate::study` builds the search space of an agent.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SearchRange {
    /// A real in `low..=high`, uniform in the logarithm when `log` (learning rates).
    Float { low: f64, high: f64, log: bool },
    /// An integer in `low..=high`.
    Int { low: i64, high: i64, log: bool },
    /// One of these values, each written as JSON (`"64"`, `"[256, 256]"`); an empty list means
    /// every value of the type: a `Choice`'s choices, or both booleans.
    Values { values: &'static [&'static str] },
}

/// The widest hidden layer a config accepts (larger would not fit a browser tab's budget).
pub const MAX_LAYER: f64 = 4096.0;

impl Param {
    /// A hyperparameter without bounds or search range.
    pub const fn new(name: &'static str, ty: ParamType, doc: &'static str, choices: &'static [&'static str]) -> Self {
        Param { name, doc, ty, min: None, min_exclusive: false, max: None, choices, search: None }
    }
    /// At least `v`.
    pub const fn from(self, v: f64) -> Self {
        Param { min: Some(v), min_exclusive: false, ..self }
    }
    /// Above `v`.
    pub const fn above(self, v: f64) -> Self {
        Param { min: Some(v), min_exclusive: true, ..self }
    }
    /// At most `v`.
    pub const fn to(self, v: f64) -> Self {
        Param { max: Some(v), ..self }
    }
    /// Layer widths from 1 to [`MAX_LAYER`].
    pub const fn layers(self) -> Self {
        self.from(1.0).to(MAX_LAYER)
    }
    /// Searched uniformly in `low..=high`.
    pub const fn tune(self, low: f64, high: f64) -> Self {
        Param { search: Some(SearchRange::Float { low, high, log: false }), ..self }
    }
    /// Searched log-uniformly in `low..=high`.
    pub const fn tune_log(self, low: f64, high: f64) -> Self {
        Param { search: Some(SearchRange::Float { low, high, log: true }), ..self }
    }
    /// Searched over the integers `low..=high`.
    pub const fn tune_int(self, low: i64, high: i64) -> Self {
        Param { search: Some(SearchRange::Int { low, high, log: false }), ..self }
    }
    /// Searched among `values` (JSON texts; `&[]`: every choice, or both booleans).
    pub const fn tune_among(self, values: &'static [&'static str]) -> Self {
        Param { search: Some(SearchRange::Values { values }), ..self }
    }
}

/// A config struct made by [`hyperparameters!`]: the registry parses, checks and shows it.
pub trait Hyperparameters: Serialize + DeserializeOwned + Default {
    /// Its own hyperparameters, in declaration order (nested configs are in [`Self::NESTED`]).
    const PARAMS: &'static [Param];
    /// Nested configs by field name (GAIL's `ppo`), whose hyperparameters show as `ppo.<name>`.
    const NESTED: &'static [(&'static str, &'static [Param])];
    /// The dotted name of the run's budget in env steps (`None`: the run counts updates).
    const BUDGET: Option<&'static str>;
    /// Every bound, then the checks that relate fields.
    fn check(&self) -> Result<(), ConfigError>;
}

/// A field type a config can hold: how a form shows it and how its bounds are checked.
pub trait Hyperparameter {
    const TYPE: ParamType;
    /// The accepted values of a `Choice`, as JSON writes them.
    const CHOICES: &'static [&'static str] = &[];
    /// Whether the value lies within the bounds of `param`; the message says which bound it broke.
    fn in_bounds(&self, _agent: &'static str, _field: &'static str, _param: &Param) -> Result<(), ConfigError> {
        Ok(())
    }
}

fn refuse(agent: &'static str, field: &'static str, reason: String) -> Result<(), ConfigError> {
    Err(ConfigError { agent, field, reason })
}

fn int_in_bounds(v: i128, agent: &'static str, field: &'static str, param: &Param) -> Result<(), ConfigError> {
    if let Some(min) = param.min {
        let min = min as i128;
        if param.min_exclusive && v <= min {
            return refuse(agent, field, format!("must be > {min}, got {v}"));
        }
        if v < min {
            return refuse(agent, field, format!("must be at least {min}, got {v}"));
        }
    }
    match param.max {
        Some(max) if v > max as i128 => refuse(agent, field, format!("at most {}, got {v}", max as i128)),
        _ => Ok(()),
    }
}

macro_rules! int_hyperparameter {
    ($($t:ty),*) => {$(
        impl Hyperparameter for $t {
            const TYPE: ParamType = ParamType::Int;
            fn in_bounds(&self, agent: &'static str, field: &'static str, param: &Param) -> Result<(), ConfigError> {
                int_in_bounds(*self as i128, agent, field, param)
            }
        }
    )*};
}
int_hyperparameter!(u64, usize, i64);

impl Hyperparameter for f64 {
    const TYPE: ParamType = ParamType::Float;
    fn in_bounds(&self, agent: &'static str, field: &'static str, param: &Param) -> Result<(), ConfigError> {
        let v = *self;
        let above = |lo: f64| if param.min_exclusive { v > lo } else { v >= lo };
        match (param.min, param.max) {
            (Some(lo), Some(hi)) if !(v.is_finite() && above(lo) && v <= hi) => {
                let open = if param.min_exclusive { '(' } else { '[' };
                refuse(agent, field, format!("must be in {open}{lo}, {hi}], got {v}"))
            }
            (Some(_), None) if param.min_exclusive && !v.is_finite() => refuse(agent, field, format!("must be a finite number, got {v}")),
            (Some(lo), None) if param.min_exclusive && !above(lo) => refuse(agent, field, format!("must be > {lo}, got {v}")),
            (Some(lo), None) if !(v.is_finite() && above(lo)) => refuse(agent, field, format!("must be a finite number >= {lo}, got {v}")),
            (None, Some(hi)) if !(v.is_finite() && v <= hi) => refuse(agent, field, format!("must be a finite number <= {hi}, got {v}")),
            (None, None) if !v.is_finite() => refuse(agent, field, format!("must be a finite number, got {v}")),
            _ => Ok(()),
        }
    }
}

impl Hyperparameter for Option<f64> {
    const TYPE: ParamType = ParamType::OptionalFloat;
    fn in_bounds(&self, agent: &'static str, field: &'static str, param: &Param) -> Result<(), ConfigError> {
        self.as_ref().map_or(Ok(()), |v| v.in_bounds(agent, field, param))
    }
}

impl Hyperparameter for bool {
    const TYPE: ParamType = ParamType::Bool;
}

impl Hyperparameter for Vec<usize> {
    const TYPE: ParamType = ParamType::Layers;
    fn in_bounds(&self, agent: &'static str, field: &'static str, param: &Param) -> Result<(), ConfigError> {
        let (lo, hi) = (param.min.unwrap_or(1.0) as usize, param.max.unwrap_or(MAX_LAYER) as usize);
        match self.iter().find(|&&s| s < lo || s > hi) {
            Some(bad) => refuse(agent, field, format!("layer sizes must be in {lo}..={hi}, got {bad}")),
            None => Ok(()),
        }
    }
}

/// Layer widths that may be absent (`None`: as another field says).
impl Hyperparameter for Option<Vec<usize>> {
    const TYPE: ParamType = ParamType::Layers;
    fn in_bounds(&self, agent: &'static str, field: &'static str, param: &Param) -> Result<(), ConfigError> {
        self.as_ref().map_or(Ok(()), |v| v.in_bounds(agent, field, param))
    }
}

impl Hyperparameter for Activation {
    const TYPE: ParamType = ParamType::Choice;
    const CHOICES: &'static [&'static str] = &["relu", "tanh"];
}

/// One field of a declaration, as [`hyperparameters!`] lists them before the tables are cut out.
#[derive(Clone, Copy)]
pub enum Declared {
    /// A hyperparameter, and whether the registry's table lists it (forms show it).
    Param(Param, bool),
    /// A nested config: its field name and its hyperparameters.
    Nested(&'static str, &'static [Param]),
}

/// How many of `fields` the table lists.
pub const fn listed_count(fields: &[Declared]) -> usize {
    let (mut i, mut n) = (0, 0);
    while i < fields.len() {
        if let Declared::Param(_, true) = fields[i] {
            n += 1;
        }
        i += 1;
    }
    n
}

/// The listed hyperparameters of `fields`, in order (`N`: their [`listed_count`]).
pub const fn listed<const N: usize>(fields: &[Declared]) -> [Param; N] {
    let mut out = [Param::new("", ParamType::Bool, "", &[]); N];
    let (mut i, mut n) = (0, 0);
    while i < fields.len() {
        if let Declared::Param(param, true) = fields[i] {
            out[n] = param;
            n += 1;
        }
        i += 1;
    }
    out
}

/// How many of `fields` are nested configs.
pub const fn nested_count(fields: &[Declared]) -> usize {
    let (mut i, mut n) = (0, 0);
    while i < fields.len() {
        if let Declared::Nested(..) = fields[i] {
            n += 1;
        }
        i += 1;
    }
    n
}

/// The nested configs of `fields`, in order (`N`: their [`nested_count`]).
pub const fn nested<const N: usize>(fields: &[Declared]) -> [(&'static str, &'static [Param]); N] {
    let mut out: [(&'static str, &'static [Param]); N] = [("", &[]); N];
    let (mut i, mut n) = (0, 0);
    while i < fields.len() {
        if let Declared::Nested(name, params) = fields[i] {
            out[n] = (name, params);
            n += 1;
        }
        i += 1;
    }
    out
}

/// Declares an agent's config: one line per hyperparameter.
///
/// ```
/// use lunar_lab::agents::ConfigError;
/// use lunar_lab::agents::hyperparams::{Hyperparameters, ParamType};
///
/// lunar_lab::hyperparameters! {
///     /// A made-up agent's settings.
///     pub struct ToyConfig(agent = "toy", budget = "total_steps", relations = ToyConfig::relations) {
///         total_steps: u64 = 1000, "length of the run, in env steps" .from(1.0);
///         learning_rate: f64 = 1e-3, "size of each gradient step" .above(0.0).tune_log(1e-5, 1e-2);
///         /// Longer notes go here, as rustdoc.
///         batch_size: usize = 64, "steps per gradient step" .from(1.0).to(4096.0);
///         warm_up: u64 = 0, "steps before learning starts" .from(0.0), unlisted;
///     }
/// }
///
/// impl ToyConfig {
///     fn relations(&self) -> Result<(), ConfigError> {
///         lunar_lab::agents::check::that("toy", "batch_size", self.batch_size as u64 <= self.total_steps, || "larger than the run".into())
///     }
/// }
///
/// let names: Vec<&str> = ToyConfig::PARAMS.iter().map(|p| p.name).collect();
/// assert_eq!(names, ["total_steps", "learning_rate", "batch_size"], "`unlisted` keeps a field off the table");
/// assert_eq!(ToyConfig::PARAMS[1].ty, ParamType::Float);
/// assert_eq!(ToyConfig::default().batch_size, 64);
/// let e = ToyConfig { learning_rate: 0.0, ..ToyConfig::default() }.validate().unwrap_err();
/// assert_eq!(e.to_string(), "invalid toy hyperparameter `learning_rate`: must be > 0, got 0");
/// assert!(ToyConfig { batch_size: 5000, ..ToyConfig::default() }.validate().is_err());
/// ```
///
/// A field is `name: type = default, "one-line doc"` followed by its bounds and search range as
/// calls on [`Param`] (`.from(1.0)`, `.above(0.0)`, `.to(1.0)`, `.layers()`, `.tune_log(lo, hi)`,
/// ...), then optional flags after commas:
/// - `unlisted`: checked, but not in the table (forms and searches do not see it);
/// - `then = Self::f`: after the field's bounds, `f(&self)` checks a rule that relates it to
///   other fields (checks that need more than the field run in their field's place, so the
///   first error named is the first field's);
/// - `by_hand = Self::f`: the bounds are shown, but `f(&self)` checks the field instead (a rule
///   that is no plain range, or one that depends on another field);
/// - `nested`: a nested config (its type implements [`Hyperparameters`]), checked in its place by its
///   own rules and shown under `<name>.`; it takes no bounds.
///
/// Attributes before a field (rustdoc, serde's) are kept on it. The struct is
/// `#[serde(default, deny_unknown_fields)]`: a missing field takes its default (old files keep
/// loading) and an unknown one is an error (a typo must not pass silently). Its type's
/// [`Hyperparameter`] impl gives the form's type and a `Choice`'s choices.
#[macro_export]
macro_rules! hyperparameters {
    (
        $(#[$meta:meta])*
        pub struct $name:ident(agent = $agent:expr $(, budget = $budget:literal)? $(, relations = $relations:path)? $(,)?) {
            $(
                $(#[$field_meta:meta])*
                $field:ident : $ty:ty = $default:expr, $doc:literal $(. $method:ident ( $($arg:expr),* ))* $(, $flag:ident $(= $check:path)?)* ;
            )*
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Debug, PartialEq, ::serde::Serialize, ::serde::Deserialize)]
        #[serde(default, deny_unknown_fields)]
        pub struct $name {
            $(
                #[doc = $doc]
                #[doc = ""]
                $(#[$field_meta])*
                pub $field: $ty,
            )*
        }

        impl ::core::default::Default for $name {
            fn default() -> Self {
                Self { $($field: $default),* }
            }
        }

        impl $name {
            /// Every field as declared, for the tables.
            const DECLARED: &'static [$crate::agents::hyperparams::Declared] = &[
                $($crate::__hyperparameter!(@row [$($flag $(= $check)? ;)*] $field, $ty, $doc $(. $method ( $($arg),* ))*)),*
            ];

            /// Checks each field in declaration order (its bounds, then the rules attached to
            /// it), then the `relations`.
            pub fn validate(&self) -> ::core::result::Result<(), $crate::agents::ConfigError> {
                $(
                    $crate::__hyperparameter!(@bounds [$($flag $(= $check)? ;)*] $agent, self.$field, $field, $ty, $doc $(. $method ( $($arg),* ))*);
                    $crate::__hyperparameter!(@rules [$($flag $(= $check)? ;)*] self);
                )*
                $($relations(self)?;)?
                Ok(())
            }
        }

        impl $crate::agents::hyperparams::Hyperparameters for $name {
            const PARAMS: &'static [$crate::agents::hyperparams::Param] =
                &$crate::agents::hyperparams::listed::<{ $crate::agents::hyperparams::listed_count(<$name>::DECLARED) }>(<$name>::DECLARED);
            const NESTED: &'static [(&'static str, &'static [$crate::agents::hyperparams::Param])] =
                &$crate::agents::hyperparams::nested::<{ $crate::agents::hyperparams::nested_count(<$name>::DECLARED) }>(<$name>::DECLARED);
            const BUDGET: ::core::option::Option<&'static str> = $crate::__hyperparameter!(@budget $($budget)?);
            fn check(&self) -> ::core::result::Result<(), $crate::agents::ConfigError> {
                self.validate()
            }
        }
    };
}

/// The per-field pieces of [`hyperparameters!`].
#[doc(hidden)]
#[macro_export]
macro_rules! __hyperparameter {
    (@budget) => { None };
    (@budget $budget:literal) => { Some($budget) };

    (@param $field:ident, $ty:ty, $doc:literal $($chain:tt)*) => {
        $crate::agents::hyperparams::Param::new(
            stringify!($field),
            <$ty as $crate::agents::hyperparams::Hyperparameter>::TYPE,
            $doc,
            <$ty as $crate::agents::hyperparams::Hyperparameter>::CHOICES,
        ) $($chain)*
    };

    (@row [nested ;] $field:ident, $ty:ty, $doc:literal) => {
        $crate::agents::hyperparams::Declared::Nested(stringify!($field), <$ty as $crate::agents::hyperparams::Hyperparameters>::PARAMS)
    };
    (@row [$($flags:tt)*] $field:ident, $ty:ty, $doc:literal $($chain:tt)*) => {
        $crate::agents::hyperparams::Declared::Param(
            $crate::__hyperparameter!(@param $field, $ty, $doc $($chain)*),
            $crate::__hyperparameter!(@listed [$($flags)*]),
        )
    };

    (@listed []) => { true };
    (@listed [unlisted ; $($rest:tt)*]) => { false };
    (@listed [by_hand = $check:path ; $($rest:tt)*]) => { $crate::__hyperparameter!(@listed [$($rest)*]) };
    (@listed [then = $check:path ; $($rest:tt)*]) => { $crate::__hyperparameter!(@listed [$($rest)*]) };
    (@listed [$other:ident $($rest:tt)*]) => { compile_error!(concat!("unknown or incomplete hyperparameter flag `", stringify!($other), "`")) };

    (@bounds [nested ;] $agent:expr, $value:expr, $field:ident, $ty:ty, $doc:literal) => {
        <$ty as $crate::agents::hyperparams::Hyperparameters>::check(&$value)?
    };
    (@bounds [by_hand = $check:path ; $($rest:tt)*] $($ignored:tt)*) => {};
    (@bounds [$flag:ident $(= $check:path)? ; $($rest:tt)*] $($args:tt)*) => { $crate::__hyperparameter!(@bounds [$($rest)*] $($args)*) };
    (@bounds [] $agent:expr, $value:expr, $field:ident, $ty:ty, $doc:literal $($chain:tt)*) => {
        $crate::agents::hyperparams::Hyperparameter::in_bounds(
            &$value,
            $agent,
            stringify!($field),
            &$crate::__hyperparameter!(@param $field, $ty, $doc $($chain)*),
        )?
    };

    (@rules [] $this:expr) => {};
    (@rules [by_hand = $check:path ; $($rest:tt)*] $this:expr) => {
        $check($this)?;
        $crate::__hyperparameter!(@rules [$($rest)*] $this)
    };
    (@rules [then = $check:path ; $($rest:tt)*] $this:expr) => {
        $check($this)?;
        $crate::__hyperparameter!(@rules [$($rest)*] $this)
    };
    (@rules [$flag:ident ; $($rest:tt)*] $this:expr) => { $crate::__hyperparameter!(@rules [$($rest)*] $this) };
}

pub use crate::hyperparameters;

/// A config struct as the JSON that `build_agent` accepts back.
pub trait ConfigJson {
    fn to_json(&self) -> String;
    /// Whether `saved` (a config as JSON, perhaps written before some hyperparameter existed:
    /// those count at their defaults) holds these hyperparameters, the run's budget aside (it may
    /// change on resume).
    fn same_but_budget(&self, saved: &str) -> bool;
}

impl<T: Hyperparameters> ConfigJson for T {
    fn to_json(&self) -> String {
        serde_json::to_string(self).expect("config structs serialise to JSON")
    }

    fn same_but_budget(&self, saved: &str) -> bool {
        let without_budget = |json: &str| {
            let mut v = serde_json::to_value(T::default()).ok()?;
            let saved: serde_json::Map<String, serde_json::Value> = serde_json::from_str(json).ok()?;
            v.as_object_mut()?.extend(saved);
            if let Some(path) = T::BUDGET {
                set_path(&mut v, path, 0.into()).ok()?;
            }
            Some(v)
        };
        let saved = without_budget(saved);
        saved.is_some() && saved == without_budget(&self.to_json())
    }
}

/// Sets `value` at a dotted path in a JSON object (nested objects made as needed).
pub fn set_path(config: &mut serde_json::Value, path: &str, value: serde_json::Value) -> Result<(), AgentError> {
    let mut node = config;
    let mut keys = path.split('.').peekable();
    while let Some(key) = keys.next() {
        let object = node.as_object_mut().ok_or_else(|| AgentError::ConfigJson(format!("`{path}` must sit in JSON objects")))?;
        if keys.peek().is_none() {
            object.insert(key.into(), value);
            return Ok(());
        }
        node = object.entry(key).or_insert_with(|| serde_json::json!({}));
    }
    Ok(())
}
