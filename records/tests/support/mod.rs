//! The tests' PostgreSQL server: `packaging/test-postgres.sh` (which `.ci/run` starts) tells
//! where it is through `LAPSIM_TEST_POSTGRES`; each test makes a database of its own there.

#![allow(dead_code)]

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

/// The script that starts, kills and stops the tests' server.
pub fn control_script() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../packaging/test-postgres.sh")
}

/// The server's admin URL, or `None` (with the reason printed) where no server was started.
/// Under CI a missing server is a failure, not a skip.
pub fn admin_url() -> Option<String> {
    match std::env::var("LAPSIM_TEST_POSTGRES") {
        Ok(url) if !url.is_empty() => Some(url),
        _ => {
            assert!(
                std::env::var_os("CI").is_none(),
                "CI must start the test server (packaging/test-postgres.sh start) and set LAPSIM_TEST_POSTGRES"
            );
            eprintln!(
                "skipped: no PostgreSQL server (run packaging/test-postgres.sh start and set LAPSIM_TEST_POSTGRES to the URL it prints)"
            );
            None
        }
    }
}

/// A fresh, empty database named `name` on the server; its URL.
pub fn fresh_database(admin: &str, name: &str) -> String {
    let psql = |sql: &str| {
        let out = Command::new("psql")
            .args([admin, "-v", "ON_ERROR_STOP=1", "-q", "-c", sql])
            .output()
            .expect("psql runs");
        assert!(
            out.status.success(),
            "{sql}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    psql(&format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)"));
    psql(&format!("CREATE DATABASE {name}"));
    // The admin URL's path is its database's name; its settings (TLS) follow in the query.
    let (address, query) = admin
        .split_once('?')
        .map_or((admin, None), |(a, q)| (a, Some(q)));
    let base = address.rsplit_once('/').expect("a URL with a database").0;
    match query {
        Some(q) => format!("{base}/{name}?{q}"),
        None => format!("{base}/{name}"),
    }
}

/// Runs the control script (`start`, `kill`, `stop`).
pub fn server(action: &str) {
    server_with(action, &[]);
}

/// Runs the control script with these environment variables (another server:
/// `LAPSIM_TEST_PG_DIR`, `LAPSIM_TEST_PG_PORT`, `LAPSIM_TEST_PG_TLS`); what it printed.
pub fn server_with(action: &str, env: &[(&str, &str)]) -> String {
    let out = Command::new("bash")
        .arg(control_script())
        .arg(action)
        .envs(env.iter().copied())
        .output()
        .expect("the control script runs");
    assert!(
        out.status.success(),
        "test-postgres.sh {action}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

/// This test binary started again, running its ignored test `test`.
pub fn child(test: &str) -> Command {
    let mut c = Command::new(std::env::current_exe().unwrap());
    c.args([
        "--ignored",
        "--exact",
        test,
        "--nocapture",
        "--test-threads",
        "1",
    ]);
    c
}

/// The body of a binary's `bench_station_child` test: one station of the benchmark.
pub fn bench_station() {
    let (Ok(dir), Ok(url), Ok(station), Ok(trials)) = (
        std::env::var("LAB_DIR"),
        std::env::var("LAB_URL"),
        std::env::var("LAB_STATION"),
        std::env::var("LAB_TRIALS"),
    ) else {
        return;
    };
    let pace = std::env::var("LAB_PACE_MS").map_or(0, |p| p.parse().unwrap());
    let report = records::lab::run_station(
        std::path::Path::new(&dir),
        &url,
        &station,
        trials.parse().unwrap(),
        Duration::from_millis(pace),
        Duration::from_secs(120),
    )
    .unwrap();
    println!("{}", serde_json::to_string(&report).unwrap());
}

/// `stations` processes of this binary's `bench_station_child`, `trials` each.
pub fn bench(url: &str, stations: usize, trials: usize, pace_ms: u64) -> records::lab::BenchResult {
    let work = tempfile::tempdir().unwrap();
    records::lab::run_bench(url, stations, trials, work.path(), |_, dir, id| {
        let mut c = child("bench_station_child");
        c.env("LAB_DIR", dir)
            .env("LAB_URL", url)
            .env("LAB_STATION", id)
            .env("LAB_TRIALS", trials.to_string())
            .env("LAB_PACE_MS", pace_ms.to_string());
        c
    })
    .unwrap()
}

/// Whether `text` shows the tests' server password (`lapsim-test`; the server's directory,
/// named in a URL's `sslrootcert`, is `lapsim-test-pg` and does not count).
pub fn shows_password(text: &str) -> bool {
    text.replace("lapsim-test-pg", "").contains("lapsim-test")
}
