//! The station's settings, remembered between runs (the instructor's choices), and where it
//! keeps its files.
//!
//! `station.json` lives in the user's config directory, sessions in the data directory (both
//! from `directories`, overridable with `--config-dir` / `--data-dir` so tests and a clinic's
//! shared machine can put them elsewhere). A settings file that cannot be read is reported
//! with its line and column and the defaults are used; it is not overwritten until the
//! instructor saves.

use std::path::{Path, PathBuf};

use bevy::prelude::*;
use serde::{Deserialize, Serialize};
use twin::board::{TargetId, TaskSet};
use twin::error::{FileError, read_text, write_privately};

use crate::practice::Rules;

/// Which targets a session practises.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum TaskChoice {
    /// T0–T7.
    Learn,
    /// T8–T11.
    Play,
    /// Any list, e.g. `["T1", "T9"]`.
    Custom(Vec<String>),
}

impl TaskChoice {
    pub fn targets(&self) -> Result<Vec<TargetId>, String> {
        match self {
            TaskChoice::Learn => Ok(TaskSet::Learn.targets().to_vec()),
            TaskChoice::Play => Ok(TaskSet::Play.targets().to_vec()),
            TaskChoice::Custom(names) => {
                if names.is_empty() {
                    return Err("the custom task list is empty".into());
                }
                names.iter().map(|n| n.parse::<TargetId>()).collect()
            }
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum RigChoice {
    /// The in-process simulated rig (the default: the station runs without hardware).
    Simulated,
    /// A serial rig (or `rig sim-device`) on this port.
    Serial { port: String },
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum CameraChoice {
    /// Frames rendered from the twin (no camera needed).
    Synthetic,
    /// A camera device by index.
    Device { index: u32 },
}

#[derive(Resource, Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct StationConfig {
    pub trainee: String,
    pub tasks: TaskChoice,
    /// Free order (any remaining target next, recognised automatically) or the list's order.
    pub free_order: bool,
    pub rules: Rules,
    pub rig: RigChoice,
    pub camera: CameraChoice,
    /// The model bundle (default: the one shipped in assets/models/reach-bundle).
    pub bundle: Option<PathBuf>,
    /// What the next session is: practice, or a study's pre- or post-test (scored by eq. 7).
    pub phase: records::db::Phase,
    /// The trainee's study group (e.g. "station"); empty: not in a study. Stored in the
    /// records with the trainee's next trial.
    pub study_group: String,
    /// Run the camera and the segmenter (the camera panel, the tip error).
    pub vision: bool,
    /// The segmentation model, ours or a torchvision Mask R-CNN export (default: the one
    /// shipped in assets/models/segmenter.onnx).
    pub vision_model: Option<PathBuf>,
    /// The ONNX Runtime library (default: ORT_DYLIB_PATH, then /usr/local/lib).
    pub onnx_runtime: Option<PathBuf>,
    /// A lab's records server (`postgres://user:password@host/db`): every trial is still
    /// committed to this station's own file first, then pushed there in the background, and
    /// the review page reads every station's trials from it. `None`: this station alone.
    pub records_server: Option<String>,
    /// The lab's CA certificate (PEM) that the records server's certificate must be signed
    /// by; added to the address as its `sslrootcert` where the address names none. `None`:
    /// libpq's `~/.postgresql/root.crt`. (Every address is reached over TLS that checks the
    /// server's certificate and name unless it says `sslmode=…` itself: docs/lab.md.)
    pub records_ca: Option<PathBuf>,
    /// This station's name on the records server (default: the computer's host name).
    pub station_id: Option<String>,
    /// The lab view's CUSUM: the acceptable and unacceptable failure rates and how often a
    /// poor trainee may be called proficient.
    pub cusum: records::cusum::CusumSettings,
}

impl Default for StationConfig {
    fn default() -> Self {
        StationConfig {
            trainee: "trainee".into(),
            tasks: TaskChoice::Learn,
            free_order: true,
            rules: Rules::default(),
            rig: RigChoice::Simulated,
            camera: CameraChoice::Synthetic,
            bundle: None,
            phase: records::db::Phase::Practice,
            study_group: String::new(),
            vision: true,
            vision_model: None,
            onnx_runtime: None,
            records_server: None,
            records_ca: None,
            station_id: None,
            cusum: records::cusum::CusumSettings::default(),
        }
    }
}

impl StationConfig {
    /// The address this station reaches its records server at: `records_server` with the
    /// lab's CA (`records_ca`) as its `sslrootcert` where it names none; `None`: alone.
    pub fn records_address(&self) -> Option<String> {
        let url = self.records_server.as_deref()?.trim();
        if url.is_empty() {
            return None;
        }
        Some(match &self.records_ca {
            Some(ca) => {
                records::pg::with_address_setting(url, "sslrootcert", &ca.to_string_lossy())
            }
            None => url.to_string(),
        })
    }

    /// This station's name on a records server: the setting, else the host name.
    pub fn station_name(&self) -> String {
        self.station_id
            .clone()
            .filter(|s| !s.trim().is_empty())
            .or_else(|| {
                std::fs::read_to_string("/proc/sys/kernel/hostname")
                    .ok()
                    .map(|h| h.trim().to_string())
                    .filter(|h| !h.is_empty())
            })
            .unwrap_or_else(|| "station".into())
    }
}

/// Where the station reads and writes.
#[derive(Resource, Clone, Debug)]
pub struct Dirs {
    pub config: PathBuf,
    pub data: PathBuf,
}

impl Dirs {
    /// The user's directories, or the given overrides.
    pub fn resolve(config: Option<PathBuf>, data: Option<PathBuf>) -> Dirs {
        let project = directories::ProjectDirs::from("org", "lapsim", "station");
        let fallback = || PathBuf::from(".lapsim");
        Dirs {
            config: config.unwrap_or_else(|| {
                project
                    .as_ref()
                    .map(|p| p.config_dir().to_path_buf())
                    .unwrap_or_else(fallback)
            }),
            data: data.unwrap_or_else(|| {
                project
                    .as_ref()
                    .map(|p| p.data_dir().to_path_buf())
                    .unwrap_or_else(fallback)
            }),
        }
    }

    pub fn config_file(&self) -> PathBuf {
        self.config.join("station.json")
    }

    pub fn sessions(&self) -> PathBuf {
        self.data.join("sessions")
    }
}

/// Reads the settings; a missing file is the defaults, a bad one is the defaults and a reason.
pub fn load(path: &Path) -> (StationConfig, Option<String>) {
    if !path.exists() {
        return (StationConfig::default(), None);
    }
    let parsed = read_text(path).map_err(|e| e.to_string()).and_then(|text| {
        serde_json::from_str::<StationConfig>(&text).map_err(|e| {
            FileError::new(
                path,
                format!("line {}, column {}: {e}", e.line(), e.column()),
            )
            .to_string()
        })
    });
    match parsed {
        Ok(c) => (c, None),
        Err(why) => (
            StationConfig::default(),
            Some(format!("settings not loaded, using defaults: {why}")),
        ),
    }
}

pub fn save(path: &Path, config: &StationConfig) -> Result<(), FileError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)
            .map_err(|e| FileError::new(dir, format!("cannot create: {e}")))?;
    }
    let text = serde_json::to_string_pretty(config).expect("settings serialise");
    // Owner-only: the records server's address may carry its password.
    write_privately(path, text.as_bytes())
        .map_err(|e| FileError::new(path, format!("cannot write: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_round_trip_and_a_bad_file_names_its_place() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cfg/station.json");
        assert_eq!(load(&path), (StationConfig::default(), None));
        let chosen = StationConfig {
            trainee: "A. Resident".into(),
            tasks: TaskChoice::Custom(vec!["T1".into(), "T9".into()]),
            free_order: false,
            rig: RigChoice::Serial {
                port: "/dev/ttyUSB0".into(),
            },
            ..StationConfig::default()
        };
        save(&path, &chosen).unwrap();
        assert_eq!(load(&path), (chosen.clone(), None));
        assert_eq!(
            chosen.tasks.targets().unwrap(),
            vec![TargetId::new(1).unwrap(), TargetId::new(9).unwrap()]
        );
        std::fs::write(&path, "{\n  \"trainee\": \"x\",\n  \"colour\": 3\n}").unwrap();
        let (c, why) = load(&path);
        assert_eq!(c, StationConfig::default());
        let why = why.unwrap();
        assert!(
            why.contains("station.json") && why.contains("line 3") && why.contains("colour"),
            "{why}"
        );
        assert!(TaskChoice::Custom(vec!["T12".into()]).targets().is_err());
    }

    #[cfg(unix)]
    #[test]
    fn the_settings_file_is_its_owners_alone_and_the_ca_joins_the_address() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("station.json");
        // A file another tool left readable by all is replaced by an owner-only one.
        std::fs::write(&path, "{}").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let config = StationConfig {
            records_server: Some("postgres://room-2:s3cret@records.lab/lapsim".into()),
            records_ca: Some("/etc/lapsim/lab-ca.crt".into()),
            ..StationConfig::default()
        };
        save(&path, &config).unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "{mode:o}");
        assert_eq!(load(&path).0, config);
        assert_eq!(
            config.records_address().unwrap(),
            "postgres://room-2:s3cret@records.lab/lapsim?sslrootcert=/etc/lapsim/lab-ca.crt"
        );
        // One in the address wins; no server, no address.
        let own = StationConfig {
            records_server: Some("postgres://h/db?sslrootcert=/mine.crt".into()),
            ..config.clone()
        };
        assert_eq!(
            own.records_address().unwrap(),
            "postgres://h/db?sslrootcert=/mine.crt"
        );
        assert_eq!(StationConfig::default().records_address(), None);
    }
}
