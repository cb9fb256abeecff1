//! The lab benchmark: several station processes write trials at once, each into its own file
//! with its sync pushing to one server, as a lab's stations would; then the server is read
//! back and every trial counted. `station records bench` runs it; the lab tests run it with a
//! server that is killed in the middle.

use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::db::{Phase, Records, RecordsError, TrialRow};
use crate::sync::Syncer;

/// What one station process reports when it is done (one JSON line on its stdout).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StationReport {
    pub station: String,
    pub written: usize,
    /// Each trial's commit into the station's own SQLite file, ms.
    pub local_commit_ms: Vec<f64>,
    /// Each push's commit on the server, ms.
    pub server_commit_ms: Vec<f64>,
    /// Whether the backlog reached zero before the deadline.
    pub settled: bool,
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
}

impl Percentiles {
    /// The median and 99th percentile of `xs` (nearest rank; NaN when empty).
    fn of(mut xs: Vec<f64>) -> Percentiles {
        if xs.is_empty() {
            return Percentiles {
                p50: f64::NAN,
                p99: f64::NAN,
            };
        }
        xs.sort_by(f64::total_cmp);
        let at = |q: f64| xs[((xs.len() - 1) as f64 * q).round() as usize];
        Percentiles {
            p50: at(0.5),
            p99: at(0.99),
        }
    }
}

/// The benchmark's answer, as `station records bench --json` prints it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct BenchResult {
    pub written: usize,
    pub read_back: usize,
    pub duplicates: usize,
    pub lost: usize,
    /// The server's commit of one trial (the sync's push), ms.
    pub commit_ms: Percentiles,
    /// The station's own SQLite commit of one trial, ms.
    pub local_commit_ms: Percentiles,
    pub stations: usize,
    pub trials_per_station: usize,
    pub seconds: f64,
}

fn bench_trial(station: &str, n: usize) -> TrialRow {
    TrialRow {
        ordinal: n as i64,
        target: Some(format!("T{}", n % 12)),
        outcome: "reached".into(),
        time_s: 3.0 + (n % 7) as f64 * 0.25,
        d_w: Some(0.5 + (n % 5) as f64 * 0.05),
        score: 40.0 + (n % 11) as f64,
        path_length_m: 0.12,
        contacts: (n % 3) as i64,
        detail: serde_json::json!({"bench_station": station, "n": n}).to_string(),
    }
}

/// One station of the benchmark: `trials` trials into `dir/records.sqlite`, one transaction
/// each, `pace` apart, pushed to `url` by a [`Syncer`]; then up to `settle` for the backlog
/// to reach the server.
pub fn run_station(
    dir: &Path,
    url: &str,
    station: &str,
    trials: usize,
    pace: Duration,
    settle: Duration,
) -> Result<StationReport, RecordsError> {
    let path = dir.join("records.sqlite");
    let mut db = Records::open(&path)?;
    let syncer = Syncer::start(path, url.to_string(), station.to_string(), || {}).map_err(|e| {
        RecordsError::Database {
            place: dir.display().to_string(),
            message: format!("cannot start the sync thread: {e}"),
        }
    })?;
    // Five trainees shared by every station: the server sees the same trainee arrive from
    // several stations at once.
    let trainee = format!(
        "bench trainee {}",
        station.bytes().map(u64::from).sum::<u64>() % 5
    );
    let session = db.begin_session(
        &trainee,
        &twin::clock::now_rfc3339_utc(),
        Phase::Practice,
        "T0-T11",
        Some(&format!("bench {station}")),
    )?;
    let mut local = Vec::with_capacity(trials);
    for n in 0..trials {
        let begun = Instant::now();
        db.add_trial(session, &bench_trial(station, n))?;
        local.push(begun.elapsed().as_secs_f64() * 1000.0);
        syncer.wake();
        if !pace.is_zero() {
            std::thread::sleep(pace);
        }
    }
    let settled = syncer.settle(settle);
    Ok(StationReport {
        station: station.to_string(),
        written: trials,
        local_commit_ms: local,
        server_commit_ms: syncer
            .commit_times()
            .iter()
            .map(|t| t.as_secs_f64() * 1000.0)
            .collect(),
        settled,
    })
}

/// Runs `stations` station processes at once (`spawn(i, dir, station_id)` builds each
/// one's command; it must print its [`StationReport`] as a JSON line), waits for them, and
/// reads the server back.
pub fn run_bench(
    url: &str,
    stations: usize,
    trials: usize,
    work: &Path,
    spawn: impl Fn(usize, &Path, &str) -> Command,
) -> Result<BenchResult, String> {
    // A wrong address or password is said now, not after every station has waited for it.
    drop(Records::open_url(url).map_err(|e| e.to_string())?);
    let run = format!(
        "bench-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_millis())
    );
    let begun = Instant::now();
    let mut children = Vec::new();
    for i in 0..stations {
        let dir = work.join(format!("station-{i}"));
        std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        let id = format!("{run}-{i}");
        let mut command = spawn(i, &dir, &id);
        let child = command
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| format!("cannot start station {i}: {e}"))?;
        children.push((id, child));
    }
    let mut reports = Vec::new();
    for (id, mut child) in children {
        let stdout = child.stdout.take().expect("piped");
        let mut report = None;
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            // A test harness may print its own words before the line.
            let json = line.find('{').map_or("", |i| &line[i..]);
            if let Ok(r) = serde_json::from_str::<StationReport>(json) {
                report = Some(r);
            }
        }
        let status = child.wait().map_err(|e| format!("station {id}: {e}"))?;
        match report {
            Some(r) if status.success() => reports.push(r),
            _ => return Err(format!("station {id} failed ({status}) without its report")),
        }
    }
    let server = Records::open_url(url).map_err(|e| e.to_string())?;
    let rows = server
        .rows(
            "SELECT s.station, tr.detail FROM trials tr JOIN sessions s ON s.id = tr.session_id
             WHERE s.station LIKE ?1",
            &[format!("{run}-%").as_str().into()],
        )
        .map_err(|e| e.to_string())?;
    let mut seen: HashMap<(String, u64), usize> = HashMap::new();
    for r in &rows {
        let station = r.text(0)?;
        let detail: serde_json::Value =
            serde_json::from_str(&r.text(1)?).map_err(|e| format!("a trial's detail: {e}"))?;
        let n = detail["n"]
            .as_u64()
            .ok_or("a bench trial without its number")?;
        *seen.entry((station, n)).or_default() += 1;
    }
    let written: usize = reports.iter().map(|r| r.written).sum();
    let duplicates = seen.values().map(|&c| c - 1).sum();
    let expected = reports
        .iter()
        .flat_map(|r| (0..r.written as u64).map(move |n| (r.station.clone(), n)));
    let lost = expected.filter(|k| !seen.contains_key(k)).count();
    Ok(BenchResult {
        written,
        read_back: seen.len(),
        duplicates,
        lost,
        commit_ms: Percentiles::of(
            reports
                .iter()
                .flat_map(|r| r.server_commit_ms.clone())
                .collect(),
        ),
        local_commit_ms: Percentiles::of(
            reports
                .iter()
                .flat_map(|r| r.local_commit_ms.clone())
                .collect(),
        ),
        stations,
        trials_per_station: trials,
        seconds: begun.elapsed().as_secs_f64(),
    })
}
