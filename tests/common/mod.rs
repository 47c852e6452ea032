//! Pieces shared by the test files that compare native and wasm runs against fixtures written by
//! the native build (tests/env.rs for the heuristic, tests/determinism.rs for a trained agent).

/// One episode of a fixture: its return as an f32 and as that f32's bits, which is what the
/// builds compare (the decimal `return` is there for a human reading the file).
#[derive(serde::Serialize, serde::Deserialize, Debug, PartialEq)]
pub struct FixtureEpisode {
    pub seed: u64,
    pub return_bits: u32,
    #[serde(rename = "return")]
    pub ret: f32,
    pub len: u32,
}

impl FixtureEpisode {
    /// From a return summed in f64 (as `eval::evaluate` sums it), rounded to f32.
    pub fn new(seed: u64, ret: f64, len: u32) -> Self {
        let ret = ret as f32;
        Self { seed, return_bits: ret.to_bits(), ret, len }
    }
}
