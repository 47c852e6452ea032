//! Demonstrations: the safetensors round trip, every validation error, merge/filter/split, and
//! recording.

use std::borrow::Cow;
use std::collections::HashMap;

use lunar_lab::demos::{
    ActionSpace, Actor, Demonstrations, DemosError, Episode, EpisodeRecorder, Selection, Source, SourceFilter, record,
    record_heuristic,
};
use lunar_lab::env::{Action, Config, LunarLander, Outcome};
use safetensors::{Dtype, SafeTensors, View};
use wasm_bindgen_test::wasm_bindgen_test;

fn obs(v: f32) -> [f32; 8] {
    [v, -v, 0.5 * v, 0.1, 0.0, -0.2, 0.0, 1.0]
}

fn hand_made(source: Source, len: usize, reward: f32, seed: u64) -> Episode {
    Episode::from_source(
        source,
        seed,
        (0..len).map(|t| obs(t as f32 * 0.1)).collect(),
        (0..len).map(|t| Action::Discrete((t % 4) as u8)).collect(),
        vec![reward; len],
        obs(len as f32 * 0.1),
        true,
        false,
        Some(Outcome::Landed),
    )
}

/// Three episodes of different lengths, sources and returns.
fn sample() -> Demonstrations {
    let mut d = Demonstrations::new(ActionSpace::Discrete);
    d.push(hand_made(Source::Heuristic, 5, 1.0, 7)).unwrap();
    d.push(hand_made(Source::Human, 3, -2.0, u64::MAX)).unwrap();
    let mut cut = hand_made(Source::Agent("ppo".into()), 4, 0.25, 42);
    cut.terminated = false;
    cut.truncated = true;
    cut.outcome = Some(Outcome::TimeLimit);
    d.push(cut).unwrap();
    d
}

/// A tensor read back from a file, to be altered and written again.
#[derive(Clone)]
struct Raw {
    dtype: Dtype,
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl View for Raw {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.data)
    }
    fn data_len(&self) -> usize {
        self.data.len()
    }
}

/// Decodes `bytes`, lets `edit` alter tensors and metadata, and serialises the result.
fn rewrite(bytes: &[u8], edit: impl FnOnce(&mut HashMap<String, Raw>, &mut HashMap<String, String>)) -> Vec<u8> {
    let (_, header) = SafeTensors::read_metadata(bytes).unwrap();
    let mut meta = header.metadata().clone().unwrap();
    let file = SafeTensors::deserialize(bytes).unwrap();
    let mut tensors: HashMap<String, Raw> = file
        .tensors()
        .into_iter()
        .map(|(name, v)| (name, Raw { dtype: v.dtype(), shape: v.shape().to_vec(), data: v.data().to_vec() }))
        .collect();
    edit(&mut tensors, &mut meta);
    safetensors::serialize(tensors, Some(meta)).unwrap()
}

fn set_f32(t: &mut Raw, index: usize, v: f32) {
    t.data[index * 4..index * 4 + 4].copy_from_slice(&v.to_le_bytes());
}

fn set_i64(t: &mut Raw, index: usize, v: i64) {
    t.data[index * 8..index * 8 + 8].copy_from_slice(&v.to_le_bytes());
}

fn load_err(bytes: &[u8]) -> DemosError {
    Demonstrations::from_safetensors(bytes).expect_err("the file should be rejected")
}

#[wasm_bindgen_test(unsupported = test)]
fn round_trip_keeps_every_field() {
    let d = sample();
    let bytes = d.to_safetensors().unwrap();
    let back = Demonstrations::from_safetensors(&bytes).unwrap();
    assert_eq!(back, d);
    assert_eq!(back.n_steps(), 12);
    assert_eq!(back.episodes()[1].seed, u64::MAX, "seeds survive beyond 2^53");
    assert_eq!(back.episodes()[2].source, Source::Agent("ppo".into()));
}

#[wasm_bindgen_test(unsupported = test)]
fn file_has_the_documented_tensors_and_metadata() {
    let bytes = sample().to_safetensors().unwrap();
    let file = SafeTensors::deserialize(&bytes).unwrap();
    let expect = [
        ("obs", Dtype::F32, vec![12, 8]),
        ("action", Dtype::I64, vec![12]),
        ("reward", Dtype::F32, vec![12]),
        ("terminated", Dtype::U8, vec![12]),
        ("truncated", Dtype::U8, vec![12]),
        ("episode_start", Dtype::I64, vec![3]),
        ("episode_length", Dtype::I64, vec![3]),
        ("episode_seed", Dtype::U64, vec![3]),
        ("episode_return", Dtype::F32, vec![3]),
        ("final_obs", Dtype::F32, vec![3, 8]),
        ("actor", Dtype::U8, vec![12]),
        ("intervention", Dtype::U8, vec![12]),
        ("policy_action", Dtype::I64, vec![12]),
        ("has_policy_action", Dtype::U8, vec![12]),
    ];
    assert_eq!(file.names().len(), expect.len());
    for (name, dtype, shape) in expect {
        let t = file.tensor(name).unwrap();
        assert_eq!((t.dtype(), t.shape().to_vec()), (dtype, shape), "{name}");
    }
    let starts: Vec<i64> =
        file.tensor("episode_start").unwrap().data().chunks(8).map(|b| i64::from_le_bytes(b.try_into().unwrap())).collect();
    assert_eq!(starts, [0, 5, 8]);
    let term = file.tensor("terminated").unwrap().data().to_vec();
    let trunc = file.tensor("truncated").unwrap().data().to_vec();
    assert_eq!(term, [0, 0, 0, 0, 1, 0, 0, 1, 0, 0, 0, 0]);
    assert_eq!(trunc, [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1]);
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let meta = header.metadata().clone().unwrap();
    assert_eq!(meta["format"], "lunar-lab-demos");
    assert_eq!(meta["version"], "3");
    assert_eq!(meta["action_space"], "discrete");
    // Actors from the sources: heuristic -> expert (0), human -> human (1), agent:ppo -> policy (2).
    assert_eq!(file.tensor("actor").unwrap().data().to_vec(), [0, 0, 0, 0, 0, 1, 1, 1, 2, 2, 2, 2]);
    let episodes: serde_json::Value = serde_json::from_str(&meta["episodes"]).unwrap();
    assert_eq!(episodes[2]["source"], "agent:ppo");
    assert_eq!(episodes[0]["outcome"], "Landed");
    assert_eq!((episodes[0]["speed"].as_f64(), episodes[0]["included"].as_bool()), (Some(1.0), Some(true)));
}

#[wasm_bindgen_test(unsupported = test)]
fn continuous_and_empty_datasets_round_trip() {
    let mut d = Demonstrations::new(ActionSpace::Continuous);
    let empty = d.to_safetensors().unwrap();
    assert_eq!(Demonstrations::from_safetensors(&empty).unwrap(), d);
    let mut ep = hand_made(Source::Heuristic, 3, 0.5, 1);
    ep.actions = vec![Action::Continuous([1.0, -1.0]), Action::Continuous([0.0, 0.3]), Action::Continuous([-0.7, 0.9])];
    d.push(ep).unwrap();
    let bytes = d.to_safetensors().unwrap();
    let file = SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(file.tensor("action").unwrap().shape(), [3, 2]);
    assert_eq!(Demonstrations::from_safetensors(&bytes).unwrap(), d);
}

#[wasm_bindgen_test(unsupported = test)]
fn unreadable_bytes_are_malformed() {
    let bytes = sample().to_safetensors().unwrap();
    assert!(matches!(load_err(b"not a file"), DemosError::Malformed(_)));
    assert!(matches!(load_err(&bytes[..bytes.len() - 3]), DemosError::Malformed(_)));
    assert!(matches!(load_err(&[]), DemosError::Malformed(_)));
}

#[wasm_bindgen_test(unsupported = test)]
fn bad_metadata_is_named() {
    let bytes = sample().to_safetensors().unwrap();
    let cases: [(&str, Box<dyn Fn(&mut HashMap<String, String>)>); 6] = [
        ("format", Box::new(|m| drop(m.remove("format")))),
        ("format", Box::new(|m| drop(m.insert("format".into(), "weights".into())))),
        ("version", Box::new(|m| drop(m.insert("version".into(), "9".into())))),
        ("action_space", Box::new(|m| drop(m.insert("action_space".into(), "both".into())))),
        ("episodes", Box::new(|m| drop(m.insert("episodes".into(), "[{\"source\": \"robot\"}]".into())))),
        ("episodes", Box::new(|m| drop(m.insert("episodes".into(), "[]".into())))),
    ];
    for (field, edit) in cases {
        let err = load_err(&rewrite(&bytes, |_, m| edit(m)));
        assert!(matches!(err, DemosError::BadMetadata { .. }), "{field}: {err}");
        assert_eq!(err.field(), Some(field), "{err}");
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn every_missing_tensor_is_named() {
    let bytes = sample().to_safetensors().unwrap();
    for name in [
        "obs", "action", "reward", "terminated", "truncated", "episode_start", "episode_length",
        "episode_seed", "episode_return", "final_obs", "actor", "intervention", "policy_action", "has_policy_action",
    ] {
        let err = load_err(&rewrite(&bytes, |t, _| drop(t.remove(name))));
        assert!(matches!(err, DemosError::MissingTensor(n) if n == name), "{name}: {err}");
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn wrong_dtypes_and_shapes_are_named() {
    let bytes = sample().to_safetensors().unwrap();
    // A continuous-style action tensor in a discrete dataset.
    let err = load_err(&rewrite(&bytes, |t, _| {
        t.insert("action".into(), Raw { dtype: Dtype::F32, shape: vec![12, 2], data: vec![0; 96] });
    }));
    assert!(matches!(err, DemosError::WrongDtype { name: "action", .. }), "{err}");
    let err = load_err(&rewrite(&bytes, |t, _| t.get_mut("episode_seed").unwrap().dtype = Dtype::I64));
    assert!(matches!(err, DemosError::WrongDtype { name: "episode_seed", .. }), "{err}");
    // obs reshaped to 7 columns (same bytes would not divide, so drop a row's worth too).
    let err = load_err(&rewrite(&bytes, |t, _| {
        let o = t.get_mut("obs").unwrap();
        o.shape = vec![12, 7];
        o.data.truncate(12 * 7 * 4);
    }));
    assert!(matches!(err, DemosError::WrongShape { name: "obs", .. }), "{err}");
    let err = load_err(&rewrite(&bytes, |t, _| {
        let r = t.get_mut("reward").unwrap();
        r.shape = vec![11];
        r.data.truncate(44);
    }));
    assert!(matches!(err, DemosError::WrongShape { name: "reward", .. }), "{err}");
    let err = load_err(&rewrite(&bytes, |t, _| {
        let r = t.get_mut("terminated").unwrap();
        r.shape = vec![6, 2];
    }));
    assert!(matches!(err, DemosError::WrongShape { name: "terminated", .. }), "{err}");
    let err = load_err(&rewrite(&bytes, |t, _| {
        let f = t.get_mut("final_obs").unwrap();
        f.shape = vec![2, 8];
        f.data.truncate(64);
    }));
    assert!(matches!(err, DemosError::WrongShape { name: "final_obs", .. }), "{err}");
}

#[wasm_bindgen_test(unsupported = test)]
fn non_finite_values_are_named_with_their_row() {
    let bytes = sample().to_safetensors().unwrap();
    let err = load_err(&rewrite(&bytes, |t, _| set_f32(t.get_mut("obs").unwrap(), 6 * 8 + 3, f32::NAN)));
    assert!(matches!(err, DemosError::NonFinite { field: "obs", row: 6 }), "{err}");
    let err = load_err(&rewrite(&bytes, |t, _| set_f32(t.get_mut("reward").unwrap(), 9, f32::INFINITY)));
    assert!(matches!(err, DemosError::NonFinite { field: "reward", row: 9 }), "{err}");
    let err = load_err(&rewrite(&bytes, |t, _| set_f32(t.get_mut("final_obs").unwrap(), 8 + 1, f32::NEG_INFINITY)));
    assert!(matches!(err, DemosError::NonFinite { field: "final_obs", row: 1 }), "{err}");
    let err = load_err(&rewrite(&bytes, |t, _| set_f32(t.get_mut("episode_return").unwrap(), 2, f32::NAN)));
    assert!(matches!(err, DemosError::NonFinite { field: "episode_return", row: 2 }), "{err}");
}

#[wasm_bindgen_test(unsupported = test)]
fn actions_out_of_range_are_rejected() {
    let bytes = sample().to_safetensors().unwrap();
    for bad in [4, -1, 255] {
        let err = load_err(&rewrite(&bytes, |t, _| set_i64(t.get_mut("action").unwrap(), 10, bad)));
        assert!(matches!(err, DemosError::ActionOutOfRange { row: 10, .. }), "{err}");
    }
    let mut d = Demonstrations::new(ActionSpace::Continuous);
    let mut ep = hand_made(Source::Heuristic, 2, 0.0, 0);
    ep.actions = vec![Action::Continuous([0.0, 0.0]); 2];
    d.push(ep).unwrap();
    let bytes = d.to_safetensors().unwrap();
    let err = load_err(&rewrite(&bytes, |t, _| set_f32(t.get_mut("action").unwrap(), 3, 1.5)));
    assert!(matches!(err, DemosError::ActionOutOfRange { row: 1, .. }), "{err}");
    let err = load_err(&rewrite(&bytes, |t, _| set_f32(t.get_mut("action").unwrap(), 0, f32::NAN)));
    assert!(matches!(err, DemosError::NonFinite { field: "action", row: 0 }), "{err}");
}

#[wasm_bindgen_test(unsupported = test)]
fn inconsistent_episode_boundaries_are_rejected() {
    let bytes = sample().to_safetensors().unwrap();
    let err = load_err(&rewrite(&bytes, |t, _| set_i64(t.get_mut("episode_start").unwrap(), 1, 4)));
    assert!(matches!(err, DemosError::BadEpisodeIndex { field: "episode_start", .. }), "{err}");
    let err = load_err(&rewrite(&bytes, |t, _| set_i64(t.get_mut("episode_length").unwrap(), 2, 3)));
    assert!(matches!(err, DemosError::BadEpisodeIndex { field: "episode_length", .. }), "{err}");
    let err = load_err(&rewrite(&bytes, |t, _| set_i64(t.get_mut("episode_length").unwrap(), 2, 9)));
    assert!(matches!(err, DemosError::BadEpisodeIndex { field: "episode_length", .. }), "{err}");
    let err = load_err(&rewrite(&bytes, |t, _| {
        set_i64(t.get_mut("episode_length").unwrap(), 1, 0);
        set_i64(t.get_mut("episode_start").unwrap(), 2, 5);
    }));
    assert!(matches!(err, DemosError::BadEpisodeIndex { field: "episode_length", .. }), "{err}");
}

#[wasm_bindgen_test(unsupported = test)]
fn end_flags_must_sit_on_the_last_step() {
    let bytes = sample().to_safetensors().unwrap();
    let err = load_err(&rewrite(&bytes, |t, _| t.get_mut("terminated").unwrap().data[2] = 1));
    assert!(matches!(err, DemosError::FlagMidEpisode { field: "terminated", row: 2 }), "{err}");
    let err = load_err(&rewrite(&bytes, |t, _| t.get_mut("truncated").unwrap().data[9] = 1));
    assert!(matches!(err, DemosError::FlagMidEpisode { field: "truncated", row: 9 }), "{err}");
    let err = load_err(&rewrite(&bytes, |t, _| t.get_mut("truncated").unwrap().data[4] = 1));
    assert!(matches!(err, DemosError::BothEndFlags { episode: 0, .. }), "{err}");
    let err = load_err(&rewrite(&bytes, |t, _| t.get_mut("terminated").unwrap().data[0] = 2));
    assert_eq!(err.field(), Some("terminated"), "{err}");
}

#[wasm_bindgen_test(unsupported = test)]
fn stored_return_must_match_the_rewards() {
    let bytes = sample().to_safetensors().unwrap();
    let err = load_err(&rewrite(&bytes, |t, _| set_f32(t.get_mut("episode_return").unwrap(), 1, 100.0)));
    assert!(matches!(err, DemosError::ReturnMismatch { episode: 1, .. }), "{err}");
}

#[wasm_bindgen_test(unsupported = test)]
fn a_bad_file_never_replaces_the_current_dataset() {
    let mut current = sample();
    let before = current.clone();
    let good = current.to_safetensors().unwrap();
    let bad = rewrite(&good, |t, _| set_f32(t.get_mut("obs").unwrap(), 0, f32::NAN));
    assert!(current.replace_from_safetensors(&bad).is_err());
    assert!(current.replace_from_safetensors(b"garbage").is_err());
    assert_eq!(current, before);
    let mut other = Demonstrations::new(ActionSpace::Discrete);
    other.replace_from_safetensors(&good).unwrap();
    assert_eq!(other, before);
}

#[wasm_bindgen_test(unsupported = test)]
fn push_validates_like_loading() {
    let mut d = Demonstrations::new(ActionSpace::Discrete);
    let mut ep = hand_made(Source::Human, 3, 0.0, 0);
    ep.actions[1] = Action::Continuous([0.0, 0.0]);
    assert!(matches!(d.push(ep), Err(DemosError::WrongActionKind { row: 1, .. })));
    let mut ep = hand_made(Source::Human, 3, 0.0, 0);
    ep.rewards.pop();
    assert!(matches!(d.push(ep), Err(DemosError::LengthMismatch { field: "reward", .. })));
    assert!(matches!(d.push(hand_made(Source::Human, 0, 0.0, 0)), Err(DemosError::EmptyEpisode(0))));
    let mut ep = hand_made(Source::Human, 3, 0.0, 0);
    ep.obs[2][5] = f32::NAN;
    assert!(matches!(d.push(ep), Err(DemosError::NonFinite { field: "obs", row: 2 })));
    assert!(d.is_empty(), "rejected episodes are not added");
}

#[wasm_bindgen_test(unsupported = test)]
fn merge_filter_and_split() {
    let mut d = sample();
    let mut more = Demonstrations::new(ActionSpace::Discrete);
    more.push(hand_made(Source::Heuristic, 2, 10.0, 99)).unwrap();
    d.merge(more).unwrap();
    assert_eq!(d.len(), 4);
    assert!(matches!(
        d.merge(Demonstrations::new(ActionSpace::Continuous)),
        Err(DemosError::ActionSpaceMismatch(..))
    ));
    assert_eq!(d.len(), 4, "a failed merge changes nothing");

    let good = d.filter_by_return(1.0);
    let seeds: Vec<u64> = good.episodes().iter().map(|e| e.seed).collect();
    assert_eq!(seeds, [7, 42, 99], "returns 5, 1, 20 kept; -6 dropped");

    for _ in 0..3 {
        d.merge(sample()).unwrap();
    }
    let (train, val) = d.split(0.25, 3).unwrap();
    assert_eq!((train.len(), val.len()), (10, 3));
    let mut all: Vec<Episode> = train.episodes().iter().chain(val.episodes()).cloned().collect();
    let key = |e: &Episode| (e.id, e.seed, e.obs.len(), e.source.to_string());
    all.sort_by_key(key);
    let mut expected = d.episodes().to_vec();
    expected.sort_by_key(key);
    assert_eq!(all, expected, "the split is a partition of the episodes");
    assert_eq!(d.split(0.25, 3).unwrap(), (train.clone(), val.clone()), "deterministic for a seed");
    assert_ne!(d.split(0.25, 4).unwrap().1, val, "another seed, another split");
    for bad in [1.0, -0.1, f32::NAN] {
        assert!(matches!(d.split(bad, 0), Err(DemosError::BadFraction(_))));
    }
    assert_eq!(d.split(0.0, 0).unwrap().1.len(), 0);
}

#[wasm_bindgen_test(unsupported = test)]
fn recording_the_heuristic_matches_a_manual_rollout() {
    let config = Config::default();
    let demos = record_heuristic(&config, &[3, 4]).unwrap();
    assert_eq!(demos.len(), 2);
    let ep = &demos.episodes()[0];
    assert_eq!((ep.source.clone(), ep.seed), (Source::Heuristic, 3));
    assert!(ep.terminated || ep.truncated);

    let mut env = LunarLander::new(config).unwrap();
    let mut o = env.reset(3);
    let mut total = 0.0f64;
    for t in 0..ep.len() {
        assert_eq!(ep.obs[t], o, "step {t}");
        let a = lunar_lab::env::heuristic(&o, false);
        assert_eq!(ep.actions[t], a);
        let s = env.step(a);
        assert_eq!(ep.rewards[t], s.reward);
        total += s.reward as f64;
        o = s.obs;
    }
    assert_eq!(ep.final_obs, o);
    assert!((ep.ret() as f64 - total).abs() < 1e-3);
    let back = Demonstrations::from_safetensors(&demos.to_safetensors().unwrap()).unwrap();
    assert_eq!(back, demos);
}

#[wasm_bindgen_test(unsupported = test)]
fn recorder_marks_stopped_flights_truncated_and_refuses_steps_after_the_end() {
    let config = Config { continuous: true, ..Config::default() };
    let mut env = LunarLander::new(config.clone()).unwrap();
    let mut rec = EpisodeRecorder::new(Source::Human, 5, env.reset(5));
    for _ in 0..10 {
        let s = env.step(Action::Continuous([3.0, -0.2]));
        rec.record(Action::Continuous([3.0, -0.2]), &s).unwrap();
    }
    let ep = rec.finish().unwrap();
    assert!(ep.truncated && !ep.terminated, "a flight stopped by the user is truncated");
    assert_eq!(ep.actions[0], Action::Continuous([1.0, -0.2]), "stored as the env applied it");

    // Free fall ends in a crash long before the time limit.
    let demos = record(&config, &[1], Source::Agent("free-fall".into()), |_| Action::Continuous([-1.0, 0.0])).unwrap();
    let ep = &demos.episodes()[0];
    assert!(ep.terminated && ep.len() < 1000);
    let mut rec = EpisodeRecorder::new(Source::Human, 1, env.reset(1));
    let mut s = env.step(Action::Continuous([-1.0, 0.0]));
    rec.record(Action::Continuous([-1.0, 0.0]), &s).unwrap();
    while !s.terminated && !s.truncated {
        s = env.step(Action::Continuous([-1.0, 0.0]));
        rec.record(Action::Continuous([-1.0, 0.0]), &s).unwrap();
    }
    assert!(matches!(rec.record(Action::Continuous([0.0, 0.0]), &s), Err(DemosError::EpisodeOver)));
    assert!(matches!(EpisodeRecorder::new(Source::Human, 0, [0.0; 8]).finish(), Err(DemosError::EmptyEpisode(_))));
}

// ---------------------------------------------------------------------------------------------
// Who acted: per-step actors, take-overs, slow motion, inclusion (format version 2)

/// A policy flight of 6 steps where a person took over at steps 2..4, flown at 0.25x.
fn taken_over() -> Episode {
    let mut ep = hand_made(Source::Agent("bc".into()), 6, 0.5, 21);
    for t in 2..4 {
        ep.actors[t] = Actor::Human;
        ep.interventions[t] = true;
        ep.policy_actions[t] = Some(Action::Discrete(3));
    }
    ep.speed = 0.25;
    ep
}

fn with_take_over() -> Demonstrations {
    let mut d = sample();
    d.push(taken_over()).unwrap();
    d.set_included(1, false).unwrap();
    d
}

#[wasm_bindgen_test(unsupported = test)]
fn actors_interventions_policy_actions_speed_and_inclusion_round_trip() {
    let d = with_take_over();
    let bytes = d.to_safetensors().unwrap();
    let back = Demonstrations::from_safetensors(&bytes).unwrap();
    assert_eq!(back, d);
    let ep = &back.episodes()[3];
    assert_eq!(ep.actors, [Actor::Policy, Actor::Policy, Actor::Human, Actor::Human, Actor::Policy, Actor::Policy]);
    assert_eq!(ep.interventions, [false, false, true, true, false, false]);
    assert_eq!(ep.policy_actions[2], Some(Action::Discrete(3)));
    assert_eq!(ep.policy_actions[0], Some(ep.actions[0]), "a policy step's policy action is its own");
    assert_eq!((ep.speed, ep.intervention_segments()), (0.25, 1));
    assert!(!back.episodes()[1].included && back.episodes()[0].included);
    assert_eq!(back.episodes()[0].policy_actions, vec![None; 5], "no policy flew the heuristic's flight");

    // What a Python reader sees: plain U8 / I64 tensors with the documented codes.
    let file = SafeTensors::deserialize(&bytes).unwrap();
    let rows = |name: &str| file.tensor(name).unwrap().data().to_vec();
    assert_eq!(&rows("actor")[12..], [2, 2, 1, 1, 2, 2]);
    assert_eq!(&rows("intervention")[12..], [0, 0, 1, 1, 0, 0]);
    assert_eq!(&rows("has_policy_action")[..5], [0; 5]);
    assert_eq!(rows("has_policy_action")[12..], [1; 6]);
}

#[wasm_bindgen_test(unsupported = test)]
fn learnable_steps_are_the_human_and_expert_steps_of_included_flights() {
    let mut d = with_take_over();
    // Heuristic 5 (expert) + human 3 (excluded) + ppo 4 (policy) + 2 human steps of the take-over.
    assert_eq!(d.learnable_steps(), 5 + 2);
    assert_eq!(d.learnable_pairs().count(), 7);
    let taken: Vec<_> = d.learnable_pairs().skip(5).map(|(o, a)| (*o, *a)).collect();
    let ep = taken_over();
    assert_eq!(taken, [(ep.obs[2], ep.actions[2]), (ep.obs[3], ep.actions[3])]);
    d.set_included(1, true).unwrap();
    assert_eq!(d.learnable_steps(), 10);
    assert!(matches!(d.set_included(9, true), Err(DemosError::NoSuchEpisode(9))));
}

#[wasm_bindgen_test(unsupported = test)]
fn select_keeps_included_flights_that_pass_the_filter() {
    let mut d = with_take_over();
    let mut crash = hand_made(Source::Human, 2, -50.0, 8);
    crash.outcome = Some(Outcome::Crashed);
    d.push(crash).unwrap();
    let seeds = |s: &Selection| d.select(s).episodes().iter().map(|e| e.seed).collect::<Vec<_>>();
    assert_eq!(seeds(&Selection::default()), [7, 42, 21, 8], "the excluded human flight (seed u64::MAX) never passes");
    assert_eq!(seeds(&Selection { landed_only: true, ..Selection::default() }), [7, 21]);
    assert_eq!(seeds(&Selection { source: Some(SourceFilter::Human), ..Selection::default() }), [21, 8], "flown or taken over");
    assert_eq!(seeds(&Selection { source: Some(SourceFilter::Heuristic), ..Selection::default() }), [7]);
    assert_eq!(seeds(&Selection { min_return: Some(1.0), ..Selection::default() }), [7, 42, 21]);
    let json: Selection = serde_json::from_str(r#"{"landed_only": true, "source": null, "min_return": null}"#).unwrap();
    assert_eq!(json, Selection { landed_only: true, ..Selection::default() });
    assert!(serde_json::from_str::<Selection>(r#"{"landed": true}"#).is_err(), "a misspelt filter is an error");
}

/// A version 2 file rewritten as version 1: the per-step tensors and the new metadata dropped.
fn as_version_1(bytes: &[u8]) -> Vec<u8> {
    rewrite(bytes, |t, m| {
        for name in ["actor", "intervention", "policy_action", "has_policy_action"] {
            t.remove(name);
        }
        m.insert("version".into(), "1".into());
        let mut episodes: serde_json::Value = serde_json::from_str(&m["episodes"]).unwrap();
        for e in episodes.as_array_mut().unwrap() {
            let e = e.as_object_mut().unwrap();
            e.remove("speed");
            e.remove("included");
        }
        m.insert("episodes".into(), episodes.to_string());
    })
}

#[wasm_bindgen_test(unsupported = test)]
fn version_1_files_load_with_every_step_taken_as_its_source() {
    let v1 = as_version_1(&sample().to_safetensors().unwrap());
    let d = Demonstrations::from_safetensors(&v1).unwrap();
    assert_eq!(d, sample(), "sources map to actors: human -> human, heuristic -> expert, agent -> policy");
    let actors: Vec<Vec<Actor>> = d.episodes().iter().map(|e| e.actors.clone()).collect();
    assert_eq!(actors, [vec![Actor::Expert; 5], vec![Actor::Human; 3], vec![Actor::Policy; 4]]);
    assert!(d.episodes().iter().all(|e| e.speed == 1.0 && e.included && e.intervention_segments() == 0));

    // The committed fixture was written by the version 1 code.
    let fixture = Demonstrations::from_safetensors(include_bytes!("fixtures/il_expert5.safetensors")).unwrap();
    assert_eq!((fixture.len(), fixture.learnable_steps()), (5, fixture.n_steps()));
    assert!(fixture.episodes().iter().all(|e| e.actors.iter().all(|&a| a == Actor::Expert)));
}

#[wasm_bindgen_test(unsupported = test)]
fn bad_actor_tensors_are_named_and_leave_the_dataset_unchanged() {
    let good = with_take_over().to_safetensors().unwrap();
    let mut current = with_take_over();
    let before = current.clone();
    let bad_files: Vec<(&str, Vec<u8>)> = vec![
        ("actor", rewrite(&good, |t, _| {
            let a = t.get_mut("actor").unwrap();
            a.shape = vec![17];
            a.data.truncate(17);
        })),
        ("actor", rewrite(&good, |t, _| t.get_mut("actor").unwrap().data[4] = 7)),
        ("actor", rewrite(&good, |t, _| t.get_mut("actor").unwrap().dtype = Dtype::I8)),
        ("intervention", rewrite(&good, |t, _| t.get_mut("intervention").unwrap().data[0] = 1)),
        ("intervention", rewrite(&good, |t, _| t.get_mut("intervention").unwrap().data[1] = 2)),
        ("has_policy_action", rewrite(&good, |t, _| drop(t.remove("has_policy_action")))),
        ("policy_action", rewrite(&good, |t, _| set_i64(t.get_mut("policy_action").unwrap(), 14, 9))),
        ("speed", rewrite(&good, |_, m| {
            let text = m["episodes"].replace("\"speed\":0.25", "\"speed\":-1.0");
            m.insert("episodes".into(), text);
        })),
    ];
    for (field, bytes) in &bad_files {
        let err = load_err(bytes);
        let named = err.field() == Some(field) || err.to_string().contains(&format!("`{field}`"));
        assert!(named, "{field}: {err}");
        assert!(current.replace_from_safetensors(bytes).is_err());
    }
    let err = load_err(&bad_files[1].1);
    assert_eq!(err.to_string(), "demonstrations field `actor`: value 7 at row 4 is not 0 (expert), 1 (human) or 2 (policy)");
    assert_eq!(current, before, "no bad file changed the dataset");

    // NaN in a continuous dataset's policy_action, even where no policy action is present.
    let mut cont = Demonstrations::new(ActionSpace::Continuous);
    let mut ep = hand_made(Source::Human, 3, 1.0, 0);
    ep.actions = vec![Action::Continuous([0.5, -0.5]); 3];
    cont.push(ep).unwrap();
    let bytes = cont.to_safetensors().unwrap();
    let err = load_err(&rewrite(&bytes, |t, _| set_f32(t.get_mut("policy_action").unwrap(), 3, f32::NAN)));
    assert!(matches!(err, DemosError::NonFinite { field: "policy_action", row: 1 }), "{err}");
    // An absent discrete policy action may hold any placeholder (e.g. -1 from another writer).
    let placeholder = rewrite(&sample().to_safetensors().unwrap(), |t, _| set_i64(t.get_mut("policy_action").unwrap(), 0, -1));
    assert_eq!(Demonstrations::from_safetensors(&placeholder).unwrap(), sample());
}

#[wasm_bindgen_test(unsupported = test)]
fn push_refuses_inconsistent_actors() {
    let mut d = Demonstrations::new(ActionSpace::Discrete);
    let mut ep = taken_over();
    ep.actors.pop();
    assert!(matches!(d.push(ep), Err(DemosError::LengthMismatch { field: "actor", .. })));
    let mut ep = taken_over();
    ep.interventions[0] = true;
    assert!(matches!(d.push(ep), Err(DemosError::BadField { field: "intervention", .. })));
    for speed in [0.0, -1.0, f32::NAN, f32::INFINITY] {
        let mut ep = taken_over();
        ep.speed = speed;
        assert!(matches!(d.push(ep), Err(DemosError::BadField { field: "speed", .. })), "{speed}");
    }
    assert!(d.is_empty());
}

#[wasm_bindgen_test(unsupported = test)]
fn the_recorder_keeps_who_acted_and_marks_take_overs() {
    let config = Config::default();
    let mut env = LunarLander::new(config).unwrap();
    let mut rec = EpisodeRecorder::new(Source::Human, 3, env.reset(3));
    let plan = [
        (None, None),
        (Some(Actor::Policy), Some(Action::Discrete(2))),
        (Some(Actor::Human), Some(Action::Discrete(1))),
        (Some(Actor::Human), None),
        (Some(Actor::Expert), None),
    ];
    for (actor, policy_action) in plan {
        let a = Action::Discrete(0);
        rec.record_by(a, &env.step(a), actor, policy_action).unwrap();
    }
    let ep = rec.finish_as(Source::Agent("ppo".into())).unwrap();
    assert_eq!(ep.actors, [Actor::Policy, Actor::Policy, Actor::Human, Actor::Human, Actor::Expert], "unnamed -> the source's");
    assert_eq!(ep.interventions, [false, false, true, false, false], "a take-over is a human step with a policy action");
    assert_eq!(ep.policy_actions[..3], [Some(Action::Discrete(0)), Some(Action::Discrete(2)), Some(Action::Discrete(1))]);
    assert_eq!(ep.policy_actions[3..], [None, None]);
    assert_eq!(ep.source, Source::Agent("ppo".into()));
}
