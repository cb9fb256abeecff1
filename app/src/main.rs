//! `station`: the laparoscopy training station. Thin: plugins over `hardware` (and later
//! `learning`); each plugin lives in its own file.

mod hud;
mod rig_link;
mod scene;
mod smoke;

use bevy::prelude::*;
use clap::Parser;

#[derive(Parser, Debug, Clone, Resource)]
#[command(
    name = "station",
    version,
    about = "Laparoscopy training station (simulated rig by default)"
)]
pub struct StationArgs {
    /// Serial port of a real rig (or of `rig sim-device`); the in-process simulated rig when absent.
    #[arg(long)]
    pub port: Option<String>,
    /// Smoke mode: render this many frames, then exit.
    #[arg(long)]
    pub frames: Option<u32>,
    /// With --frames: write a screenshot of the last frame here (PNG).
    #[arg(long, requires = "frames")]
    pub screenshot: Option<std::path::PathBuf>,
}

fn main() -> AppExit {
    let args = StationArgs::parse();
    let mut app = App::new();
    app.add_plugins(DefaultPlugins.set(WindowPlugin {
        primary_window: Some(Window {
            title: "Laparoscopy training station".into(),
            resolution: (1280, 800).into(),
            ..default()
        }),
        ..default()
    }));
    app.insert_resource(args);
    app.add_plugins((scene::plugin, rig_link::plugin, hud::plugin, smoke::plugin));
    app.run()
}
