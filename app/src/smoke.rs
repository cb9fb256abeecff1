//! Smoke mode (`--frames N [--screenshot F.png]`): render N frames in a real window, save a
//! screenshot of the last one, exit. The test suite runs it under Xvfb.

use bevy::prelude::*;
use bevy::render::view::screenshot::{Screenshot, ScreenshotCaptured, save_to_disk};

use crate::cli::StationArgs;

#[derive(Resource, Default)]
struct FramesRendered(u32);

pub(crate) fn plugin(app: &mut App) {
    app.init_resource::<FramesRendered>()
        .add_systems(Last, count_frames);
}

fn count_frames(
    mut commands: Commands,
    args: Res<StationArgs>,
    mut frames: ResMut<FramesRendered>,
    mut exit: MessageWriter<AppExit>,
) {
    let Some(limit) = args.frames else { return };
    frames.0 += 1;
    if frames.0 != limit {
        return;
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
