//! The moon's surface: 11 chunks of smoothed random heights with a flat landing pad in the middle,
//! generated from the episode's RNG exactly as Gymnasium's `reset` does (spec §3.1).

use serde::{Deserialize, Serialize};

use super::{SCALE, VIEWPORT_H, VIEWPORT_W};
use crate::rng::Rng;

/// Number of terrain chunks (edges + 1 sample points).
pub const CHUNKS: usize = 11;

/// The terrain polyline and the pad.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Terrain {
    /// x of each polyline vertex: 0, 2, 4, …, 20.
    pub chunk_x: [f64; CHUNKS],
    /// y of each polyline vertex after smoothing.
    pub smooth_y: [f64; CHUNKS],
    /// Left end of the pad (8.0).
    pub helipad_x1: f64,
    /// Right end of the pad (12.0).
    pub helipad_x2: f64,
    /// Nominal pad height H/4, used by the observation. The pad surface itself is at
    /// 0.99 × this (the original smooths with 0.33, not 1/3).
    pub helipad_y: f64,
}

impl Terrain {
    /// Draws the 12 height samples from `rng` (one uniform in [0, H/2) each) and builds the
    /// terrain.
    pub fn generate(rng: &mut Rng) -> Terrain {
        let w = VIEWPORT_W / SCALE;
        let h = VIEWPORT_H / SCALE;
        let mut height = [0.0f64; CHUNKS + 1];
        for sample in height.iter_mut() {
            *sample = rng.uniform_f64(0.0, h / 2.0);
        }
        let chunk_x: [f64; CHUNKS] =
            core::array::from_fn(|i| w / (CHUNKS as f64 - 1.0) * i as f64);
        let helipad_x1 = chunk_x[CHUNKS / 2 - 1];
        let helipad_x2 = chunk_x[CHUNKS / 2 + 1];
        let helipad_y = h / 4.0;
        for sample in &mut height[CHUNKS / 2 - 2..=CHUNKS / 2 + 2] {
            *sample = helipad_y;
        }
        // For i = 0 the original reads height[-1], Python's last element: kept as is.
        let smooth_y: [f64; CHUNKS] = core::array::from_fn(|i| {
            let previous = if i == 0 { height[CHUNKS] } else { height[i - 1] };
            0.33 * (previous + height[i] + height[i + 1])
        });
        Terrain {
            chunk_x,
            smooth_y,
            helipad_x1,
            helipad_x2,
            helipad_y,
        }
    }
}
