//! Branches (a retry from a rewound moment, linked to its parent flight) and left-out steps:
//! the version 3 file, what learners train on, subsets that stand alone, HG-DAgger from a retry,
//! and every bad link or range refused with a message and nothing changed.

use std::collections::HashMap;

use lunar_lab::agents::Agent;
use lunar_lab::agents::dagger::{Dagger, DaggerConfig, ExpertKind};
use lunar_lab::demos::{
    ActionSpace, Actor, Branch, Demonstrations, DemosError, Episode, EpisodeRecorder, Selection, Source, StepRange,
    record_heuristic,
};
use lunar_lab::env::{self, Action, Config, LunarLander, Outcome};
use safetensors::SafeTensors;
use wasm_bindgen_test::wasm_bindgen_test;

const SEED: u64 = 11;
const BRANCH_AT: usize = 40;

/// Flies `SEED`: `first` chooses the actions of steps `0..BRANCH_AT` (actor `first_actor`), and
/// `then` the rest (a person taking over from a policy when `then_actor` is human: the policy's
/// action is recorded as what they corrected). The policy is a deliberately bad one (always the
/// main engine), the person the heuristic.
fn fly(first_actor: Actor, then_actor: Actor, switch_at: usize) -> Episode {
    let config = Config::default();
    let mut env = LunarLander::new(config).unwrap();
    let mut rec = EpisodeRecorder::new(Source::Agent("ppo".into()), SEED, env.reset(SEED));
    let policy = |_: &[f32; 8]| Action::Discrete(2);
    while !rec.is_done() {
        let obs = *rec.current_obs();
        let actor = if rec.len() < switch_at { first_actor } else { then_actor };
        let action = if actor == Actor::Policy { policy(&obs) } else { env::heuristic(&obs, false) };
        let policy_action = (actor == Actor::Policy || first_actor == Actor::Policy).then(|| policy(&obs));
        let step = env.step(action);
        rec.record_by(action, &step, Some(actor), policy_action).unwrap();
    }
    rec.finish().unwrap()
}

/// A policy flight that crashes, and a person's retry of it from step `BRANCH_AT` that lands.
fn policy_and_retry() -> (Demonstrations, usize) {
    let parent = fly(Actor::Policy, Actor::Policy, usize::MAX);
    let mut retry = fly(Actor::Policy, Actor::Human, BRANCH_AT);
    assert_eq!(parent.outcome, Some(Outcome::OutOfBounds), "the always-burning policy flies off");
    assert_eq!(retry.outcome, Some(Outcome::Landed), "the person's retry lands");
    let mut d = Demonstrations::new(ActionSpace::Discrete);
    d.push(parent).unwrap();
    retry.branch = Some(Branch { parent: d.episodes()[0].id, step: BRANCH_AT });
    d.push(retry).unwrap();
    let person_steps = d.episodes()[1].len() - BRANCH_AT;
    (d, person_steps)
}

#[wasm_bindgen_test(unsupported = test)]
fn a_persons_retry_of_a_policy_flight_is_a_take_over_from_the_branch_step() {
    let (d, person_steps) = policy_and_retry();
    let retry = &d.episodes()[1];
    assert!(retry.actors[..BRANCH_AT].iter().all(|&a| a == Actor::Policy), "the prefix keeps its actor");
    assert!(retry.actors[BRANCH_AT..].iter().all(|&a| a == Actor::Human));
    assert_eq!(retry.interventions.iter().filter(|&&i| i).count(), person_steps);
    assert!(!retry.interventions[BRANCH_AT - 1] && retry.interventions[BRANCH_AT]);
    assert_eq!(retry.intervention_segments(), 1);
    assert_eq!(d.learnable_steps(), person_steps, "the policy's own steps are never imitated");
    let pairs: Vec<_> = d.learnable_pairs().map(|(o, a)| (*o, *a)).collect();
    let expected: Vec<_> = (BRANCH_AT..retry.len()).map(|t| (retry.obs[t], retry.actions[t])).collect();
    assert_eq!(pairs, expected);
}

#[wasm_bindgen_test(unsupported = test)]
fn branches_and_left_out_steps_survive_the_file() {
    let (mut d, _) = policy_and_retry();
    d.leave_out(1, 100, 120).unwrap();
    let bytes = d.to_safetensors().unwrap();
    let back = Demonstrations::from_safetensors(&bytes).unwrap();
    assert_eq!(back, d);
    assert_eq!(back.episodes()[1].branch, Some(Branch { parent: back.episodes()[0].id, step: BRANCH_AT }));
    assert_eq!(back.episodes()[1].leave_out, [StepRange { start: 100, end: 120 }]);

    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let meta = header.metadata().clone().unwrap();
    assert_eq!(meta["version"], "3");
    let infos: serde_json::Value = serde_json::from_str(&meta["episodes"]).unwrap();
    assert_eq!(infos[1]["parent"], infos[0]["id"]);
    assert_eq!(infos[1]["branch_step"], BRANCH_AT);
    assert_eq!(infos[1]["leave_out"], serde_json::json!([[100, 120]]));
    assert!(infos[0].get("parent").is_none(), "a first flight has no parent");
}

#[wasm_bindgen_test(unsupported = test)]
fn a_branch_prefix_is_trained_on_once_through_its_parent() {
    // A person retries their own flight: the 40 shared steps count once.
    let parent = fly(Actor::Human, Actor::Human, usize::MAX);
    let mut retry = parent.clone();
    retry.rewards.truncate(BRANCH_AT + 5);
    retry.obs.truncate(BRANCH_AT + 5);
    retry.actions.truncate(BRANCH_AT + 5);
    retry.actors.truncate(BRANCH_AT + 5);
    retry.interventions.truncate(BRANCH_AT + 5);
    retry.policy_actions.truncate(BRANCH_AT + 5);
    retry.terminated = false;
    retry.truncated = true;
    let mut d = Demonstrations::new(ActionSpace::Discrete);
    d.push(parent.clone()).unwrap();
    retry.branch = Some(Branch { parent: d.episodes()[0].id, step: BRANCH_AT });
    d.push(retry).unwrap();
    assert_eq!(d.learnable_steps(), parent.len() + 5);
    assert_eq!(d.human_pairs().count(), parent.len() + 5);

    // The parent excluded, or left out of a selection: the prefix counts for the branch.
    let mut excluded = d.clone();
    excluded.set_included(0, false).unwrap();
    assert_eq!(excluded.learnable_steps(), BRANCH_AT + 5);
    let mut d2 = d.clone();
    d2.set_included(0, false).unwrap();
    let alone = d2.select(&Selection::default());
    assert_eq!((alone.len(), alone.episodes()[0].branch), (1, None), "a selection without the parent detaches");
    assert_eq!(alone.learnable_steps(), BRANCH_AT + 5);
    Demonstrations::from_safetensors(&alone.to_safetensors().unwrap()).expect("a selection stands alone");

    // Dropping the parent keeps the branch as a flight of its own.
    let mut dropped = d.clone();
    dropped.remove(0).unwrap();
    assert_eq!((dropped.len(), dropped.episodes()[0].branch), (1, None));
    assert_eq!(dropped.learnable_steps(), BRANCH_AT + 5);
}

#[wasm_bindgen_test(unsupported = test)]
fn left_out_steps_are_not_trained_on_and_counted() {
    let (mut d, person_steps) = policy_and_retry();
    d.leave_out(1, BRANCH_AT + 10, BRANCH_AT + 30).unwrap();
    d.leave_out(1, BRANCH_AT + 25, BRANCH_AT + 35).unwrap();
    assert_eq!(d.episodes()[1].leave_out, [StepRange { start: BRANCH_AT + 10, end: BRANCH_AT + 35 }], "joined");
    assert_eq!(d.learnable_steps(), person_steps - 25);
    let retry = d.episodes()[1].clone();
    assert!(d.learnable_pairs().all(|(o, _)| {
        let t = retry.obs.iter().position(|x| x == o).unwrap();
        !(BRANCH_AT + 10..BRANCH_AT + 35).contains(&t)
    }));
    // A stretch of the policy's own steps left out changes nothing: they were never learned.
    d.leave_out(0, 0, 20).unwrap();
    assert_eq!(d.learnable_steps(), person_steps - 25);
    d.keep_steps(1, BRANCH_AT + 20, BRANCH_AT + 40).unwrap();
    assert_eq!(d.episodes()[1].leave_out, [StepRange { start: BRANCH_AT + 10, end: BRANCH_AT + 20 }]);
    assert_eq!(d.learnable_steps(), person_steps - 10);
    assert_eq!(d.select(&Selection::default()).learnable_steps(), person_steps - 10, "the next run's count");
}

#[wasm_bindgen_test(unsupported = test)]
fn an_hg_dagger_round_from_a_retry_uses_exactly_its_person_steps() {
    let (d, person_steps) = policy_and_retry();
    let start = record_heuristic(&Config::default(), &[0]).unwrap();
    let config = DaggerConfig {
        expert: ExpertKind::Human,
        iterations: 1,
        updates_per_iteration: 20,
        ..DaggerConfig::default()
    };
    let mut dagger = Dagger::new(config.clone(), Config::default(), &start, 0).unwrap();
    while !dagger.train_for(1000).unwrap().finished {}
    let before = dagger.aggregate_len();
    let own = d.own_steps(1).unwrap();
    assert_eq!(own.episodes()[0].branch, None);
    assert_eq!(dagger.aggregate(&own).unwrap(), person_steps);
    assert_eq!(dagger.aggregate_len(), before + person_steps);

    // Exactly those steps: the same round on a flight holding only the person's steps gives the
    // same weights, and the whole retry (its policy prefix) too, while the parent adds nothing.
    let retry = &d.episodes()[1];
    let mut only_person = retry.clone();
    only_person.branch = None;
    only_person.leave_out = vec![StepRange { start: 0, end: BRANCH_AT }];
    let mut set = Demonstrations::new(ActionSpace::Discrete);
    set.push(only_person).unwrap();
    let mut twin = Dagger::new(config, Config::default(), &start, 0).unwrap();
    while !twin.train_for(1000).unwrap().finished {}
    assert_eq!(twin.aggregate(&set).unwrap(), person_steps);
    while !dagger.train_for(1000).unwrap().finished {}
    while !twin.train_for(1000).unwrap().finished {}
    assert_eq!(dagger.save().unwrap(), twin.save().unwrap());
    assert_eq!(dagger.aggregate(&d.own_steps(0).unwrap()).unwrap(), 0, "the policy's flight teaches nothing");
}

#[wasm_bindgen_test(unsupported = test)]
fn merging_renumbers_ids_and_keeps_the_links() {
    let (d, _) = policy_and_retry();
    let mut both = d.clone();
    both.merge(d.clone()).unwrap();
    let ids: Vec<u64> = both.episodes().iter().map(|e| e.id).collect();
    assert_eq!(ids, [1, 2, 3, 4]);
    assert_eq!(both.episodes()[3].branch.unwrap().parent, 3);
    assert_eq!(both.learnable_steps(), 2 * d.learnable_steps());
    Demonstrations::from_safetensors(&both.to_safetensors().unwrap()).unwrap();
}

// ---- bad input: a message, and nothing changed ----------------------------------------------

fn rewrite_infos(bytes: &[u8], edit: impl FnOnce(&mut Vec<serde_json::Value>)) -> Vec<u8> {
    let (_, header) = SafeTensors::read_metadata(bytes).unwrap();
    let mut meta: HashMap<String, String> = header.metadata().clone().unwrap();
    let file = SafeTensors::deserialize(bytes).unwrap();
    let mut infos: Vec<serde_json::Value> = serde_json::from_str(&meta["episodes"]).unwrap();
    edit(&mut infos);
    meta.insert("episodes".into(), serde_json::to_string(&infos).unwrap());
    let tensors: Vec<(String, safetensors::tensor::TensorView<'_>)> = file.tensors();
    safetensors::serialize(tensors, Some(meta)).unwrap()
}

fn message(bytes: &[u8]) -> String {
    Demonstrations::from_safetensors(bytes).expect_err("the file should be rejected").to_string()
}

#[wasm_bindgen_test(unsupported = test)]
fn bad_links_and_ranges_in_a_file_are_refused_with_a_message() {
    let (d, _) = policy_and_retry();
    let bytes = d.to_safetensors().unwrap();
    let missing = rewrite_infos(&bytes, |i| i[1]["parent"] = 99.into());
    assert!(message(&missing).contains("parent flight (id 99) is not in the set"), "{}", message(&missing));
    let past = rewrite_infos(&bytes, |i| i[1]["branch_step"] = 5000.into());
    assert!(message(&past).contains("past the end of its parent"), "{}", message(&past));
    let half = rewrite_infos(&bytes, |i| drop(i[1].as_object_mut().unwrap().remove("branch_step")));
    assert!(message(&half).contains("both `parent` and `branch_step`"), "{}", message(&half));
    let dup = rewrite_infos(&bytes, |i| i[1]["id"] = i[0]["id"].clone());
    assert!(message(&dup).contains("also flight 0's"), "{}", message(&dup));
    let inverted = rewrite_infos(&bytes, |i| i[0]["leave_out"] = serde_json::json!([[30, 10]]));
    assert!(message(&inverted).contains("leave-out range 30..10 is inverted"), "{}", message(&inverted));
    let out = rewrite_infos(&bytes, |i| i[0]["leave_out"] = serde_json::json!([[10, 100000]]));
    assert!(message(&out).contains("goes past the flight's"), "{}", message(&out));

    // A cycle: two flights of the same seed and prefix, each naming the other as its parent.
    let mut pair = Demonstrations::new(ActionSpace::Discrete);
    let a = fly(Actor::Policy, Actor::Human, BRANCH_AT);
    pair.push(a.clone()).unwrap();
    pair.push(a).unwrap();
    let cyclic = rewrite_infos(&pair.to_safetensors().unwrap(), |i| {
        i[0]["parent"] = i[1]["id"].clone();
        i[0]["branch_step"] = 10.into();
        i[1]["parent"] = i[0]["id"].clone();
        i[1]["branch_step"] = 10.into();
    });
    assert!(message(&cyclic).contains("cycle"), "{}", message(&cyclic));

    // A prefix that is not the parent's.
    let mut other = Demonstrations::new(ActionSpace::Discrete);
    other.push(fly(Actor::Policy, Actor::Policy, usize::MAX)).unwrap();
    other.push(fly(Actor::Human, Actor::Human, usize::MAX)).unwrap();
    let unrelated = rewrite_infos(&other.to_safetensors().unwrap(), |i| {
        i[1]["parent"] = i[0]["id"].clone();
        i[1]["branch_step"] = 30.into();
    });
    assert!(message(&unrelated).contains("differs from the parent's"), "{}", message(&unrelated));
}

#[wasm_bindgen_test(unsupported = test)]
fn bad_links_and_ranges_from_the_api_change_nothing() {
    let (mut d, _) = policy_and_retry();
    let before = d.clone();
    let len = d.episodes()[0].len();
    let errors = [
        d.set_branch(1, 99, 10).unwrap_err(),
        d.set_branch(1, 1, len + 1).unwrap_err(),
        d.set_branch(0, 2, 10).unwrap_err(), // the parent would become its own child's child
        d.leave_out(0, 30, 10).unwrap_err(),
        d.leave_out(0, 10, 10).unwrap_err(),
        d.leave_out(0, 0, len + 1).unwrap_err(),
        d.leave_out(5, 0, 1).unwrap_err(),
    ];
    assert!(matches!(errors[0], DemosError::BadLink { field: "parent", .. }), "{}", errors[0]);
    assert!(errors[2].to_string().contains("cycle"), "{}", errors[2]);
    assert!(errors[5].to_string().contains("past the flight's"), "{}", errors[5]);
    assert!(matches!(errors[6], DemosError::NoSuchEpisode(5)));
    assert_eq!(d, before);

    let mut orphan = d.episodes()[1].clone();
    orphan.branch = Some(Branch { parent: 77, step: BRANCH_AT });
    assert!(d.push(orphan).unwrap_err().to_string().contains("not in the set"));
    assert_eq!(d, before);
}

#[wasm_bindgen_test(unsupported = test)]
fn version_1_and_2_files_still_load_with_ids_in_file_order() {
    let fixture = Demonstrations::from_safetensors(include_bytes!("fixtures/il_expert5.safetensors")).unwrap();
    let ids: Vec<u64> = fixture.episodes().iter().map(|e| e.id).collect();
    assert_eq!(ids, (1..=fixture.len() as u64).collect::<Vec<_>>());
    assert!(fixture.episodes().iter().all(|e| e.branch.is_none() && e.leave_out.is_empty()));

    // A version 2 file: the same tensors, no ids, links or ranges in the metadata.
    let (d, _) = policy_and_retry();
    let mut plain = d.clone();
    plain.remove(0).unwrap();
    let v3 = plain.to_safetensors().unwrap();
    let v2 = {
        let stripped = rewrite_infos(&v3, |infos| {
            for i in infos {
                i.as_object_mut().unwrap().remove("id");
            }
        });
        let (_, header) = SafeTensors::read_metadata(&stripped).unwrap();
        let mut meta = header.metadata().clone().unwrap();
        meta.insert("version".into(), "2".into());
        let file = SafeTensors::deserialize(&stripped).unwrap();
        safetensors::serialize(file.tensors(), Some(meta)).unwrap()
    };
    let loaded = Demonstrations::from_safetensors(&v2).unwrap();
    assert_eq!(loaded.episodes()[0].id, 1);
    assert_eq!(loaded.episodes()[0].actors, plain.episodes()[0].actors);
    assert_eq!(loaded.learnable_steps(), plain.learnable_steps());
}
