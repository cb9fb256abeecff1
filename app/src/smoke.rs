//! Smoke mode (`--frames N [--screenshot F.png] [--report-json F.json]`): render N frames in
//! a real window, save a screenshot of the last one, write the health report, exit. The test
//! suite runs it under Xvfb.

use bevy::prelude::*;
use bevy::render::view::screenshot::{Screenshot, ScreenshotCaptured, save_to_disk};

use crate::cli::StationArgs;
use crate::rig_link::{RigLink, RigStatus};

/// Frames the station has drawn (every mode counts them; smoke mode stops at its limit).
#[derive(Resource, Default)]
pub struct FramesRendered(pub u32);

/// How the station and the rig's control loop kept up: the `--report-json` document.
pub fn health_report(frames: u32, status: &RigStatus, link: Option<&RigLink>) -> serde_json::Value {
    let (timing, priority) = link.map(|l| l.control()).unwrap_or_default();
    serde_json::json!({
        "frames": frames,
        "watchdog_trips": status.watchdog_trips,
        "faults": status.faults_seen,
        "control_period_ms": {
            "mean": timing.mean_ms(),
            "p99": timing.p99_ms(),
            "max": timing.max_ms(),
            "max_work": timing.max_work_ms(),
            "max_late_wake": timing.max_late_wake_ms(),
        },
        "control_periods": timing.count(),
        "control_priority": priority,
    })
}

pub(crate) fn plugin(app: &mut App) {
    app.init_resource::<FramesRendered>()
        .add_systems(Last, count_frames);
}

#[allow(clippy::too_many_arguments)]
fn count_frames(
    mut commands: Commands,
    args: Res<StationArgs>,
    mut frames: ResMut<FramesRendered>,
    mut done: Local<bool>,
    mut idle_frames: Local<u32>,
    status: Res<RigStatus>,
    link: Option<Res<RigLink>>,
    bench: Res<crate::workbench::Workbench>,
    answers: Res<crate::lookups::Answers>,
    mut exit: MessageWriter<AppExit>,
) {
    frames.0 += 1;
    let Some(limit) = args.frames else { return };
    // The last frame waits for the panels' lookups and, with --workbench, for the workbench's
    // work, so that the screenshot shows what they found.
    let working = answers.pending > 0
        || ((!args.workbench.is_empty() || args.browse)
            && (bench.busy.is_some() || bench.diagnose_on_load || bench.dialog_open()));
    // A plot sizes its axes from the frame before: a few idle frames let new plots settle.
    *idle_frames = if working { 0 } else { *idle_frames + 1 };
    if *done || frames.0 < limit || *idle_frames < 4 {
        return;
    }
    *done = true;
    if let Some(path) = &args.report_json {
        let report = health_report(frames.0, &status, link.as_deref());
        if let Err(e) = twin::error::write_text(path, &format!("{report:#}\n")) {
            error!("{e}");
        }
    }
    match &args.screenshot {
        Some(path) => {
            commands
                .spawn(Screenshot::primary_window())
                .observe(save_to_disk(path.clone()))
                .observe(
                    |_: On<ScreenshotCaptured>, mut exit: MessageWriter<AppExit>| {
                        exit.write(AppExit::Success);
                    },
                );
        }
        None => {
            exit.write(AppExit::Success);
        }
    }
}
