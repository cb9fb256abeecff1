//! The 3-D scene: the training board with its twelve targets, the trocar, and the tool.
//!
//! The rig's world frame is z-up (rig-model.md §1); Bevy's is y-up. [`to_bevy`] is the only
//! place that converts.

use bevy::prelude::*;
use nalgebra::Vector3;
use twin::board::{TARGET_PLANE_Z, TargetId, TaskSet};
use twin::kinematics::{forward, shaft_direction};

use crate::config::StationConfig;
use crate::demonstration::Demonstration;
use crate::rig_link::RigStatus;
use crate::session::PracticeRun;

/// Target looks: in this session and still to do, done, the one being attempted, or not in
/// this session.
#[derive(Resource)]
struct TargetLooks {
    learn: Handle<StandardMaterial>,
    play: Handle<StandardMaterial>,
    done: Handle<StandardMaterial>,
    attempted: Handle<StandardMaterial>,
    inactive: Handle<StandardMaterial>,
}

/// Rig frame (x, y, z-up) to Bevy (x, y-up, z): a proper rotation, so handedness is kept.
pub fn to_bevy(v: &Vector3<f64>) -> Vec3 {
    Vec3::new(v.x as f32, v.z as f32, -v.y as f32)
}

/// Marks the tool's shaft; its transform follows the rig's measured joints.
#[derive(Component)]
pub struct ToolShaft;

#[derive(Component)]
pub struct ToolTip;

/// The translucent ghost tool that plays the demonstration.
#[derive(Component)]
pub struct GhostShaft;

/// A target disc on the board.
#[derive(Component)]
pub struct TargetMarker(pub TargetId);

pub const SHAFT_LENGTH: f32 = 0.45;

pub(crate) fn plugin(app: &mut App) {
    app.insert_resource(ClearColor(Color::srgb(0.09, 0.10, 0.12)))
        .insert_resource(GlobalAmbientLight {
            color: Color::WHITE,
            brightness: 300.0,
            ..default()
        })
        .add_systems(Startup, spawn_scene)
        .add_systems(
            Update,
            (
                follow_rig_pose,
                follow_demonstration,
                highlight_targets,
                draw_paths,
            ),
        );
}

fn spawn_scene(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
) {
    commands.spawn((
        Camera3d::default(),
        Transform::from_translation(to_bevy(&Vector3::new(0.0, -0.50, 0.16)))
            .looking_at(to_bevy(&Vector3::new(0.0, 0.0, -0.20)), Vec3::Y),
    ));
    commands.spawn((
        DirectionalLight {
            illuminance: 9000.0,
            shadow_maps_enabled: true,
            ..default()
        },
        Transform::from_xyz(0.3, 1.0, 0.5).looking_at(Vec3::ZERO, Vec3::Y),
    ));

    // The board, just under the target plane.
    let board_top = TARGET_PLANE_Z as f32 - 0.001;
    commands.spawn((
        Mesh3d(meshes.add(Cuboid::new(0.42, 0.01, 0.42))),
        MeshMaterial3d(materials.add(StandardMaterial {
            base_color: Color::srgb(0.80, 0.78, 0.72),
            perceptual_roughness: 0.9,
            ..default()
        })),
        Transform::from_xyz(0.0, board_top - 0.005, 0.0),
    ));

    let learn = materials.add(StandardMaterial {
        base_color: Color::srgb(0.15, 0.45, 0.85),
        ..default()
    });
    let play = materials.add(StandardMaterial {
        base_color: Color::srgb(0.90, 0.50, 0.10),
        ..default()
    });
    commands.insert_resource(TargetLooks {
        learn: learn.clone(),
        play: play.clone(),
        done: materials.add(StandardMaterial {
            base_color: Color::srgb(0.20, 0.75, 0.30),
            ..default()
        }),
        attempted: materials.add(StandardMaterial {
            base_color: Color::srgb(1.0, 0.95, 0.3),
            emissive: LinearRgba::rgb(0.6, 0.55, 0.1),
            ..default()
        }),
        inactive: materials.add(StandardMaterial {
            base_color: Color::srgb(0.55, 0.55, 0.55),
            ..default()
        }),
    });
    let disc = meshes.add(Cylinder::new(0.012, 0.002));
    for target in TargetId::all() {
        let material = if target.set() == TaskSet::Learn {
            learn.clone()
        } else {
            play.clone()
        };
        commands.spawn((
            TargetMarker(target),
            Mesh3d(disc.clone()),
            MeshMaterial3d(material),
            Transform::from_translation(to_bevy(&target.position())),
        ));
    }

    // The trocar at the fulcrum (the origin), a ring the shaft passes through.
    commands.spawn((
        Mesh3d(meshes.add(Torus::new(0.008, 0.014))),
        MeshMaterial3d(materials.add(StandardMaterial {
            base_color: Color::srgb(0.55, 0.55, 0.58),
            metallic: 0.6,
            ..default()
        })),
        Transform::IDENTITY,
    ));

    // The tool: a shaft whose lower end is the tip, and a bright tip marker.
    commands.spawn((
        ToolShaft,
        Mesh3d(meshes.add(Cylinder::new(0.0025, SHAFT_LENGTH))),
        MeshMaterial3d(materials.add(StandardMaterial {
            base_color: Color::srgb(0.25, 0.25, 0.27),
            metallic: 0.8,
            perceptual_roughness: 0.35,
            ..default()
        })),
        Transform::IDENTITY,
    ));
    commands.spawn((
        GhostShaft,
        Mesh3d(meshes.add(Cylinder::new(0.0035, SHAFT_LENGTH))),
        MeshMaterial3d(materials.add(StandardMaterial {
            base_color: Color::srgba(0.3, 0.9, 0.6, 0.35),
            alpha_mode: AlphaMode::Blend,
            ..default()
        })),
        Transform::IDENTITY,
        Visibility::Hidden,
    ));
    commands.spawn((
        ToolTip,
        Mesh3d(meshes.add(Sphere::new(0.004))),
        MeshMaterial3d(materials.add(StandardMaterial {
            base_color: Color::srgb(0.95, 0.15, 0.15),
            emissive: LinearRgba::rgb(0.6, 0.05, 0.05),
            ..default()
        })),
        Transform::IDENTITY,
    ));
}

/// Where a shaft with joints `q` sits (the cylinder's axis is +y; its centre half a length back
/// from the tip).
pub fn shaft_transform(q: &twin::joints::JointVector) -> Transform {
    let tip_pos = to_bevy(&forward(q));
    let dir = to_bevy(&shaft_direction(q[0], q[1])).normalize();
    Transform {
        translation: tip_pos - dir * (SHAFT_LENGTH / 2.0),
        rotation: Quat::from_rotation_arc(Vec3::Y, -dir) * Quat::from_rotation_y(q[3] as f32),
        ..default()
    }
}

/// Places the tool where the rig's joints put it.
fn follow_rig_pose(
    status: Res<RigStatus>,
    mut shaft: Query<&mut Transform, (With<ToolShaft>, Without<ToolTip>)>,
    mut tip: Query<&mut Transform, (With<ToolTip>, Without<ToolShaft>)>,
) {
    let q = status.q;
    for mut t in &mut shaft {
        *t = shaft_transform(&q);
    }
    for mut t in &mut tip {
        t.translation = to_bevy(&forward(&q));
    }
}

/// The ghost plays the demonstration; it is hidden when there is none.
fn follow_demonstration(
    demo: Option<Res<Demonstration>>,
    mut ghost: Query<(&mut Transform, &mut Visibility), With<GhostShaft>>,
) {
    for (mut t, mut visible) in &mut ghost {
        match &demo {
            Some(d) => {
                *t = shaft_transform(&d.pose());
                *visible = Visibility::Visible;
            }
            None => *visible = Visibility::Hidden,
        }
    }
}

/// Colours the targets by the session: the chosen set in its colour, the one being attempted
/// glowing, done ones green, the rest grey.
fn highlight_targets(
    looks: Option<Res<TargetLooks>>,
    config: Res<StationConfig>,
    run: Option<Res<PracticeRun>>,
    mut markers: Query<(&TargetMarker, &mut MeshMaterial3d<StandardMaterial>)>,
) {
    let Some(looks) = looks else { return };
    let chosen = config.tasks.targets().unwrap_or_default();
    let attempted = run
        .as_ref()
        .and_then(|r| r.practice.live())
        .and_then(|l| l.attempted);
    for (marker, mut material) in &mut markers {
        let t = marker.0;
        let look = if !chosen.contains(&t) {
            &looks.inactive
        } else if attempted == Some(t) {
            &looks.attempted
        } else if run
            .as_ref()
            .is_some_and(|r| !r.practice.remaining().contains(&t))
        {
            &looks.done
        } else if t.set() == TaskSet::Learn {
            &looks.learn
        } else {
            &looks.play
        };
        if material.0 != *look {
            material.0 = look.clone();
        }
    }
}

/// Paths are drawn 2 mm above the tip so the last centimetre, which runs along the board, is
/// not hidden in it.
fn lifted(p: &Vector3<f64>) -> Vec3 {
    to_bevy(&(p + Vector3::new(0.0, 0.0, 0.002)))
}

/// The trainee's path in the trial under way, white, against the demonstration's path for the
/// same target (or for the last trial's, whose scored path `scored_path.rs` draws), cyan.
fn draw_paths(
    mut gizmos: Gizmos,
    run: Option<Res<PracticeRun>>,
    demo: Option<Res<Demonstration>>,
    models: Res<crate::models::Models>,
    shown: Res<crate::scored_path::ShownTrial>,
    mut reference: Local<Option<(twin::board::TargetId, Vec<Vector3<f64>>)>>,
) {
    let mut target = None;
    if let Some(run) = &run {
        let path = run.practice.trial_path();
        if path.len() > 1 {
            gizmos.linestrip(path.iter().map(lifted), Color::srgb(0.95, 0.95, 0.95));
        }
        target = run.practice.live().and_then(|l| l.attempted);
    }
    // While a finished trial's scored path is shown (`scored_path.rs`), its demonstration
    // is beside it.
    if let Some(shown) = shown
        .0
        .as_ref()
        .and_then(|r| r.target.as_deref())
        .and_then(|t| t.parse().ok())
    {
        target = Some(shown);
    }
    // Cyan, apart from the scored path's red-to-green.
    let green = Color::srgb(0.35, 0.85, 1.0);
    if let Some(demo) = demo {
        gizmos.linestrip(demo.trajectory.tip_path().iter().map(lifted), green);
    } else if let Some(t) = target {
        if reference.as_ref().is_none_or(|(rt, _)| *rt != t) {
            *reference = crate::demonstration::demonstration_trajectory(&models, t)
                .ok()
                .map(|tr| (t, tr.tip_path()));
        }
        if let Some((_, path)) = reference.as_ref() {
            gizmos.linestrip(path.iter().map(lifted), green);
        }
    }
}
