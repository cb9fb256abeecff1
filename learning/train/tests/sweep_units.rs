//! The sweep scripts of `docs/results` split into units (`docs/results/units.sh`), run with the
//! real `train` on a small sweep: the units' merge prints the one-machine run's bytes, and a
//! missing unit or one of another protocol is refused, named, with nothing printed.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repository() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `bash SCRIPT ARGS` with the test's `train` and a small sweep's settings (`env` on top).
fn script(path: &str, env: &[(&str, &str)], args: &[&str]) -> Output {
    let mut command = Command::new("bash");
    command
        .arg(repository().join(path))
        .args(args)
        .env("TRAIN", env!("CARGO_BIN_EXE_train"))
        .env("EPISODES", "16")
        .env("JOBS", "1");
    for (k, v) in env {
        command.env(k, v);
    }
    command.output().expect("bash runs")
}

fn stdout(out: &Output) -> String {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout.clone()).expect("UTF-8")
}

fn refused(out: &Output) -> String {
    assert!(!out.status.success(), "not refused");
    assert!(out.stdout.is_empty(), "a refused merge prints nothing");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Three units of the sweep (in any order), merged; the refusals; then the merge of all three
/// compared with the one-machine run.
fn units_merge_as_one_machine(path: &str, env: &[(&str, &str)], configs: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let units = dir.path().join("units");
    let units_arg = units.to_str().unwrap();
    let whole = stdout(&script(path, env, configs));
    assert!(!whole.is_empty());
    for i in ["2", "0", "1"] {
        let mut args = vec!["--unit", i, "--units", "3", "--dir", units_arg];
        args.extend(configs);
        let out = script(path, env, &args);
        assert!(stdout(&out).is_empty(), "a unit prints no table of its own");
    }
    let merge = || script(path, env, &["--merge", units_arg]);

    // A unit that did not finish: named.
    let stamp = units.join("unit-1-of-3.stamp");
    let held_back = dir.path().join("held-back");
    std::fs::rename(&stamp, &held_back).unwrap();
    let why = refused(&merge());
    assert!(why.contains("unit(s) 1 of 3 did not finish"), "{why}");
    std::fs::rename(&held_back, &stamp).unwrap();

    // A finished unit whose result went missing: named.
    let result = std::fs::read_dir(&units)
        .unwrap()
        .map(|e| e.unwrap().path())
        .flat_map(|p| {
            if p.is_dir() {
                std::fs::read_dir(p)
                    .unwrap()
                    .map(|e| e.unwrap().path())
                    .collect()
            } else {
                vec![p]
            }
        })
        .find(|p| {
            p.extension().is_some_and(|x| x == "json" || x == "txt")
                && p.file_name().is_some_and(|n| n != "config.json")
        })
        .expect("a result file");
    let kept = std::fs::read(&result).unwrap();
    std::fs::remove_file(&result).unwrap();
    let why = refused(&merge());
    assert!(why.contains("no result"), "{why}");
    std::fs::write(&result, kept).unwrap();

    assert_eq!(
        stdout(&merge()),
        whole,
        "the merge differs from the one-machine run"
    );

    // A unit of another protocol (more episodes) among them: refused, named.
    let mut args = vec!["--unit", "1", "--units", "3", "--dir", units_arg];
    args.extend(configs);
    let mut other = env.to_vec();
    other.push(("EPISODES", "24"));
    stdout(&script(path, &other, &args));
    let why = refused(&merge());
    assert!(
        why.contains("unit 1 of 3") && why.contains("ran another protocol"),
        "{why}"
    );
    assert!(
        why.contains("episodes 24"),
        "the difference is shown: {why}"
    );
}

#[test]
fn the_ppo_sweep_in_units_merges_to_the_one_machine_output() {
    units_merge_as_one_machine(
        "docs/results/ppo-sweep.sh",
        &[("PAIRS", "T0,1 T9,2")],
        &["{}", r#"{"epochs":2}"#],
    );
}

#[test]
fn the_shared_sweep_in_units_merges_to_the_one_machine_output() {
    units_merge_as_one_machine(
        "docs/results/ppo-shared/sweep.sh",
        &[("SEEDS", "10 11")],
        &["{}", r#"{"epochs":2}"#],
    );
}
