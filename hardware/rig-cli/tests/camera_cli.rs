//! `rig camera-frame` and `rig camera-calibration`: the engineer's check of a camera pose.

use std::ffi::OsStr;
use std::process::{Command, Output};

fn rig<S: AsRef<OsStr>>(args: impl IntoIterator<Item = S>) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(args)
        .output()
        .unwrap()
}

fn succeeded(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn png_size(path: &std::path::Path) -> (u32, u32) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let reader = decoder.read_info().unwrap();
    let info = reader.info();
    (info.width, info.height)
}

#[test]
fn a_calibration_template_renders_the_board_and_bad_input_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let cal = dir.path().join("camera.toml");
    succeeded(&rig([
        OsStr::new("camera-calibration"),
        OsStr::new("--out"),
        cal.as_os_str(),
    ]));
    // Halve the image: the frame follows the calibration file.
    let text = std::fs::read_to_string(&cal).unwrap();
    let text = text
        .replace("width = 320", "width = 160")
        .replace("height = 240", "height = 120");
    std::fs::write(&cal, text).unwrap();
    let (frame, labels) = (dir.path().join("frame.png"), dir.path().join("labels.png"));
    succeeded(&rig([
        OsStr::new("camera-frame"),
        OsStr::new("--joints"),
        OsStr::new("0.1,-0.1,0.3,0.5"),
        OsStr::new("--calibration"),
        cal.as_os_str(),
        OsStr::new("--out"),
        frame.as_os_str(),
        OsStr::new("--labels"),
        labels.as_os_str(),
    ]));
    assert_eq!(png_size(&frame), (160, 120));
    assert_eq!(png_size(&labels), (160, 120));
    // Joints outside the workspace are refused, and nothing is written.
    let refused = dir.path().join("refused.png");
    let out = rig([
        OsStr::new("camera-frame"),
        OsStr::new("--joints"),
        OsStr::new("0.6,0,0.3,0"),
        OsStr::new("--out"),
        refused.as_os_str(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("outside the workspace"));
    assert!(!refused.exists());
    // A calibration missing its fields names the file.
    std::fs::write(&cal, "width = 320\nheight = 240\n").unwrap();
    let out = rig([
        OsStr::new("camera-frame"),
        OsStr::new("--out"),
        frame.as_os_str(),
        OsStr::new("--calibration"),
        cal.as_os_str(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("camera.toml") && err.contains("missing field"),
        "{err}"
    );
}
