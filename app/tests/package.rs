//! The Debian package: built by `packaging/build-deb.sh` from the binaries this test run
//! built, unpacked into a clean directory root with `dpkg -x`, and run from there.

use std::path::{Path, PathBuf};
use std::process::Command;

#[test]
fn the_deb_builds_unpacks_and_its_station_runs() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let bin_dir: PathBuf = Path::new(env!("CARGO_BIN_EXE_station"))
        .parent()
        .unwrap()
        .to_path_buf();
    if !(bin_dir.join("rig").exists() && bin_dir.join("train").exists()) {
        // `cargo test -p station` alone builds only the station: build the other two.
        let status = Command::new(env!("CARGO"))
            .args(["build", "-p", "rig-cli", "-p", "train", "--bins"])
            .current_dir(&repo)
            .status()
            .unwrap();
        assert!(status.success());
    }
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new("bash")
        .arg(repo.join("packaging/build-deb.sh"))
        .arg("--bin-dir")
        .arg(&bin_dir)
        .arg("--fast")
        .arg("--out")
        .arg(dir.path().join("dist"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let deb = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim().to_string());
    assert!(
        deb.file_name()
            .unwrap()
            .to_string_lossy()
            .starts_with("lapsim-station_"),
        "{deb:?}"
    );
    let info = Command::new("dpkg-deb")
        .arg("--field")
        .arg(&deb)
        .arg("Package")
        .output()
        .unwrap();
    assert_eq!(
        String::from_utf8_lossy(&info.stdout).trim(),
        "lapsim-station"
    );
    let root = dir.path().join("root");
    let status = Command::new("dpkg")
        .arg("-x")
        .arg(&deb)
        .arg(&root)
        .status()
        .unwrap();
    assert!(status.success());
    let help = Command::new(root.join("usr/bin/station"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(help.status.success());
    let help = String::from_utf8_lossy(&help.stdout);
    assert!(help.contains("study"), "{help}");
    for tool in ["rig", "train"] {
        assert!(
            Command::new(root.join("usr/bin").join(tool))
                .arg("--help")
                .status()
                .unwrap()
                .success(),
            "{tool}"
        );
    }
    // The installed station's own tools work from the unpacked tree.
    let t = Command::new(root.join("usr/bin/station"))
        .args([
            "study",
            "ttest",
            "--a",
            "178.48,86.97,25",
            "--b",
            "101.96,75.97,25",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&t.stdout).contains("3.313"));
    for f in [
        "usr/share/station/assets/models/reach-bundle/manifest.json",
        "usr/share/station/assets/models/segmenter.onnx",
        "usr/share/applications/lapsim-station.desktop",
        "usr/share/icons/hicolor/256x256/apps/lapsim-station.png",
    ] {
        assert!(root.join(f).is_file(), "{f} missing");
    }
}
