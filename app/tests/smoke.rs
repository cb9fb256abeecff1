//! The station really starts and renders: a real window under Xvfb (Mesa's software Vulkan
//! driver), a few frames, a screenshot.

use std::process::Command;

#[test]
fn the_station_renders_the_board_in_a_real_window() {
    if Command::new("xvfb-run").arg("--help").output().is_err() {
        eprintln!(
            "skipped: xvfb-run is not installed, so no display server can be started (packaging/setup.sh installs it)"
        );
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let shot = dir.path().join("station.png");
    let out = Command::new("timeout")
        .args(["300", "xvfb-run", "-a", "-s", "-screen 0 1280x800x24"])
        .arg(env!("CARGO_BIN_EXE_station"))
        .args(["--frames", "12", "--screenshot"])
        .arg(&shot)
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "station failed: {log}");
    let png = std::fs::read(&shot).unwrap_or_else(|e| panic!("no screenshot ({e}): {log}"));
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    // A blank or uniform frame compresses to a few kB; the board, targets and labels do not.
    assert!(
        png.len() > 50_000,
        "screenshot suspiciously small ({} bytes)",
        png.len()
    );
    assert!(!log.contains("panicked"), "{log}");
}

/// The workbench opened on a recording and diagnosed, in a real window: the screenshot waits
/// for the diagnosis, and the health report says the rig's loop kept up meanwhile.
#[test]
fn the_workbench_shows_a_diagnosed_recording_in_a_real_window() {
    if Command::new("xvfb-run").arg("--help").output().is_err() {
        eprintln!("skipped: xvfb-run is not installed (packaging/setup.sh installs it)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("excitation.csv");
    let m = twin::measurement::Measurement::simulated(
        &twin::true_model::default_true_model(),
        twin::board::HOME,
        identify::standard_excitation(20.0, 0.01),
        0.01,
        None,
    );
    std::fs::write(&data, m.to_csv()).unwrap();
    let (shot, report) = (
        dir.path().join("workbench.png"),
        dir.path().join("health.json"),
    );
    let out = Command::new("timeout")
        .args(["300", "xvfb-run", "-a", "-s", "-screen 0 1280x800x24"])
        .arg(env!("CARGO_BIN_EXE_station"))
        .arg("--config-dir")
        .arg(dir.path().join("config"))
        .arg("--data-dir")
        .arg(dir.path().join("data"))
        .arg("--workbench")
        .arg(&data)
        .args(["--diagnose", "--frames", "5", "--screenshot"])
        .arg(&shot)
        .arg("--report-json")
        .arg(&report)
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "station failed: {log}");
    let png = std::fs::read(&shot).unwrap_or_else(|e| panic!("no screenshot ({e}): {log}"));
    assert!(
        png.len() > 50_000,
        "screenshot suspiciously small ({} bytes)",
        png.len()
    );
    let health: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(health["watchdog_trips"], 0, "{health:#}");
    assert!(
        health["control_period_ms"]["p99"].as_f64().unwrap() > 0.0,
        "{health:#}"
    );
    // The measurement is remembered for the next start.
    let recent =
        std::fs::read_to_string(dir.path().join("config/recent-measurements.txt")).unwrap();
    assert_eq!(recent.trim(), data.display().to_string());
}
