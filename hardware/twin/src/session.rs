//! Session recordings: what the station writes while a trainee practises, one JSON object per
//! line, flushed line by line so that a crash loses at most the line being written.
//!
//! ```text
//! {"format":"lapsim-session","version":1,"period":0.02,"rig":"...","trainee":"..."}
//! {"t":0.0,"u":[...4],"q":[...4],"grip":0.0}
//! {"event":"trial_start","t":1.2,"detail":"T3"}
//! ```
//!
//! [`SessionRecording::to_measurement`] converts the samples to the measurement format without
//! loss (`rig export`): `t`, `u_*`, `q_*`, and `grip` as an extra column.

use std::io::{BufRead, Write};
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::FileError;
use crate::joints::JointVector;
use crate::measurement::Measurement;

pub const SESSION_FORMAT: &str = "lapsim-session";
pub const SESSION_VERSION: u32 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionHeader {
    pub format: String,
    pub version: u32,
    /// Sample period, seconds.
    pub period: f64,
    pub rig: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trainee: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub started: Option<String>,
}

impl SessionHeader {
    pub fn new(period: f64, rig: impl Into<String>) -> Self {
        SessionHeader {
            format: SESSION_FORMAT.into(),
            version: SESSION_VERSION,
            period,
            rig: rig.into(),
            trainee: None,
            started: None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SessionSample {
    pub t: f64,
    pub u: JointVector,
    pub q: JointVector,
    #[serde(default)]
    pub grip: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionEvent {
    pub event: String,
    pub t: f64,
    #[serde(default)]
    pub detail: String,
}

#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum Line {
    Sample(SessionSample),
    Event(SessionEvent),
}

/// Appends to a session file as the session happens.
pub struct SessionWriter {
    file: std::io::BufWriter<std::fs::File>,
}

impl SessionWriter {
    /// Creates the file; refuses to overwrite an existing recording.
    pub fn create(path: &Path, header: &SessionHeader) -> std::io::Result<Self> {
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)?;
        let mut w = SessionWriter {
            file: std::io::BufWriter::new(file),
        };
        w.line(&serde_json::to_string(header).expect("serialisable"))?;
        Ok(w)
    }

    fn line(&mut self, json: &str) -> std::io::Result<()> {
        self.file.write_all(json.as_bytes())?;
        self.file.write_all(b"\n")?;
        self.file.flush()
    }

    pub fn sample(&mut self, s: &SessionSample) -> std::io::Result<()> {
        self.line(&serde_json::to_string(&Line::Sample(*s)).expect("serialisable"))
    }

    pub fn event(&mut self, e: &SessionEvent) -> std::io::Result<()> {
        self.line(&serde_json::to_string(&Line::Event(e.clone())).expect("serialisable"))
    }

    /// Flushes to disk (the OS cache is not enough for a power cut).
    pub fn sync(&mut self) -> std::io::Result<()> {
        self.file.flush()?;
        self.file.get_ref().sync_data()
    }
}

/// A session file read back.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionRecording {
    pub header: SessionHeader,
    pub samples: Vec<SessionSample>,
    pub events: Vec<SessionEvent>,
    /// The last line was cut off (the station stopped while writing it) and was left out.
    pub truncated: bool,
}

impl SessionRecording {
    pub fn load(path: &Path) -> Result<Self, FileError> {
        let file = std::fs::File::open(path)
            .map_err(|e| FileError::new(path, format!("cannot read: {e}")))?;
        let lines: Vec<String> = std::io::BufReader::new(file)
            .lines()
            .collect::<Result<_, _>>()
            .map_err(|e| FileError::new(path, format!("cannot read: {e}")))?;
        let header_line = lines
            .first()
            .ok_or_else(|| FileError::new(path, "empty file: no header line"))?;
        let header: SessionHeader = serde_json::from_str(header_line).map_err(|e| {
            FileError::new(path, format!("bad header: {e}"))
                .at_line(1)
                .at_column(e.column())
        })?;
        if header.format != SESSION_FORMAT || header.version != SESSION_VERSION {
            return Err(FileError::new(
                path,
                format!("not a {SESSION_FORMAT} v{SESSION_VERSION} file"),
            )
            .at_line(1)
            .field("format"));
        }
        let mut rec = SessionRecording {
            header,
            samples: Vec::new(),
            events: Vec::new(),
            truncated: false,
        };
        let last = lines.len() - 1;
        for (i, text) in lines.iter().enumerate().skip(1) {
            if text.trim().is_empty() {
                continue;
            }
            match serde_json::from_str::<Line>(text) {
                Ok(Line::Sample(s)) => rec.samples.push(s),
                Ok(Line::Event(e)) => rec.events.push(e),
                // Only the very last line may be incomplete: that is the crash case.
                Err(e) if i == last && e.is_eof() => rec.truncated = true,
                Err(e) => {
                    return Err(FileError::new(path, format!("not a sample or event: {e}"))
                        .at_line(i + 1)
                        .at_column(e.column()));
                }
            }
        }
        Ok(rec)
    }

    /// The samples in the measurement format, exactly (grip as an extra column).
    pub fn to_measurement(&self, path: &Path) -> Result<Measurement, FileError> {
        let p = self.header.period;
        if self.samples.len() < 2 {
            return Err(FileError::new(
                path,
                "fewer than two samples: nothing to export",
            ));
        }
        for (i, s) in self.samples.iter().enumerate() {
            if (s.t - i as f64 * p).abs() > 1e-6 {
                return Err(FileError::new(
                    path,
                    format!("sample {i} at t = {} is off the {p} s grid", s.t),
                )
                .field("t"));
            }
        }
        let m = Measurement::new(
            p,
            self.samples.iter().map(|s| s.u).collect(),
            self.samples.iter().map(|s| s.q).collect(),
        )
        .with_extra("grip", self.samples.iter().map(|s| s.grip).collect());
        Ok(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn export_is_lossless_and_a_cut_last_line_is_tolerated() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.jsonl");
        let mut w = SessionWriter::create(&path, &SessionHeader::new(0.02, "simulated")).unwrap();
        let mut samples = Vec::new();
        for i in 0..50 {
            let x = i as f64;
            let s = SessionSample {
                t: i as f64 * 0.02,
                u: [0.1 * x.sin(), 1.0 / 3.0, -0.01, 0.7],
                q: [x * 1e-3, 0.1 + 0.2, 0.28, -x / 7.0],
                grip: 0.5,
            };
            w.sample(&s).unwrap();
            samples.push(s);
            if i == 10 {
                w.event(&SessionEvent {
                    event: "trial_start".into(),
                    t: 0.2,
                    detail: "T3".into(),
                })
                .unwrap();
            }
        }
        drop(w);
        let mut text = std::fs::read_to_string(&path).unwrap();
        text.push_str("{\"t\":1.0,\"u\":[0.1,");
        std::fs::write(&path, &text).unwrap();
        let rec = SessionRecording::load(&path).unwrap();
        assert!(rec.truncated);
        assert_eq!(rec.samples, samples);
        assert_eq!(rec.events.len(), 1);
        let csv = rec.to_measurement(&path).unwrap().to_csv();
        let back = Measurement::parse(&csv, Path::new("x.csv")).unwrap();
        for (s, (u, q)) in samples
            .iter()
            .zip(back.commands.iter().zip(&back.positions))
        {
            assert_eq!((&s.u, &s.q), (u, q));
        }
        assert_eq!(back.extra[0].1, vec![0.5; 50]);
    }

    #[test]
    fn a_damaged_middle_line_is_refused_with_its_number() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.jsonl");
        let header = serde_json::to_string(&SessionHeader::new(0.02, "sim")).unwrap();
        std::fs::write(&path, format!("{header}\n{{\"t\":0,\"u\":[0,0,0,0],\"q\":[0,0,0.28,0]}}\n{{\"x\":1}}\n{{\"t\":0.02,\"u\":[0,0,0,0],\"q\":[0,0,0.28,0]}}\n")).unwrap();
        let e = SessionRecording::load(&path).unwrap_err();
        assert_eq!(e.line, Some(3), "{e}");
    }
}
