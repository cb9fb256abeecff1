//! `calibration-history.jsonl`: one line per model revision that `rig calibrate fit --out`
//! writes, beside the model file. One typed record, written by [`append`] and read by
//! [`read`]; the report plots the error falling revision by revision from it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use identify::Comparison;
use serde::{Deserialize, Serialize};
use twin::error::FileError;

/// The file's name, in the directory of the models it records.
pub const FILE_NAME: &str = "calibration-history.jsonl";

/// One model revision: what changed, on what data, and the validation error it reached.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Revision {
    /// 1 for the first line of the file, counting up.
    pub revision: usize,
    /// The model file this revision was written to.
    pub model: String,
    /// The recording the fit estimated on.
    pub data: String,
    /// The recording it was validated on, when another one.
    pub validated_on: Option<String>,
    /// Effects added and removed, as `effect:joint`.
    pub added: Vec<String>,
    pub removed: Vec<String>,
    pub validation: Validation,
}

/// The validation error of a revision (as `--json` prints a comparison).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Validation {
    /// Per joint the recording holds, joint units.
    pub rmse: BTreeMap<String, f64>,
    /// Per joint, 100·(1 − NRMSE).
    pub fit_percent: BTreeMap<String, f64>,
    /// Of the tool tip, mm; `None` when the recording lacks a joint that moves the tip.
    pub tip_rmse_mm: Option<f64>,
    pub joints: Vec<String>,
}

impl Validation {
    pub fn of(c: &Comparison) -> Self {
        let per_joint = |v: &[f64]| {
            c.joints()
                .map(|j| (j.name().to_string(), v[j.index()]))
                .collect()
        };
        Validation {
            rmse: per_joint(&c.rmse),
            fit_percent: per_joint(&c.fit_percent),
            tip_rmse_mm: c.tip_rmse_mm,
            joints: c.joints().map(|j| j.name().to_string()).collect(),
        }
    }
}

/// The history beside `model_file` (in its directory).
pub fn path_beside(model_file: &Path) -> PathBuf {
    model_file
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .join(FILE_NAME)
}

/// What a new revision records; its number is the next one of the file.
pub struct NewRevision<'a> {
    pub model: &'a Path,
    pub data: &'a Path,
    pub validated_on: Option<&'a Path>,
    pub added: &'a [String],
    pub removed: &'a [String],
    pub after: &'a Comparison,
}

/// Appends one revision to the history beside the model, and returns it. An unreadable
/// history is an error naming its line, and nothing is appended to it.
pub fn append(new: &NewRevision<'_>) -> Result<Revision, FileError> {
    use std::io::Write;
    let path = path_beside(new.model);
    let earlier = if path.exists() {
        read(&path)?
    } else {
        Vec::new()
    };
    let record = Revision {
        revision: earlier.len() + 1,
        model: new.model.display().to_string(),
        data: new.data.display().to_string(),
        validated_on: new.validated_on.map(|v| v.display().to_string()),
        added: new.added.to_vec(),
        removed: new.removed.to_vec(),
        validation: Validation::of(new.after),
    };
    let line = serde_json::to_string(&record)
        .map_err(|e| FileError::new(&path, format!("cannot encode the revision: {e}")))?;
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(|e| FileError::new(&path, format!("cannot open: {e}")))?;
    // One write of the whole line, so a reader never sees half a record.
    f.write_all(format!("{line}\n").as_bytes())
        .map_err(|e| FileError::new(&path, format!("cannot write: {e}")))?;
    Ok(record)
}

/// Every revision of a history file, oldest first. A line that is not a revision is an error
/// naming its line and column.
pub fn read(path: &Path) -> Result<Vec<Revision>, FileError> {
    let text = twin::error::read_text(path)?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str::<Revision>(l).map_err(|e| {
                FileError::new(path, format!("not a model revision: {e}"))
                    .at_line(i + 1)
                    .at_column(e.column())
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use identify::{Split, compare, standard_excitation};
    use twin::actuator::ActuatorModel;
    use twin::measurement::Measurement;

    fn comparison() -> Comparison {
        let model = ActuatorModel::nominal();
        let commands = standard_excitation(3.0, 0.01);
        let m = Measurement::simulated(&model, Default::default(), commands, 0.01, None);
        compare(&model, &m, &Split::default_for(m.len()))
    }

    #[test]
    fn a_revision_written_is_the_revision_read_and_numbers_count_up() {
        let dir = tempfile::tempdir().unwrap();
        let model = dir.path().join("rev.toml");
        let c = comparison();
        let added = vec!["coulomb:yaw".to_string()];
        let new = NewRevision {
            model: &model,
            data: Path::new("meas.csv"),
            validated_on: None,
            added: &added,
            removed: &[],
            after: &c,
        };
        let first = append(&new).unwrap();
        let second = append(&new).unwrap();
        assert_eq!((first.revision, second.revision), (1, 2));
        let read_back = read(&path_beside(&model)).unwrap();
        assert_eq!(read_back, vec![first, second]);
        assert_eq!(read_back[0].validation.tip_rmse_mm, c.tip_rmse_mm);
        assert_eq!(read_back[0].validation.joints.len(), c.joints().count());
    }

    #[test]
    fn a_damaged_line_is_an_error_naming_it_and_nothing_is_appended() {
        let dir = tempfile::tempdir().unwrap();
        let model = dir.path().join("rev.toml");
        let path = path_beside(&model);
        std::fs::write(&path, "\n{\"revision\": 1}\n").unwrap();
        let e = read(&path).unwrap_err();
        assert_eq!(e.line, Some(2), "{e}");
        assert!(e.to_string().contains("not a model revision"), "{e}");
        let c = comparison();
        let new = NewRevision {
            model: &model,
            data: Path::new("meas.csv"),
            validated_on: None,
            added: &[],
            removed: &[],
            after: &c,
        };
        assert!(append(&new).is_err());
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "\n{\"revision\": 1}\n"
        );
    }
}
