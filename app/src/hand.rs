//! The hand on the simulated rig: arrow keys tilt the tool, W/S insert and withdraw, Q/E roll.
//! (On the real rig the trainee moves the handle; these commands then do nothing harmful: the
//! control thread only forwards them in follow mode, through the rig's limiter.)

use bevy::prelude::*;
use hardware::joints::JointVector;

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

fn send_keyboard_hand(
    link: Option<Res<RigLink>>,
    keys: Res<ButtonInput<KeyCode>>,
    mut hand: ResMut<HandCommand>,
) {
    if let Some(link) = link {
        let u = keyboard_command(&keys);
        link.command(u);
        hand.0 = u;
    }
}
