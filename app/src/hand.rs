//! The hand on the simulated rig: arrow keys tilt the tool, W/S insert and withdraw, Q/E roll;
//! or the mouse: drag with the right button to tilt, the wheel to insert and withdraw.
//! (On the real rig the trainee moves the handle; these commands then do nothing harmful: the
//! control thread only forwards them in follow mode, through the rig's limiter.)

use bevy::input::mouse::{AccumulatedMouseMotion, AccumulatedMouseScroll};
use bevy::prelude::*;
use twin::joints::JointVector;

use crate::rig_link::RigLink;
use crate::session::HandCommand;

pub(crate) fn plugin(app: &mut App) {
    app.add_systems(Update, send_keyboard_hand);
}

fn keyboard_command(keys: &ButtonInput<KeyCode>) -> JointVector {
    let axis =
        |pos: KeyCode, neg: KeyCode| (keys.pressed(pos) as i32 - keys.pressed(neg) as i32) as f64;
    [
        0.25 * axis(KeyCode::ArrowUp, KeyCode::ArrowDown),
        0.25 * axis(KeyCode::ArrowLeft, KeyCode::ArrowRight),
        0.03 * axis(KeyCode::KeyS, KeyCode::KeyW),
        1.0 * axis(KeyCode::KeyE, KeyCode::KeyQ),
    ]
}

/// Right-button drag tilts (a pixel per frame is a slow tilt), the wheel inserts.
fn mouse_command(
    buttons: &ButtonInput<MouseButton>,
    motion: &AccumulatedMouseMotion,
    scroll: &AccumulatedMouseScroll,
) -> JointVector {
    let mut u = [0.0; 4];
    if buttons.pressed(MouseButton::Right) {
        u[0] = (-0.02 * motion.delta.y as f64).clamp(-0.4, 0.4);
        u[1] = (-0.02 * motion.delta.x as f64).clamp(-0.4, 0.4);
    }
    u[2] = (-0.01 * scroll.delta.y as f64).clamp(-0.05, 0.05);
    u
}

fn send_keyboard_hand(
    link: Option<Res<RigLink>>,
    keys: Res<ButtonInput<KeyCode>>,
    buttons: Res<ButtonInput<MouseButton>>,
    motion: Res<AccumulatedMouseMotion>,
    scroll: Res<AccumulatedMouseScroll>,
    mut hand: ResMut<HandCommand>,
) {
    if let Some(link) = link {
        let k = keyboard_command(&keys);
        let m = mouse_command(&buttons, &motion, &scroll);
        let u: JointVector = std::array::from_fn(|j| k[j] + m[j]);
        link.command(u);
        hand.0 = u;
    }
}
