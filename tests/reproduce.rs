//! A pretrained file is reproducible: `lunar pretrain` run again makes the same weights, bit for bit,
//! and the same header apart from what a clock or a command line says. Checked here for BC, the one
//! plan short enough for the test suite (the heuristic demonstrations are recorded by the same
//! run); the longer plans are checked by hand the same way (docs/pretrained.md).
//! Native only: training uses candle's matmul, whose summation order (and use of fused
//! multiply-add) differs in wasm, so a wasm run trains to other last bits.
#![cfg(not(target_arch = "wasm32"))]

use lunar_lab::nn::checkpoint::{Metadata, Reader};
use lunar_lab::pretrain::{self, Options, PRETRAIN_KEY};

const COMMITTED_BC: &[u8] = include_bytes!("../pretrained/bc.safetensors");

/// The training record without the keys that depend on the clock or on how the command was typed.
fn reproducible_record(metadata: &Metadata) -> serde_json::Value {
    let mut record: serde_json::Value = serde_json::from_str(&metadata[PRETRAIN_KEY]).unwrap();
    for key in ["train_time_s", "wall_time_s", "command"] {
        record.as_object_mut().unwrap().remove(key).expect("the record has the key");
    }
    // The code's commit names where a file came from, not what it holds.
    record.as_object_mut().unwrap().remove("source_commit");
    record
}

#[test]
fn retraining_bc_reproduces_the_committed_file() {
    let dir = std::env::temp_dir().join(format!("lunar-reproduce-{}", std::process::id()));
    let options = Options { only: Options::select(Some("bc")).unwrap(), out_dir: dir.clone(), command: "test".into(), commit: None };
    let result = pretrain::run(&options, &mut |_| {});
    let fresh = std::fs::read(dir.join("bc.safetensors"));
    let _ = std::fs::remove_dir_all(&dir);
    result.unwrap();
    let fresh = fresh.unwrap();

    let (old, new) = (Reader::new(COMMITTED_BC).unwrap(), Reader::new(&fresh).unwrap());
    assert_eq!(new.names(), old.names());
    for name in old.names() {
        let shape = old.shape(&name).unwrap();
        let (a, b) = (old.f32(&name, &shape).unwrap(), new.f32(&name, &shape).unwrap());
        let differing = a.iter().zip(&b).filter(|(x, y)| x.to_bits() != y.to_bits()).count();
        assert_eq!(differing, 0, "{name}: {differing} of {} values differ from the committed file", a.len());
    }
    let (old_meta, new_meta) = (old.metadata(), new.metadata());
    assert_eq!(new_meta.keys().collect::<Vec<_>>(), old_meta.keys().collect::<Vec<_>>());
    for (key, value) in old_meta {
        if key != PRETRAIN_KEY {
            assert_eq!(&new_meta[key], value, "header key `{key}`");
        }
    }
    assert_eq!(reproducible_record(new_meta), reproducible_record(old_meta));
}
