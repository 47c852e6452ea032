//! What the canvas needs to draw one frame, in world units (1 unit = `SCALE` = 30 px; y up).
//!
//! Reading it never touches the physics or the RNG, so drawing cannot change an episode —
//! Gymnasium's particles are left to the page, which can spawn them from `engines`.

use serde::{Deserialize, Serialize};

/// One engine that fired during the last step: where its impulse acted and in which direction,
/// so the page can draw a flame and spawn particles moving the opposite way.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EngineFiring {
    /// World point of the impulse.
    pub point: [f32; 2],
    /// The impulse applied to the hull (particles fly along its negation).
    pub impulse: [f32; 2],
    /// Throttle in [0.5, 1] (continuous) or 1 (discrete).
    pub power: f32,
}

/// Which engines fired during the last step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Engines {
    pub main: Option<EngineFiring>,
    /// The left orientation engine (action 1; pushes the craft right-to-left and turns it
    /// counter-clockwise).
    pub left: Option<EngineFiring>,
    /// The right orientation engine (action 3).
    pub right: Option<EngineFiring>,
}

/// A serialisable snapshot of the scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RenderState {
    /// World width and height (20 × 13.33); the viewport is 600 × 400 px.
    pub world_size: [f32; 2],
    /// Hull polygon, world coordinates, in the order of the spec's `LANDER_POLY`.
    pub hull: Vec<[f32; 2]>,
    /// Both leg boxes (legs[0] is the one on the hull's +x side), four corners each.
    pub legs: [Vec<[f32; 2]>; 2],
    /// Whether each leg touches the ground (the observation's last two entries).
    pub leg_contact: [bool; 2],
    /// The terrain polyline, 11 vertices from x = 0 to x = 20.
    pub terrain: Vec<[f32; 2]>,
    /// Flag poles stand at these x, from `pad_y` up 50 px, with yellow flags.
    pub pad_x: [f32; 2],
    pub pad_y: f32,
    pub engines: Engines,
    /// Wind force and turbulence torque applied in the last step, if any.
    pub wind: Option<[f32; 2]>,
    /// Steps since reset, and whether the episode has ended.
    pub step: u32,
    pub done: bool,
}
