//! The station really starts and renders: a real window under Xvfb (Mesa's software Vulkan
//! driver), a few frames, a screenshot.

use std::process::Command;

/// The simulated rig's true model through the standard excitation, as a measurement file.
fn write_recording(path: &std::path::Path, seconds: f64) {
    let m = twin::measurement::Measurement::simulated(
        &twin::true_model::default_true_model(),
        twin::board::HOME,
        identify::standard_excitation(seconds, 0.01),
        0.01,
        None,
    );
    std::fs::write(path, m.to_csv()).unwrap();
}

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
    write_recording(&data, 20.0);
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
    println!("while diagnosing: {health}");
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

/// `station --browse`: the desktop's file dialog opens over the running station (GTK, on its
/// own thread); the path typed into it, as an engineer would, is read and diagnosed, and the
/// rig's loop kept its period while the dialog waited.
#[test]
fn the_file_dialog_opens_a_measurement_in_a_real_window() {
    let have = |tool: &str| {
        Command::new("which")
            .arg(tool)
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if !have("xvfb-run") || !have("xdotool") {
        eprintln!(
            "skipped: xvfb-run or xdotool is not installed (packaging/setup.sh installs both)"
        );
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("chosen.csv");
    write_recording(&data, 10.0);
    let report = dir.path().join("health.json");
    // The station in the background; xdotool waits for the dialog, opens its location entry
    // (Ctrl+L), types the path and presses Return.
    let script = dir.path().join("choose.sh");
    std::fs::write(
        &script,
        r#"set -u
"$STATION" --config-dir "$DIR/config" --data-dir "$DIR/data" --browse --diagnose --frames 5 --report-json "$DIR/health.json" &
station=$!
win=$(timeout 120 xdotool search --sync --onlyvisible --name "Open a measurement" | head -1)
[ -n "$win" ] || { echo "no dialog appeared" >&2; kill $station; exit 3; }
sleep 1
xdotool windowfocus --sync "$win"
xdotool key ctrl+l
sleep 0.5
xdotool type --delay 20 "$CHOSEN"
sleep 0.5
xdotool key Return
wait $station
"#,
    )
    .unwrap();
    let out = Command::new("timeout")
        .args([
            "300",
            "xvfb-run",
            "-a",
            "-s",
            "-screen 0 1280x800x24",
            "bash",
        ])
        .arg(&script)
        .env("STATION", env!("CARGO_BIN_EXE_station"))
        .env("DIR", dir.path())
        .env("CHOSEN", &data)
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "station or dialog failed: {log}");
    // What the dialog returned was opened, and is remembered for the next start.
    let recent =
        std::fs::read_to_string(dir.path().join("config/recent-measurements.txt")).unwrap();
    assert_eq!(recent.trim(), data.display().to_string(), "{log}");
    let health: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    println!("with the dialog open: {health}");
    assert_eq!(health["watchdog_trips"], 0, "{health:#}");
    assert!(
        health["control_periods"].as_u64().unwrap() > 100,
        "{health:#}"
    );
    assert!(!log.contains("panicked"), "{log}");
}
