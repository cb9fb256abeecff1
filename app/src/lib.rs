//! The laparoscopy training station: Bevy plugins over the rig's crates (`twin`, `link`,
//! `identify`, `vision`), `learning` (the model bundle, scoring) and `records`. A library so
//! headless tests run the real plugins.
//!
//! - [`core`]: no window, no renderer: settings, the rig link, the models, practice sessions,
//!   demonstrations, the calibration workbench, vision (camera, segmenter, tip error), the
//!   records and the panels' background lookups. This is what the headless tests run.
//! - [`interface`]: the 3-D scene, the HUD, the egui panels, the keyboard hand and the smoke
//!   mode.

use bevy::prelude::*;

pub mod cli;
pub mod config;
pub mod contacts;
pub mod courses;
pub mod demonstration;
pub mod gates;
pub mod hand;
pub mod hud;
pub mod independent_trainees;
pub mod lab;
pub mod lookups;
pub mod models;
pub mod panels;
pub mod practice;
pub mod priority;
pub mod records;
pub mod rig_link;
pub mod scene;
pub mod scored_path;
pub mod session;
pub mod smoke;
pub mod synthetic_trainees;
pub mod trainee_report;
pub mod vision;
pub mod workbench;

/// Everything but the screen: what runs headless.
pub fn core(app: &mut App) {
    app.add_plugins((
        models::plugin,
        rig_link::plugin,
        session::plugin,
        demonstration::plugin,
        workbench::plugin,
        contacts::plugin,
        vision::plugin,
        records::plugin,
        lookups::plugin,
        courses::plugin,
    ));
}

/// What the trainee sees and touches.
pub fn interface(app: &mut App) {
    app.add_plugins((
        scene::plugin,
        scored_path::plugin,
        hud::plugin,
        hand::plugin,
        panels::plugin,
        smoke::plugin,
    ));
}
