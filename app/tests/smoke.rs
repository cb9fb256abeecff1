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
