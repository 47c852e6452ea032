//! Demonstrations: the safetensors round trip, every validation error, merge/filter/split, and
//! recording.

use std::borrow::Cow;
use std::collections::HashMap;

use lunar_lab::demos::{
    ActionSpace, Demonstrations, DemosError, Episode, EpisodeRecorder, Source, record, record_heuristic,
};
use lunar_lab::env::{Action, Config, LunarLander, Outcome};
use safetensors::{Dtype, SafeTensors, View};
use wasm_bindgen_test::wasm_bindgen_test;

fn obs(v: f32) -> [f32; 8] {
    [v, -v, 0.5 * v, 0.1, 0.0, -0.2, 0.0, 1.0]
}

fn hand_made(source: Source, len: usize, reward: f32, seed: u64) -> Episode {
    Episode {
        source,
        seed,
        obs: (0..len).map(|t| obs(t as f32 * 0.1)).collect(),
        actions: (0..len).map(|t| Action::Discrete((t % 4) as u8)).collect(),
        rewards: vec![reward; len],
        final_obs: obs(len as f32 * 0.1),
        terminated: true,
        truncated: false,
        outcome: Some(Outcome::Landed),
    }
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
    assert_eq!(meta["action_space"], "discrete");
    let episodes: serde_json::Value = serde_json::from_str(&meta["episodes"]).unwrap();
    assert_eq!(episodes[2]["source"], "agent:ppo");
    assert_eq!(episodes[0]["outcome"], "Landed");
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
        "episode_seed", "episode_return", "final_obs",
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
    let key = |e: &Episode| (e.seed, e.obs.len(), e.source.to_string());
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
