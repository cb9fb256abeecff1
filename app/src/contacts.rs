//! Tool–board contacts (rapier): the tip is a small kinematic sensor that follows the rig's
//! measured joints, the board a fixed box whose top lies 1 mm below the target plane (both
//! shaped as [`twin::board::touches_board`], which the debrief counts from the control
//! samples). A contact is the tip pressing into the board; each one that begins during a
//! trial counts, every frame (the live count), where the debrief sees only touches that
//! last to a control sample.

use bevy::prelude::*;
use bevy_rapier3d::prelude::*;
use nalgebra::Vector3;
use twin::board::{BOARD_BELOW_TARGETS_M, BOARD_HALF_SIDE_M, TARGET_PLANE_Z, TIP_RADIUS_M};
use twin::kinematics::forward;

use crate::rig_link::RigStatus;
use crate::scene::to_bevy;
use crate::session::PracticeRun;

#[derive(Component)]
pub struct TipProbe;

#[derive(Component)]
pub struct BoardBody;

/// Contacts since the station started (the practice counts its own per trial).
#[derive(Resource, Default, Debug)]
pub struct ContactCount(pub u32);

pub(crate) fn plugin(app: &mut App) {
    app.add_plugins(RapierPhysicsPlugin::<NoUserData>::default())
        .init_resource::<ContactCount>()
        .add_systems(Startup, spawn_bodies)
        .add_systems(Update, (move_tip, count_contacts).chain());
}

fn spawn_bodies(mut commands: Commands) {
    let top = to_bevy(&Vector3::new(
        0.0,
        0.0,
        TARGET_PLANE_Z - BOARD_BELOW_TARGETS_M,
    ));
    commands.spawn((
        BoardBody,
        RigidBody::Fixed,
        Collider::cuboid(BOARD_HALF_SIDE_M as f32, 0.005, BOARD_HALF_SIDE_M as f32),
        Transform::from_translation(top - Vec3::Y * 0.005),
    ));
    commands.spawn((
        TipProbe,
        RigidBody::KinematicPositionBased,
        Collider::ball(TIP_RADIUS_M as f32),
        Sensor,
        ActiveEvents::COLLISION_EVENTS,
        ActiveCollisionTypes::default() | ActiveCollisionTypes::KINEMATIC_STATIC,
        Transform::from_translation(to_bevy(&forward(&twin::board::HOME))),
    ));
}

fn move_tip(status: Res<RigStatus>, mut tip: Query<&mut Transform, With<TipProbe>>) {
    for mut t in &mut tip {
        t.translation = to_bevy(&forward(&status.q));
    }
}

fn count_contacts(
    mut events: MessageReader<CollisionEvent>,
    mut count: ResMut<ContactCount>,
    run: Option<ResMut<PracticeRun>>,
) {
    let started = events
        .read()
        .filter(|e| matches!(e, CollisionEvent::Started(..)))
        .count();
    if started == 0 {
        return;
    }
    count.0 += started as u32;
    if let Some(mut run) = run {
        for _ in 0..started {
            run.practice.contact();
        }
    }
}
