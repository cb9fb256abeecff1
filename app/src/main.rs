//! `station`: the laparoscopy training station. Thin: settings, then the plugins.

use bevy::prelude::*;
use clap::Parser;
use station::cli::StationArgs;
use station::config::{self, Dirs, RigChoice};

fn main() -> AppExit {
    let mut args = StationArgs::parse();
    let dirs = Dirs::resolve(args.config_dir.clone(), args.data_dir.clone());
    if let Some(command) = args.command.take() {
        return match station::cli::run_command(command, args.records.as_deref(), &dirs) {
            0 => AppExit::Success,
            code => AppExit::from_code(code as u8),
        };
    }
    let (mut settings, problem) = config::load(&dirs.config_file());
    if let Some(why) = problem {
        eprintln!("station: {why}");
    }
    if let Some(port) = &args.port {
        settings.rig = RigChoice::Serial { port: port.clone() };
    }
    if let Some(records) = &args.records {
        if !records::db::Records::is_server_address(records) {
            eprintln!(
                "station: --records takes a lab's server (postgres://user:password@host/db); this station's own file is always {}",
                station::records::database_path(&dirs).display()
            );
            return AppExit::from_code(2);
        }
        settings.records_server = Some(records.clone());
    }
    let mut app = App::new();
    app.add_plugins(DefaultPlugins.set(WindowPlugin {
        primary_window: Some(Window {
            title: "Laparoscopy training station".into(),
            resolution: (1280, 800).into(),
            ..default()
        }),
        ..default()
    }));
    app.insert_resource(args)
        .insert_resource(dirs)
        .insert_resource(settings);
    app.add_plugins((station::core, station::interface));
    app.run()
}
