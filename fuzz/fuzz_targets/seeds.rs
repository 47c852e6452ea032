//! Seed inputs written into the corpus at start-up, so that libFuzzer begins from valid files
//! (no corpus is kept in the repository).

use std::path::PathBuf;

/// Writes `make()`'s inputs into `$LUNAR_FUZZ_SEED_DIR` (set by `./build.sh fuzz` to the target's
/// corpus). libFuzzer reads its corpus after this initialisation, so they are its first inputs.
pub fn write(make: impl FnOnce() -> Vec<(String, Vec<u8>)>) {
    let Some(dir) = std::env::var_os("LUNAR_FUZZ_SEED_DIR").map(PathBuf::from) else {
        return;
    };
    std::fs::create_dir_all(&dir).expect("seed directory");
    for (name, bytes) in make() {
        std::fs::write(dir.join(format!("seed-{name}")), bytes).expect("write seed");
    }
}
