//! The station's command line.

use std::path::PathBuf;

use bevy::prelude::*;
use clap::Parser;

#[derive(Parser, Debug, Clone, Resource, Default)]
#[command(
    name = "station",
    version,
    about = "Laparoscopy training station (simulated rig by default)"
)]
pub struct StationArgs {
    /// Serial port of a real rig (or of `rig sim-device`); overrides the saved choice.
    #[arg(long)]
    pub port: Option<String>,
    /// Where the settings live (default: the user's config directory).
    #[arg(long)]
    pub config_dir: Option<PathBuf>,
    /// Where sessions are recorded (default: the user's data directory).
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// Open on the practice page with a session started (for a trainee's kiosk).
    #[arg(long)]
    pub practise: bool,
    /// Open on the camera panel (the engineer checking vision).
    #[arg(long, conflicts_with = "practise")]
    pub camera: bool,
    /// Smoke mode: render this many frames, then exit.
    #[arg(long)]
    pub frames: Option<u32>,
    /// With --frames: write a screenshot of the last frame here (PNG).
    #[arg(long, requires = "frames")]
    pub screenshot: Option<PathBuf>,
}
