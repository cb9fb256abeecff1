//! Text over the scene: target labels and the legend (the rig's status is in the top bar).

use bevy::prelude::*;
use twin::board::TargetId;

use crate::scene::TargetMarker;

#[derive(Component)]
struct TargetLabel(TargetId);

/// Set while a panel covers the scene (the workbench's plots): the text over it hides.
#[derive(Resource, Default)]
pub struct SceneCovered(pub bool);

/// Text drawn over the scene.
#[derive(Component)]
struct OverScene;

pub(crate) fn plugin(app: &mut App) {
    app.init_resource::<SceneCovered>()
        .add_systems(Startup, spawn_hud)
        .add_systems(Update, (place_target_labels, hide_when_covered));
}

fn hide_when_covered(
    covered: Res<SceneCovered>,
    mut texts: Query<&mut Visibility, With<OverScene>>,
) {
    if !covered.is_changed() {
        return;
    }
    for mut v in &mut texts {
        *v = if covered.0 {
            Visibility::Hidden
        } else {
            Visibility::Inherited
        };
    }
}

fn spawn_hud(mut commands: Commands) {
    for target in TargetId::all() {
        commands.spawn((
            OverScene,
            TargetLabel(target),
            Text::new(target.to_string()),
            TextFont::from_font_size(15.0),
            TextColor(Color::WHITE),
            Node {
                position_type: PositionType::Absolute,
                ..default()
            },
        ));
    }
    commands.spawn((
        OverScene,
        Text::new("Reach a target and hold the tip on it for half a second.\nBlue: learn set   Orange: play set   Yellow: heading for   Green: done   Grey: not today\nLast trial's path: red, yellow, green as each step scored less or more like an expert\nCyan: the demonstration   Pink rings: where the score was lost most\nSimulated rig: arrows tilt, W/S insert and withdraw, Q/E roll"),
        TextFont::from_font_size(14.0),
        TextColor(Color::srgb(0.85, 0.88, 0.92)),
        BackgroundColor(Color::srgba(0.0, 0.0, 0.0, 0.65)),
        Node { position_type: PositionType::Absolute, right: Val::Px(12.0), bottom: Val::Px(10.0), padding: UiRect::all(Val::Px(6.0)), ..default() },
    ));
}

fn place_target_labels(
    camera: Query<(&Camera, &GlobalTransform)>,
    mut labels: Query<(&TargetLabel, &mut Node)>,
    markers: Query<(&TargetMarker, &GlobalTransform)>,
) {
    let Ok((camera, camera_transform)) = camera.single() else {
        return;
    };
    for (label, mut node) in &mut labels {
        let Some((_, marker)) = markers.iter().find(|(m, _)| m.0 == label.0) else {
            continue;
        };
        // Just outside the disc, radially, so the label never hides the target.
        let centre = marker.translation();
        let p = centre + Vec3::new(centre.x, 0.0, centre.z).normalize_or_zero() * 0.024;
        if let Ok(screen) = camera.world_to_viewport(camera_transform, p) {
            node.left = Val::Px(screen.x - 9.0);
            node.top = Val::Px(screen.y - 9.0);
        }
    }
}
