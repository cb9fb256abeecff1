//! Units of work: one share of a protocol's independent jobs, run alone (one task of a
//! cluster's job array), written as one file into a shared directory; and the checks every
//! merge makes before it assembles units (one protocol, each unit once with exactly its share,
//! none missing), so that no merge writes a partial result.

use std::path::{Path, PathBuf};

use learning::TrainError;
use serde::de::DeserializeOwned;
use twin::error::FileError;

/// Which share of a protocol one machine runs: job `j` belongs to unit `j mod count`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Unit {
    pub index: usize,
    pub count: usize,
}

impl Unit {
    pub fn new(index: usize, count: usize) -> Result<Unit, TrainError> {
        if count == 0 || index >= count {
            return Err(TrainError::Input(format!(
                "--unit {index} --units {count}: the unit must be one of 0..{count}"
            )));
        }
        Ok(Unit { index, count })
    }

    /// `PREFIX-unit-I-of-N.json`.
    pub fn file_name(self, prefix: &str) -> String {
        format!("{prefix}-unit-{}-of-{}.json", self.index, self.count)
    }

    /// This unit's share of `all`, in order.
    pub fn share<J: Clone>(self, all: &[J]) -> Vec<J> {
        all.iter()
            .enumerate()
            .filter(|(j, _)| j % self.count == self.index)
            .map(|(_, job)| job.clone())
            .collect()
    }

    /// The unit `job` belongs to among `count` (0 for a job not in `all`).
    pub fn of_job<J: PartialEq>(all: &[J], job: &J, count: usize) -> usize {
        all.iter().position(|j| j == job).map_or(0, |j| j % count)
    }
}

/// What a unit file says about itself, for the merge's checks.
pub struct Stamp<J> {
    /// The protocol's fingerprint: units of different protocols never merge.
    pub protocol: String,
    /// The protocol in words, for the messages.
    pub described: String,
    pub unit: usize,
    pub units: usize,
    /// Every job of the protocol, in order.
    pub jobs: Vec<J>,
    /// The jobs this unit ran, in order.
    pub done: Vec<J>,
}

pub trait UnitFile {
    type Job: PartialEq + Clone;
    fn stamp(&self) -> Stamp<Self::Job>;
}

/// Which command's units a merge reads, for its messages.
pub struct Kind {
    /// The file names' prefix: `PREFIX-unit-I-of-N.json`.
    pub prefix: &'static str,
    /// The command that writes a unit, as a user types it (`train fig6`).
    pub command: &'static str,
    /// What the merge would write (`table`, `bundle`), for "no partial … is written".
    pub output: &'static str,
}

/// The unit files of `kind` in `dir` (sorted by name), read and parsed; a file that is not one
/// is named with its line and column.
pub fn read<U: DeserializeOwned>(dir: &Path, kind: &Kind) -> Result<Vec<(PathBuf, U)>, TrainError> {
    let entries =
        std::fs::read_dir(dir).map_err(|e| FileError::new(dir, format!("cannot read: {e}")))?;
    let start = format!("{}-unit-", kind.prefix);
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with(&start) && n.ends_with(".json"))
        })
        .collect();
    paths.sort();
    let mut units = Vec::new();
    for p in paths {
        let text = std::fs::read_to_string(&p)
            .map_err(|e| FileError::new(&p, format!("cannot read: {e}")))?;
        let unit: U = serde_json::from_str(&text).map_err(|e| {
            FileError::new(
                &p,
                format!(
                    "not a unit of {} (line {}, column {}): {e}",
                    kind.command,
                    e.line(),
                    e.column()
                ),
            )
        })?;
        units.push((p, unit));
    }
    Ok(units)
}

/// Checks that `units` (as [`read`] gives them) make one whole protocol: one protocol split one
/// way, each unit once and holding exactly its share of the jobs, none missing. Returns them
/// in unit order.
pub fn check_whole<U: UnitFile>(
    dir: &Path,
    kind: &Kind,
    units: Vec<(PathBuf, U)>,
) -> Result<Vec<U>, TrainError> {
    let stamps: Vec<Stamp<U::Job>> = units.iter().map(|(_, u)| u.stamp()).collect();
    let Some(first) = stamps.first() else {
        return Err(TrainError::Input(format!(
            "{}: no unit files ({}-unit-I-of-N.json) to merge",
            dir.display(),
            kind.prefix
        )));
    };
    let first_path = &units[0].0;
    for ((p, _), s) in units.iter().zip(&stamps).skip(1) {
        if s.protocol != first.protocol || s.units != first.units || s.jobs != first.jobs {
            return Err(TrainError::Input(format!(
                "{} is a unit of another protocol ({}, {} units, protocol {}) than {} ({}, {} units, protocol {}): refusing to merge them",
                p.display(),
                s.described,
                s.units,
                s.protocol,
                first_path.display(),
                first.described,
                first.units,
                first.protocol
            )));
        }
    }
    let count = first.units;
    let mut by_index: Vec<Option<U>> = (0..count).map(|_| None).collect();
    for ((p, u), s) in units.into_iter().zip(&stamps) {
        let unit = Unit::new(s.unit, count)?;
        if by_index[s.unit].is_some() {
            return Err(TrainError::Input(format!(
                "{}: unit {} of {count} is there twice",
                p.display(),
                s.unit
            )));
        }
        if s.done != unit.share(&s.jobs) {
            return Err(TrainError::Input(format!(
                "{}: unit {} of {count} holds other jobs than its share of the protocol",
                p.display(),
                s.unit
            )));
        }
        by_index[s.unit] = Some(u);
    }
    let missing: Vec<String> = (0..count)
        .filter(|&i| by_index[i].is_none())
        .map(|i| i.to_string())
        .collect();
    if !missing.is_empty() {
        return Err(TrainError::Input(format!(
            "{}: unit{} {} of {count} missing (failed, or not run yet: {} --unit I --units {count}); no partial {} is written",
            dir.display(),
            if missing.len() > 1 { "s" } else { "" },
            missing.join(", "),
            kind.command,
            kind.output,
        )));
    }
    Ok(by_index.into_iter().flatten().collect())
}

/// Writes `text` as `dir/name`, whole or not at all (written beside, then renamed).
pub fn write(dir: &Path, name: &str, text: &str) -> Result<PathBuf, TrainError> {
    std::fs::create_dir_all(dir).map_err(|e| FileError::new(dir, format!("cannot create: {e}")))?;
    let mut written = Vec::new();
    plots::put(dir, name, text, &mut written)?;
    Ok(written.remove(0))
}
