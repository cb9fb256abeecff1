//! The model bundle (GAIL generators and discriminator) the station uses. A missing or bad
//! bundle does not stop the station: practice runs with time-only scoring, demonstrations are
//! unavailable, and the panel says what is missing and where it looked.

use std::path::PathBuf;
use std::sync::Arc;

use bevy::prelude::*;
use learning::bundle::{self, Bundle};
use learning::scoring::Scorer;

use crate::config::StationConfig;

/// The shipped bundle, relative to the working directory or beside the executable.
pub const DEFAULT_BUNDLE: &str = "assets/models/reach-bundle";

#[derive(Resource, Default)]
pub struct Models {
    pub bundle: Option<Arc<Bundle>>,
    pub scorer: Option<Scorer>,
    /// What is missing, in words, when there is no bundle.
    pub problem: Option<String>,
}

/// Where to look for the bundle: the settings' choice, else the shipped one.
pub fn bundle_path(config: &StationConfig) -> PathBuf {
    match &config.bundle {
        Some(p) => p.clone(),
        None => shipped(DEFAULT_BUNDLE),
    }
}

/// A shipped asset: relative to the working directory, installed beside the executable, or
/// in the source tree this binary was built from (the first that exists).
pub fn shipped(relative: &str) -> PathBuf {
    let here = PathBuf::from(relative);
    if here.exists() {
        return here;
    }
    // Installed (the package puts assets under share/station), then the source tree this
    // binary was built from.
    let installed = std::env::current_exe().ok().and_then(|exe| {
        exe.parent()
            .map(|d| d.join("../share/station").join(relative))
    });
    let source = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(relative);
    installed
        .into_iter()
        .chain([source])
        .find(|p| p.exists())
        .unwrap_or(here)
}

/// The shipped bundle, for the tests that check what it finds.
#[cfg(test)]
pub(crate) fn shipped_bundle() -> Bundle {
    bundle::load(&shipped(DEFAULT_BUNDLE)).expect("the shipped bundle loads")
}

/// The shipped bundle's scorer (see [`shipped_bundle`]).
#[cfg(test)]
pub(crate) fn shipped_scorer() -> Scorer {
    Scorer::new(&shipped_bundle().discriminator)
}

pub fn load(config: &StationConfig) -> Models {
    let path = bundle_path(config);
    match bundle::load(&path) {
        Ok(b) => Models {
            scorer: Some(Scorer::new(&b.discriminator)),
            bundle: Some(Arc::new(b)),
            problem: None,
        },
        Err(e) => Models {
            bundle: None,
            scorer: None,
            problem: Some(format!(
                "no model bundle ({e}); practice is scored on time only and demonstrations are unavailable"
            )),
        },
    }
}

pub(crate) fn plugin(app: &mut App) {
    app.add_systems(PreStartup, load_models);
}

fn load_models(mut commands: Commands, config: Res<StationConfig>, existing: Option<Res<Models>>) {
    if existing.is_none() {
        commands.insert_resource(load(&config));
    }
}
