//! Stable-Baselines3 models (src/sb3): the committed fixtures (tests/fixtures/sb3, made by
//! tools/sb3/make_fixtures.py; no Python runs here) import, natively and in wasm, into networks
//! whose outputs equal SB3's on 64 observations; our export imports back to identical weights;
//! hostile or foreign files are refused with a message saying what was found.

use lunar_lab::agents;
use lunar_lab::env::Obs;
use lunar_lab::eval;
use lunar_lab::sb3::archive::{self, Archive, write_stored};
use lunar_lab::sb3::torch::{self, PickleWriter, StateTensor};
use lunar_lab::sb3::{self, Algorithm, Sb3Error, Sb3Model};
use serde_json::Value;
use wasm_bindgen_test::wasm_bindgen_test;

#[path = "fuzz_inputs/mod.rs"]
mod fuzz_inputs;
use fuzz_inputs::{entry, replace_entry};

const OBSERVATIONS: &str = include_str!("fixtures/sb3/observations.json");

/// (name, zip, SB3's outputs)
const FIXTURES: [(&str, &[u8], &str); 6] = [
    ("ppo_untrained", include_bytes!("fixtures/sb3/ppo_untrained.zip"), include_str!("fixtures/sb3/ppo_untrained.json")),
    ("ppo_trained", include_bytes!("fixtures/sb3/ppo_trained.zip"), include_str!("fixtures/sb3/ppo_trained.json")),
    ("ppo_continuous", include_bytes!("fixtures/sb3/ppo_continuous.zip"), include_str!("fixtures/sb3/ppo_continuous.json")),
    ("dqn", include_bytes!("fixtures/sb3/dqn.zip"), include_str!("fixtures/sb3/dqn.json")),
    ("a2c", include_bytes!("fixtures/sb3/a2c.zip"), include_str!("fixtures/sb3/a2c.json")),
    ("ppo_arch", include_bytes!("fixtures/sb3/ppo_arch.zip"), include_str!("fixtures/sb3/ppo_arch.json")),
];

/// ppo_untrained.zip re-zipped with deflate (see the test that reads it).
const REZIPPED: &[u8] = include_bytes!("fixtures/sb3/ppo_untrained_rezipped.zip");

const PRETRAINED: [(&str, &[u8]); 3] = [
    ("ppo", include_bytes!("../pretrained/ppo.safetensors")),
    ("ppo_continuous", include_bytes!("../pretrained/ppo_continuous.safetensors")),
    ("dqn", include_bytes!("../pretrained/dqn.safetensors")),
];

const TOLERANCE: f32 = 1e-5;

fn fixture(name: &str) -> (&'static [u8], Value) {
    let (_, zip, json) = FIXTURES.iter().find(|(n, _, _)| *n == name).expect("a fixture of that name");
    (zip, serde_json::from_str(json).unwrap())
}

fn observations() -> Vec<Obs> {
    let v: Value = serde_json::from_str(OBSERVATIONS).unwrap();
    serde_json::from_value(v["observations"].clone()).unwrap()
}

fn rows(v: &Value) -> Vec<Vec<f32>> {
    serde_json::from_value(v.clone()).unwrap()
}

fn max_diff(a: &[Vec<f32>], b: &[Vec<f32>]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| {
            assert_eq!(x.len(), y.len());
            x.iter().zip(y).map(|(p, q)| (p - q).abs())
        })
        .fold(0.0, f32::max)
}

/// Our forward pass of the imported fixture against SB3's recorded outputs.
fn check_fixture(name: &str) {
    let (zip, expected) = fixture(name);
    let obs = observations();
    assert_eq!(obs.len(), 64);
    let ours = sb3::forward(zip, &obs).unwrap_or_else(|e| panic!("{name}: {e}"));
    let diff = max_diff(&ours.head, &rows(&expected[ours.kind]));
    assert!(diff <= TOLERANCE, "{name}: max |ours - SB3| on {} = {diff:e}", ours.kind);
    // State values reach the hundreds, where 1e-5 is below an f32's spacing: relative there.
    if let Some(values) = &ours.values {
        let sb3_values: Vec<f32> = serde_json::from_value(expected["values"].clone()).unwrap();
        for (i, (a, b)) in values.iter().zip(&sb3_values).enumerate() {
            assert!((a - b).abs() <= TOLERANCE * b.abs().max(1.0), "{name}: value {i}: ours {a}, SB3 {b}");
        }
    }
    if let Some(log_std) = &ours.log_std {
        let sb3: Vec<f32> = serde_json::from_value(expected["log_std"].clone()).unwrap();
        assert_eq!(log_std, &sb3, "{name}: log_std");
    }
    // Greedy actions: equal indices; continuous ones equal within the tolerance after clipping.
    let sb3_actions = expected["actions"].as_array().unwrap();
    for (i, (a, b)) in ours.actions.iter().zip(sb3_actions).enumerate() {
        match (a.as_u64(), b.as_u64()) {
            (Some(x), Some(y)) => assert_eq!(x, y, "{name}: greedy action of observation {i}"),
            _ => {
                let (x, y): (Vec<f32>, Vec<f32>) = (serde_json::from_value(a.clone()).unwrap(), serde_json::from_value(b.clone()).unwrap());
                assert!(max_diff(&[x.clone()], &[y.clone()]) <= TOLERANCE, "{name}: action {i}: {x:?} vs {y:?}");
            }
        }
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn untrained_ppo_matches_sb3() {
    check_fixture("ppo_untrained");
}

#[wasm_bindgen_test(unsupported = test)]
fn trained_ppo_matches_sb3() {
    check_fixture("ppo_trained");
}

#[wasm_bindgen_test(unsupported = test)]
fn continuous_ppo_matches_sb3() {
    check_fixture("ppo_continuous");
}

#[wasm_bindgen_test(unsupported = test)]
fn dqn_matches_sb3() {
    check_fixture("dqn");
}

#[wasm_bindgen_test(unsupported = test)]
fn a2c_matches_sb3_and_becomes_a_ppo_agent() {
    check_fixture("a2c");
    let model = Sb3Model::from_zip(fixture("a2c").0).unwrap();
    assert_eq!(model.algorithm, Algorithm::A2c);
    assert_eq!(model.summary().agent, "ppo");
}

#[wasm_bindgen_test(unsupported = test)]
fn separate_pi_vf_relu_net_arch_matches_sb3() {
    check_fixture("ppo_arch");
    let summary = Sb3Model::from_zip(fixture("ppo_arch").0).unwrap().summary();
    assert_eq!(summary.actor_hidden, vec![32]);
    assert_eq!(summary.critic_hidden, vec![128, 128]);
    assert_eq!(summary.activation, lunar_lab::nn::Activation::Relu);
}

#[wasm_bindgen_test(unsupported = test)]
fn imported_models_load_as_agents_of_the_right_kind() {
    for (name, zip, _) in FIXTURES {
        let agent = agents::load_agent(&sb3::import(zip).unwrap(), None).unwrap();
        let expected = if name == "dqn" { "dqn" } else { "ppo" };
        assert_eq!(agent.name(), expected, "{name}");
        assert_eq!(agent.env_config().continuous, name == "ppo_continuous", "{name}");
    }
}

// ---------------------------------------------------------------------------------------------
// Export

#[wasm_bindgen_test(unsupported = test)]
fn export_then_import_gives_identical_weights() {
    let obs = observations();
    for (name, bytes) in PRETRAINED {
        let zip = sb3::export(bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
        let back = sb3::import(&zip).unwrap_or_else(|e| panic!("{name}: {e}"));
        let (a, b) = (Sb3Model::from_checkpoint(bytes).unwrap(), Sb3Model::from_checkpoint(&back).unwrap());
        assert_eq!((&a.actor, &a.critic, &a.log_std), (&b.actor, &b.critic, &b.log_std), "{name}");
        let (x, y) = (sb3::forward(bytes, &obs).unwrap(), sb3::forward(&back, &obs).unwrap());
        assert_eq!(x.head, y.head, "{name}: outputs");
        // The same model exports to the same bytes.
        assert_eq!(sb3::export(bytes).unwrap(), zip, "{name}");
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn an_imported_fixture_exports_back_to_its_own_weights() {
    let (zip, _) = fixture("ppo_arch");
    let model = Sb3Model::from_zip(zip).unwrap();
    let again = Sb3Model::from_zip(&model.to_zip().unwrap()).unwrap();
    assert_eq!((&model.actor, &model.critic, model.activation), (&again.actor, &again.critic, again.activation));
}

#[wasm_bindgen_test(unsupported = test)]
fn imitation_agents_do_not_export() {
    let bc: &[u8] = include_bytes!("../pretrained/bc.safetensors");
    let e = sb3::export(bc).unwrap_err().to_string();
    assert!(e.contains("`bc`") && e.contains("PPO and DQN"), "{e}");
}

// ---------------------------------------------------------------------------------------------
// Scores in this env

/// The trained fixture's greedy mean here, against its mean in Gymnasium (recorded by the fixture
/// script over 100 episodes). 100 episodes natively; in wasm the same code on 20.
#[wasm_bindgen_test(unsupported = test)]
fn trained_sb3_ppo_scores_at_least_90_percent_of_its_gymnasium_mean() {
    let (zip, expected) = fixture("ppo_trained");
    let gym_mean = expected["gymnasium"]["mean"].as_f64().unwrap() as f32;
    let episodes = if cfg!(target_arch = "wasm32") { 20 } else { 100 };
    let mut agent = agents::load_agent(&sb3::import(zip).unwrap(), None).unwrap();
    let stats = agent.evaluate(&eval::seeds(1_000_000, episodes), true).unwrap();
    println!("SB3 PPO fixture: {:.1} here over {episodes} episodes, {gym_mean:.1} in Gymnasium", stats.mean);
    assert!(stats.mean >= 0.9 * gym_mean, "{:.1} here vs {gym_mean:.1} in Gymnasium", stats.mean);
}

/// Fine-tuning: a PPO run built with the imported model's config, its weights loaded (a fresh
/// optimiser), keeps the score after its first rollout and update.
#[cfg(not(target_arch = "wasm32"))]
#[test]
fn a_run_fine_tuned_from_the_sb3_fixture_keeps_its_score() {
    let checkpoint = sb3::import(fixture("ppo_trained").0).unwrap();
    let header = agents::read_checkpoint_header(&checkpoint).unwrap();
    let seeds = eval::seeds(2_000_000, 30);
    let mut before = agents::load_agent(&checkpoint, None).unwrap();
    let before = before.evaluate(&seeds, true).unwrap().mean;
    let setup = agents::AgentSetup { config_json: Some(header.config_json), ..agents::AgentSetup::new("ppo", header.env, 7) };
    let mut run = agents::build_agent(&setup).unwrap();
    run.load(&checkpoint).unwrap();
    run.train_for(16 * 1024).unwrap();
    assert!(run.progress().updates > 0);
    let after = run.evaluate(&seeds, true).unwrap().mean;
    println!("fine-tuning from the SB3 fixture: {before:.1} before, {after:.1} after one rollout");
    assert!(after >= before - 0.1 * before.abs().max(200.0), "{before:.1} before, {after:.1} after");
}

// ---------------------------------------------------------------------------------------------
// Bad input: a clear message, nothing loaded

/// Every entry of a zip, in its order.
fn entries(zip: &[u8]) -> Vec<(String, Vec<u8>)> {
    let mut a = Archive::open(zip, "test").unwrap();
    let names = a.names().to_vec();
    names.into_iter().map(|n| { let b = a.read(&n).unwrap().unwrap(); (n, b) }).collect()
}

/// The fixture without entry `name`.
fn without_entry(zip: &[u8], name: &str) -> Vec<u8> {
    write_stored(&entries(zip).into_iter().filter(|(n, _)| n != name).collect::<Vec<_>>()).unwrap()
}

/// `entries` in a zip of deflated entries (the zip crate's writer), as a re-zipping tool writes.
fn write_deflated(entries: &[(String, Vec<u8>)]) -> Vec<u8> {
    use std::io::Write;
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let options = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated);
    for (name, bytes) in entries {
        zip.start_file(name.as_str(), options).unwrap();
        zip.write_all(bytes).unwrap();
    }
    zip.finish().unwrap().into_inner()
}

/// Offsets of the one-entry zip's local header, the entry's data and its central directory header.
fn layout(zip: &[u8]) -> (usize, usize, usize) {
    let local = zip.windows(4).position(|w| w == b"PK\x03\x04").unwrap();
    let field = |at: usize| u16::from_le_bytes([zip[at], zip[at + 1]]) as usize;
    let data = local + 30 + field(local + 26) + field(local + 28);
    let central = zip.windows(4).position(|w| w == b"PK\x01\x02").unwrap();
    (local, data, central)
}

/// Rewrites the uncompressed size both headers of a one-entry zip declare, as a zip bomb's may.
fn declare_size(zip: &mut [u8], size: u32) {
    let (local, _, central) = layout(zip);
    zip[local + 22..local + 26].copy_from_slice(&size.to_le_bytes());
    zip[central + 24..central + 28].copy_from_slice(&size.to_le_bytes());
}

/// A one-entry zip whose `data` is `len` zeros, deflated: about a thousandth of that on disk.
fn zeros_deflated(len: usize) -> Vec<u8> {
    let zip = write_deflated(&[("data".to_string(), vec![0u8; len])]);
    assert!(zip.len() < len / 500, "{} bytes", zip.len());
    zip
}

fn with_data(zip: &[u8], edit: impl FnOnce(&mut Value)) -> Vec<u8> {
    let mut data: Value = serde_json::from_slice(&entry(zip, "data")).unwrap();
    edit(&mut data);
    replace_entry(zip, "data", serde_json::to_vec(&data).unwrap())
}

fn refused(bytes: &[u8]) -> String {
    let e: Sb3Error = sb3::import(bytes).expect_err("must be refused");
    e.to_string()
}

/// A policy.pth whose pickle is `pickle` (no storages).
fn pth_with_pickle(pickle: Vec<u8>) -> Vec<u8> {
    torch::write_pth(pickle, Vec::new()).unwrap()
}

#[wasm_bindgen_test(unsupported = test)]
fn not_a_zip_is_refused() {
    let e = refused(b"this is not a model");
    assert!(e.contains("not a zip"), "{e}");
    let safetensors: &[u8] = include_bytes!("../pretrained/ppo.safetensors");
    assert!(refused(safetensors).contains("not a zip"));
    // Truncated: a zip's start without its directory.
    let (zip, _) = fixture("dqn");
    let e = refused(&zip[..1000]);
    assert!(e.contains("not a readable zip"), "{e}");
}

/// A zip whose one entry declares 3 GiB: refused on the declared size, before anything is
/// inflated or allocated (the headers are patched, as a bomb's would say).
#[wasm_bindgen_test(unsupported = test)]
fn a_zip_bomb_is_refused_before_inflating() {
    let mut bomb = write_stored(&[("data".to_string(), vec![0u8; 64])]).unwrap();
    declare_size(&mut bomb, 3 << 30);
    let e = refused(&bomb);
    assert!(e.contains("entries above") && e.contains("`data`") && e.contains("3221225472"), "{e}");
}

/// A small deflate stream that truly expands past the entry cap, and says so in its headers:
/// refused on the declared size. With its stream destroyed the message is the same, so nothing
/// was inflated before the refusal.
#[wasm_bindgen_test(unsupported = test)]
fn an_honest_deflate_bomb_is_refused_before_inflating() {
    let len = archive::MAX_ENTRY_BYTES as usize + (1 << 20);
    let mut bomb = zeros_deflated(len);
    let e = refused(&bomb);
    assert!(e.contains("`data`") && e.contains(&format!("declares {len} bytes")) && e.contains("refused before inflating"), "{e}");
    let (_, data, central) = layout(&bomb);
    bomb[data..central].fill(0xff);
    assert_eq!(refused(&bomb), e);
}

/// The same stream under headers that lie: it declares 1000 bytes, or exactly the cap, and
/// inflates past that. The inflater stops one byte past the declared size (so never past the cap)
/// and the entry is refused as a bomb.
#[wasm_bindgen_test(unsupported = test)]
fn a_deflate_bomb_with_lying_headers_stops_at_its_declared_size() {
    let len = archive::MAX_ENTRY_BYTES as usize + (1 << 20);
    for declared in [1000, archive::MAX_ENTRY_BYTES as u32] {
        let mut bomb = zeros_deflated(len);
        declare_size(&mut bomb, declared);
        let e = refused(&bomb);
        assert!(e.contains("`data`") && e.contains(&format!("the {declared} bytes its header declares")) && e.contains("zip bomb"), "{e}");
    }
    // Declaring more than the stream holds is refused too.
    let mut short = zeros_deflated(1 << 20);
    declare_size(&mut short, 2 << 20);
    let e = refused(&short);
    assert!(e.contains("declares 2097152 bytes but holds only 1048576"), "{e}");
}

/// A model re-zipped by hand reads as the original. The fixture is Info-ZIP's `zip -9 -r` over
/// the unpacked ppo_untrained.zip (five entries deflated, the 5-byte version stored, as zip
/// chose); the copy made here deflates every entry of the model zip and of its policy.pth.
#[wasm_bindgen_test(unsupported = test)]
fn a_rezipped_model_with_deflated_entries_imports_as_the_original() {
    let original = fixture("ppo_untrained").0;
    let original_model = Sb3Model::from_zip(original).unwrap();
    assert_ne!(REZIPPED, original);
    assert_eq!(Sb3Model::from_zip(REZIPPED).unwrap(), original_model);
    let obs = observations();
    assert_eq!(sb3::forward(REZIPPED, &obs).unwrap().head, sb3::forward(original, &obs).unwrap().head);

    let pth = write_deflated(&entries(&entry(original, "policy.pth")));
    let all = entries(original).into_iter().map(|(n, b)| if n == "policy.pth" { (n, pth.clone()) } else { (n, b) });
    let deflated = write_deflated(&all.collect::<Vec<_>>());
    assert!(deflated.len() < original.len() * 9 / 10, "{} of {} bytes", deflated.len(), original.len());
    assert_eq!(Sb3Model::from_zip(&deflated).unwrap(), original_model);
}

/// A deflated entry whose CRC-32 does not match its bytes: refused, not returned.
#[wasm_bindgen_test(unsupported = test)]
fn a_damaged_deflated_entry_is_refused() {
    let mut zip = write_deflated(&[("data".to_string(), entry(fixture("dqn").0, "data"))]);
    let (local, _, central) = layout(&zip);
    zip[local + 14] ^= 1;
    zip[central + 16] ^= 1;
    let e = refused(&zip);
    assert!(e.contains("`data`") && e.contains("damaged archive"), "{e}");
}

/// Another compression method (bzip2 here): refused with a hint, nothing decompressed.
#[wasm_bindgen_test(unsupported = test)]
fn another_compression_method_is_refused_with_a_hint() {
    let mut zip = write_stored(&[("data".to_string(), b"{}".to_vec())]).unwrap();
    let (local, _, central) = layout(&zip);
    zip[local + 8] = 12;
    zip[central + 10] = 12;
    let e = refused(&zip);
    assert!(e.contains("`data`") && e.contains("compressed with Bzip2") && e.contains("zip -0"), "{e}");
}

#[wasm_bindgen_test(unsupported = test)]
fn too_many_entries_are_refused() {
    let many: Vec<(String, Vec<u8>)> = (0..1100).map(|i| (format!("e{i}"), Vec::new())).collect();
    let e = refused(&write_stored(&many).unwrap());
    assert!(e.contains("1100 entries"), "{e}");
}

#[wasm_bindgen_test(unsupported = test)]
fn a_zip_without_policy_pth_is_refused() {
    let e = refused(&without_entry(fixture("ppo_untrained").0, "policy.pth"));
    assert!(e.contains("no `policy.pth`"), "{e}");
    let e = refused(&without_entry(fixture("ppo_untrained").0, "data"));
    assert!(e.contains("no `data`"), "{e}");
}

#[wasm_bindgen_test(unsupported = test)]
fn a_pickle_naming_other_globals_is_refused_without_running_it() {
    let mut p = PickleWriter::new();
    p.global("os", "system").string("echo owned").op(0x85).op(b'R');
    let zip = replace_entry(fixture("dqn").0, "policy.pth", pth_with_pickle(p.finish()));
    let e = refused(&zip);
    assert!(e.contains("`os.system`") && e.contains("nothing was run"), "{e}");
    let mut p = PickleWriter::new();
    p.global("builtins", "eval");
    assert!(refused(&replace_entry(fixture("dqn").0, "policy.pth", pth_with_pickle(p.finish()))).contains("`builtins.eval`"));
}

#[wasm_bindgen_test(unsupported = test)]
fn a_pickle_with_other_opcodes_is_refused() {
    // INST (`i`) imports and calls by name; FRAME-based protocol-4 opcodes are not torch.save's.
    for (bytes, what) in [(b"\x80\x02ios\nsystem\n.".to_vec(), "0x69"), (b"\x80\x02\x95\x00".to_vec(), "0x95")] {
        let e = refused(&replace_entry(fixture("dqn").0, "policy.pth", pth_with_pickle(bytes)));
        assert!(e.contains(what) && e.contains("not one PyTorch"), "{e}");
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn a_pickle_that_multiplies_through_its_memo_is_refused() {
    // list; then 40 times: [x, x] of the previous -- 2^40 parts if the memo copies were built.
    let mut p = PickleWriter::new();
    p.op(b']').op(b'q').op(0);
    for i in 0..40u8 {
        p.op(b'h').op(i).op(b'h').op(i).op(0x86).op(b'q').op(i + 1);
    }
    let e = refused(&replace_entry(fixture("dqn").0, "policy.pth", pth_with_pickle(p.finish())));
    assert!(e.contains("refused pickle"), "{e}");
    // Deep nesting (a recursion bomb for whoever walks the result).
    let mut p = PickleWriter::new();
    p.op(b']');
    for _ in 0..10_000 {
        p.op(0x85);
    }
    let e = refused(&replace_entry(fixture("dqn").0, "policy.pth", pth_with_pickle(p.finish())));
    assert!(e.contains("nests"), "{e}");
}

#[wasm_bindgen_test(unsupported = test)]
fn cnn_policy_sac_and_other_envs_are_refused_naming_what_was_found() {
    let zip = fixture("ppo_untrained").0;
    let e = refused(&with_data(zip, |d| d["policy_class"]["__init__"] = "<function ActorCriticCnnPolicy.__init__ at 0x1>".into()));
    assert!(e.contains("CnnPolicy"), "{e}");
    let e = refused(&with_data(zip, |d| {
        d["policy_class"]["__module__"] = "stable_baselines3.sac.policies".into();
        d["policy_class"]["__init__"] = "<function SACPolicy.__init__ at 0x1>".into();
    }));
    assert!(e.contains("SACPolicy") && e.contains("(SAC)"), "{e}");
    let e = refused(&with_data(zip, |d| d["observation_space"]["_shape"] = serde_json::json!([4])));
    assert!(e.contains("observation space is Box of shape [4]"), "{e}");
    let e = refused(&with_data(zip, |d| d["action_space"]["n"] = "2".into()));
    assert!(e.contains("action space is Discrete(2)"), "{e}");
    let e = refused(&with_data(zip, |d| d["policy_kwargs"] = serde_json::json!({"activation_fn": "<class 'torch.nn.modules.activation.ELU'>"})));
    assert!(e.contains("activation `ELU`"), "{e}");
}

/// The fixture's policy.pth rewritten by `edit`.
fn with_state_dict(zip: &[u8], edit: impl FnOnce(&mut Vec<(String, StateTensor)>)) -> Vec<u8> {
    let mut state = torch::read_state_dict(&entry(zip, "policy.pth")).unwrap();
    edit(&mut state);
    replace_entry(zip, "policy.pth", torch::write_state_dict(&state).unwrap())
}

#[wasm_bindgen_test(unsupported = test)]
fn nan_weights_are_refused_naming_the_tensor() {
    let zip = with_state_dict(fixture("ppo_untrained").0, |s| {
        let t = &mut s.iter_mut().find(|(n, _)| n == "action_net.weight").unwrap().1;
        t.values[5] = f32::NAN;
    });
    let e = refused(&zip);
    assert!(e.contains("`action_net.weight`") && e.contains("NaN") && e.contains("index 5"), "{e}");
}

#[wasm_bindgen_test(unsupported = test)]
fn extra_or_mismatched_tensors_are_refused() {
    let zip = with_state_dict(fixture("ppo_untrained").0, |s| {
        s.push(("features_extractor.cnn.0.weight".into(), StateTensor { shape: vec![1], values: vec![0.0] }));
    });
    assert!(refused(&zip).contains("`features_extractor.cnn.0.weight`"));
    let zip = with_state_dict(fixture("dqn").0, |s| {
        let t = &mut s.iter_mut().find(|(n, _)| n == "q_net.q_net.2.weight").unwrap().1;
        *t = StateTensor { shape: vec![64, 32], values: vec![0.0; 64 * 32] };
    });
    let e = refused(&zip);
    assert!(e.contains("`q_net.q_net.2.weight` takes 32 inputs but follows 64"), "{e}");
}

/// The state dict of a shared trunk (SB3 before 1.8) is copied into both networks.
#[wasm_bindgen_test(unsupported = test)]
fn a_shared_trunk_is_copied_into_actor_and_critic() {
    let untrained = fixture("ppo_untrained").0;
    let zip = with_state_dict(untrained, |s| {
        for (name, _) in s.iter_mut() {
            if let Some(rest) = name.strip_prefix("mlp_extractor.policy_net.0.") {
                *name = format!("mlp_extractor.shared_net.0.{rest}");
            }
        }
        s.retain(|(n, _)| !n.starts_with("mlp_extractor.value_net.0."));
        for (name, _) in s.iter_mut() {
            for (from, to) in [("mlp_extractor.policy_net.2.", "mlp_extractor.policy_net.0."), ("mlp_extractor.value_net.2.", "mlp_extractor.value_net.0.")] {
                if let Some(rest) = name.strip_prefix(from) {
                    *name = format!("{to}{rest}");
                }
            }
        }
    });
    let model = Sb3Model::from_zip(&zip).unwrap();
    let original = Sb3Model::from_zip(untrained).unwrap();
    assert_eq!(model.actor, original.actor);
    assert_eq!(model.critic[0], original.actor[0]);
    assert_eq!(model.critic[1..], original.critic[1..]);
}

/// A mutation fuzzer over the same checks as the cargo-fuzz target `sb3` (tests/fuzz_inputs),
/// for machines without cargo-fuzz: random byte edits of the fixture zips, their pickles and
/// their `data` JSON, for `LUNAR_SB3_FUZZ_SECS` seconds (default 600). Prints the executions run;
/// a failing input is written to the temporary directory and the test fails.
#[cfg(not(target_arch = "wasm32"))]
#[test]
#[ignore = "long: cargo test --test sb3 -- --ignored --nocapture"]
fn mutation_fuzz_of_the_sb3_reader() {
    use lunar_lab::rng::Rng;
    let secs: u64 = std::env::var("LUNAR_SB3_FUZZ_SECS").ok().and_then(|s| s.parse().ok()).unwrap_or(600);
    let mut seeds: Vec<Vec<u8>> = Vec::new();
    for (_, zip, _) in FIXTURES {
        let pkl = entry(&entry(zip, "policy.pth"), "archive/data.pkl");
        seeds.push([&[0u8][..], zip].concat());
        seeds.push([&[1u8][..], &pkl].concat());
        seeds.push([&[2u8][..], &entry(zip, "data")].concat());
    }
    seeds.push([&[0u8][..], REZIPPED].concat());
    let mut rng = Rng::new(16);
    let started = std::time::Instant::now();
    let mut runs = 0u64;
    std::panic::set_hook(Box::new(|_| {}));
    while started.elapsed().as_secs() < secs {
        let mut input = seeds[rng.next_u64() as usize % seeds.len()].clone();
        for _ in 0..1 + rng.next_u64() % 8 {
            let len = input.len().max(2);
            let at = 1 + rng.next_u64() as usize % (len - 1);
            match rng.next_u64() % 6 {
                0 if at < input.len() => input[at] ^= 1 << (rng.next_u64() % 8),
                1 if at < input.len() => input[at] = [0, 0xff, 0x7f, 0x80, b'(', b'.'][rng.next_u64() as usize % 6],
                2 => input.insert(at.min(input.len()), rng.next_u64() as u8),
                3 if at < input.len() => { input.remove(at); }
                4 => input.truncate(at),
                _ => {
                    let n = (rng.next_u64() % 16) as usize;
                    let from = rng.next_u64() as usize % input.len().max(1);
                    let chunk: Vec<u8> = input.iter().skip(from).take(n).cloned().collect();
                    let to = at.min(input.len());
                    input.splice(to..to, chunk);
                }
            }
        }
        runs += 1;
        if std::panic::catch_unwind(|| fuzz_inputs::sb3(&input)).is_err() {
            let path = std::env::temp_dir().join(format!("sb3-fuzz-crash-{runs}"));
            std::fs::write(&path, &input).unwrap();
            let _ = std::panic::take_hook();
            panic!("input {runs} failed a check; written to {}", path.display());
        }
    }
    let _ = std::panic::take_hook();
    println!("sb3 mutation fuzzing: {runs} executions in {secs} s, no failure");
}
