//! Where the score was lost, in the 3-D view: the last finished trial's tip path coloured
//! by the discriminator's score of each step (red 0, yellow 0.5, green 1: the scores the
//! trial's D_w averages, so nothing about the score changes, only what is shown of it), the
//! stretch that cost the most ringed and named beside it. The demonstration's path for the
//! same target is drawn by `scene.rs` beside it.
//!
//! The trial shown: the session's last one, else (before the first trial of a session) the
//! trainee's last recorded one. It stays until the next trial has moved the tip 2 cm, so it
//! never hides the path being made.

use bevy::prelude::*;
use nalgebra::Vector3;
use twin::board::CONTROL_PERIOD;
use twin::kinematics::forward;

use crate::config::StationConfig;
use crate::hud::SceneCovered;
use crate::lookups::Answers;
use crate::practice::TrialResult;
use crate::scene::to_bevy;
use crate::session::PracticeRun;

/// How far the next trial's tip moves before the last trial's path gives way to it.
const GIVE_WAY_M: f64 = 0.02;

/// The label naming the costliest stretch, beside it in the scene.
#[derive(Component)]
struct StretchLabel;

/// The trial whose scored path is shown this frame ([`shown_trial`], worked out once a frame
/// for the path, its label and the demonstration beside it).
#[derive(Resource, Default)]
pub struct ShownTrial(pub Option<TrialResult>);

pub(crate) fn plugin(app: &mut App) {
    app.init_resource::<ShownTrial>()
        .add_systems(Startup, spawn_label)
        .add_systems(
            Update,
            (pick_shown_trial, draw_scored_path, place_stretch_label).chain(),
        );
}

fn pick_shown_trial(
    run: Option<Res<PracticeRun>>,
    answers: Res<Answers>,
    config: Res<StationConfig>,
    mut shown: ResMut<ShownTrial>,
) {
    shown.0 = shown_trial(run.as_deref(), &answers, &config);
}

fn spawn_label(mut commands: Commands) {
    commands.spawn((
        StretchLabel,
        Text::new(""),
        TextFont::from_font_size(14.0),
        TextColor(Color::srgb(1.0, 0.55, 1.0)),
        BackgroundColor(Color::srgba(0.0, 0.0, 0.0, 0.6)),
        Node {
            position_type: PositionType::Absolute,
            padding: UiRect::all(Val::Px(3.0)),
            ..default()
        },
        Visibility::Hidden,
    ));
}

/// The trial whose path is shown, if any.
pub fn shown_trial(
    run: Option<&PracticeRun>,
    answers: &Answers,
    config: &StationConfig,
) -> Option<TrialResult> {
    if let Some(run) = run {
        let path = run.practice.trial_path();
        let moved = path
            .first()
            .zip(path.last())
            .is_some_and(|(a, b)| (a - b).norm() > GIVE_WAY_M);
        if moved && !run.ended {
            return None;
        }
        if let Some(last) = run.practice.results.last() {
            return Some(last.clone());
        }
    }
    match answers.history_of(&config.trainee) {
        Some(Ok(history)) => history.last().map(|(_, t)| t.clone()),
        _ => None,
    }
}

/// Red at 0, yellow at 0.5, green at 1.
pub fn score_colour(score: f64) -> Color {
    let s = score.clamp(0.0, 1.0) as f32;
    if s < 0.5 {
        Color::srgb(0.9, 0.15 + 1.5 * s, 0.1)
    } else {
        Color::srgb(0.9 - 1.4 * (s - 0.5), 0.9, 0.1 + 0.3 * (s - 0.5))
    }
}

/// The steps where the stretch begins and ends (within the path).
fn stretch_steps(
    d: &learning::debrief::TrialDebrief,
    stretch: &learning::debrief::Stretch,
) -> (usize, usize) {
    let step_of = |t: f64| ((t / CONTROL_PERIOD).round() as usize).min(d.positions.len() - 1);
    let (first, last) = (step_of(stretch.start_s), step_of(stretch.end_s));
    (first, last.max(first))
}

fn tip(q: &twin::joints::JointVector) -> Vector3<f64> {
    forward(q) + Vector3::new(0.0, 0.0, 0.003)
}

fn draw_scored_path(
    mut gizmos: Gizmos,
    shown: Res<ShownTrial>,
    covered: Res<SceneCovered>,
    mut label: Query<(&mut Text, &mut Visibility), With<StretchLabel>>,
) {
    let trial = shown.0.as_ref().filter(|_| !covered.0);
    let debrief = trial.and_then(|t| t.debrief.as_ref());
    let Some(d) = debrief.filter(|d| d.positions.len() > 1) else {
        if let Ok((_, mut v)) = label.single_mut() {
            *v = Visibility::Hidden;
        }
        return;
    };
    // Step k moves from positions[k] to positions[k + 1], scored step_scores[k].
    for (k, score) in d.step_scores.iter().enumerate() {
        let (Some(a), Some(b)) = (d.positions.get(k), d.positions.get(k + 1)) else {
            break;
        };
        let colour = score_colour(*score);
        gizmos.line(to_bevy(&tip(a)), to_bevy(&tip(b)), colour);
    }
    let Some(stretch) = &d.stretch else {
        if let Ok((_, mut v)) = label.single_mut() {
            *v = Visibility::Hidden;
        }
        return;
    };
    let (first, last) = stretch_steps(d, stretch);
    let ring = Color::srgb(1.0, 0.35, 1.0);
    // Rings at its ends and every third step between: the path's colours show through.
    for k in (first..=last).filter(|k| (k - first) % 3 == 0 || *k == last) {
        let p = to_bevy(&tip(&d.positions[k]));
        gizmos.sphere(Isometry3d::from_translation(p), 0.003, ring);
    }
    let middle = to_bevy(&tip(&d.positions[(first + last) / 2]));
    if let Ok((mut text, mut v)) = label.single_mut() {
        // The scene's font has no en dash.
        let words = format!("cost the most: {}", stretch.words.replace('–', "-"));
        if text.0 != words {
            text.0 = words;
        }
        *v = Visibility::Inherited;
    }
    // A short stem up from the stretch to where the label sits (`place_stretch_label`).
    gizmos.line(middle, middle + Vec3::Y * 0.02, ring);
}

fn place_stretch_label(
    camera: Query<(&Camera, &GlobalTransform), With<Camera3d>>,
    shown: Res<ShownTrial>,
    mut label: Query<&mut Node, With<StretchLabel>>,
) {
    let Ok((camera, at)) = camera.single() else {
        return;
    };
    let Some(trial) = &shown.0 else {
        return;
    };
    let Some(d) = trial.debrief.as_ref().filter(|d| d.positions.len() > 1) else {
        return;
    };
    let Some(stretch) = &d.stretch else { return };
    let (first, last) = stretch_steps(d, stretch);
    let top = to_bevy(&tip(&d.positions[(first + last) / 2])) + Vec3::Y * 0.02;
    if let (Ok(screen), Ok(mut node)) = (camera.world_to_viewport(at, top), label.single_mut()) {
        node.left = Val::Px(screen.x + 6.0);
        node.top = Val::Px(screen.y - 22.0);
    }
}
