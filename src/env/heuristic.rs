//! Gymnasium's built-in `heuristic(env, s)` controller (spec §6): the expert behind the
//! fidelity figures and the default demonstrator.
//!
//! The arithmetic is in f32 on purpose: in Gymnasium the observation is a float32 array and
//! numpy keeps the controller's intermediate values in float32.

use super::{Action, Obs};

/// The spec's PD controller: steer the angle toward a target that brings the craft over the pad,
/// hover down along `0.55 |x|`, and only damp the fall once a leg touches.
pub fn heuristic(obs: &Obs, continuous: bool) -> Action {
    let s = obs;
    let angle_targ = (s[0] * 0.5 + s[2] * 1.0).clamp(-0.4, 0.4);
    let hover_targ = 0.55 * s[0].abs();
    let mut angle_todo = (angle_targ - s[4]) * 0.5 - s[5] * 1.0;
    let mut hover_todo = (hover_targ - s[1]) * 0.5 - s[3] * 0.5;
    if s[6] != 0.0 || s[7] != 0.0 {
        angle_todo = 0.0;
        hover_todo = -s[3] * 0.5;
    }
    if continuous {
        Action::Continuous([
            (hover_todo * 20.0 - 1.0).clamp(-1.0, 1.0),
            (-angle_todo * 20.0).clamp(-1.0, 1.0),
        ])
    } else if hover_todo > angle_todo.abs() && hover_todo > 0.05 {
        Action::Discrete(2)
    } else if angle_todo < -0.05 {
        Action::Discrete(3)
    } else if angle_todo > 0.05 {
        Action::Discrete(1)
    } else {
        Action::Discrete(0)
    }
}
