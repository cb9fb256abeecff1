//! The `train` command line as scripts use it: one JSON object on stdout, clear errors naming
//! the place, and a Ctrl-C that keeps the last checkpoint.

use std::path::Path;
use std::process::{Command, Output};

mod common;
use common::{json, train};
use std::time::{Duration, Instant};

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn each_command_prints_the_documented_json() {
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("ck");
    let ppo = json(&train(&[
        "ppo",
        "--task",
        "T7",
        "--episodes",
        "32",
        "--seed",
        "1",
        "--json",
        "--checkpoint",
        ck.to_str().unwrap(),
    ]));
    assert_eq!(ppo["task"], "T7");
    assert!(ppo["final_test_return"].as_f64().unwrap().is_finite());
    let curve = ppo["test_curve"].as_array().unwrap();
    assert_eq!(curve.last().unwrap()[0], 32);
    // The checkpoint evaluates to the run's final test return.
    let eval = json(&train(&[
        "eval",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(eval["final_test_return"], ppo["final_test_return"]);

    for args in [
        vec!["rrt", "--task", "T3", "--seed", "0", "--json"],
        vec!["experts", "--task", "T3", "--json"],
        vec!["optimum", "--task", "T3", "--iterations", "3", "--json"],
        vec!["ddpg", "--task", "T3", "--episodes", "48", "--json"],
    ] {
        let v = json(&train(&args));
        assert_eq!(v["task"], "T3", "{args:?}");
        assert!(
            v["final_test_return"].as_f64().unwrap().is_finite(),
            "{args:?}"
        );
        assert!(v["test_curve"].is_array(), "{args:?}");
    }
    let experts = json(&train(&["experts", "--task", "T3", "--json"]));
    assert_eq!(experts["synthetic"], true);
    assert_eq!(experts["demonstrations"].as_array().unwrap().len(), 10);
}

#[test]
fn a_shared_policy_is_trained_on_several_tasks_and_tested_on_one_of_them() {
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("shared");
    let run = json(&train(&[
        "ppo-shared",
        "--tasks",
        "T8,T9",
        "--episodes",
        "8",
        "--json",
        "--checkpoint",
        ck.to_str().unwrap(),
    ]));
    assert_eq!(run["episodes_per_task"], 8);
    let tasks = run["tasks"].as_array().unwrap();
    assert_eq!(tasks.len(), 2);
    assert_eq!(tasks[1]["task"], "T9");
    assert!(tasks[1]["final_distance_mm"].as_f64().unwrap() > 0.0);
    let eval = json(&train(&[
        "eval",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--task",
        "T9",
        "--json",
    ]));
    assert_eq!(eval["final_test_return"], tasks[1]["final_test_return"]);

    let out = train(&["eval", "--checkpoint", ck.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("one policy for T8,T9: name the task"),
        "{}",
        stderr(&out)
    );
    let out = train(&["eval", "--checkpoint", ck.to_str().unwrap(), "--task", "T3"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("trained on T8,T9, not on T3"),
        "{}",
        stderr(&out)
    );

    // Its settings file may leave out any field; envs must share out evenly.
    let config = dir.path().join("shared.json");
    std::fs::write(&config, "{\"envs\": 7}").unwrap();
    let out = train(&[
        "ppo-shared",
        "--tasks",
        "T8,T9",
        "--config",
        config.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("envs = 7 is not a multiple of the 2 tasks"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn bad_input_is_refused_with_the_place_named() {
    let out = train(&["ppo", "--task", "T12", "--json"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("unknown task `T12`"),
        "{}",
        stderr(&out)
    );

    let out = train(&["ppo", "--task", "T1", "--episodes", "0"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("--episodes must be at least 1"),
        "{}",
        stderr(&out)
    );

    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("bad.toml");
    std::fs::write(&model, "[joints.pitch]\nk = 1.0\ntau = -0.04\n").unwrap();
    let out = train(&["rrt", "--task", "T1", "--model", model.to_str().unwrap()]);
    assert!(!out.status.success());
    let e = stderr(&out);
    assert!(e.contains("bad.toml") && e.contains("tau"), "{e}");

    let out = train(&["eval", "--checkpoint", dir.path().to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("agent.json"), "{}", stderr(&out));

    let config = dir.path().join("ppo.json");
    std::fs::write(&config, "{\"epochs\": 5,\n \"learning_rat\": 1}").unwrap();
    let out = train(&["ppo", "--task", "T1", "--config", config.to_str().unwrap()]);
    assert!(!out.status.success());
    let e = stderr(&out);
    assert!(
        e.contains("ppo.json:2:") && e.contains("learning_rat"),
        "{e}"
    );
}

#[test]
fn ctrl_c_keeps_the_last_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("ck");
    let child = Command::new(env!("CARGO_BIN_EXE_train"))
        .args([
            "ppo",
            "--task",
            "T2",
            "--episodes",
            "1000000",
            "--checkpoint",
            ck.to_str().unwrap(),
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let meta = ck.join("agent.json");
    let started = Instant::now();
    while !Path::new(&meta).exists() {
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "no checkpoint appeared"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("stopped after"), "{}", stderr(&out));
    let eval = json(&train(&[
        "eval",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--json",
    ]));
    let episodes = eval["episodes"].as_u64().unwrap();
    assert!(episodes >= 100 && episodes < 1_000_000, "{episodes}");
}

/// A small Fig. 6 protocol: one task of each set, two seeds, a few episodes.
const SMALL_FIG6: [&str; 8] = [
    "--tasks",
    "T1,T9",
    "--seeds",
    "2",
    "--episodes",
    "16",
    "--threads",
    "2",
];

fn fig6(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["fig6", "--out", out.to_str().unwrap()];
    args.extend(SMALL_FIG6);
    args.extend(extra);
    train(&args)
}

#[test]
fn fig6_units_merged_give_the_one_machine_outputs_byte_for_byte_and_nothing_partial() {
    let dir = tempfile::tempdir().unwrap();
    let (whole, units, merged) = (
        dir.path().join("whole"),
        dir.path().join("units"),
        dir.path().join("merged"),
    );
    let out = fig6(&whole, &["--json"]);
    json(&out);
    // Three units (of 2 shared runs, 2 baselines and 8 PPO/DDPG runs), each alone.
    for i in ["2", "0", "1"] {
        let unit = json(&fig6(&units, &["--unit", i, "--units", "3", "--json"]));
        assert_eq!(unit["units"], 3);
    }
    // One missing: named, and nothing written.
    let held_back = dir.path().join("held-back.json");
    std::fs::rename(units.join("fig6-unit-1-of-3.json"), &held_back).unwrap();
    let refused = train(&[
        "merge",
        units.to_str().unwrap(),
        "--out",
        merged.to_str().unwrap(),
    ]);
    assert!(!refused.status.success());
    assert!(
        stderr(&refused).contains("unit 1 of 3 missing"),
        "{}",
        stderr(&refused)
    );
    assert!(!merged.exists(), "a refused merge writes nothing");
    std::fs::rename(&held_back, units.join("fig6-unit-1-of-3.json")).unwrap();
    let report = json(&train(&[
        "merge",
        units.to_str().unwrap(),
        "--out",
        merged.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(report["units"], 3);
    let mut compared = 0;
    for entry in std::fs::read_dir(&whole).unwrap() {
        let name = entry.unwrap().file_name();
        if name == "fig6_timing.json" {
            continue;
        }
        let (a, b) = (
            std::fs::read(whole.join(&name)).unwrap(),
            std::fs::read(merged.join(&name)).unwrap(),
        );
        assert!(
            a == b,
            "{name:?} differs between the one-machine run and the merge"
        );
        compared += 1;
    }
    // The tables, the raw results and a plot per set.
    assert!(compared >= 5, "{compared} files");
    // A unit of another protocol (more episodes) in the directory: refused, named.
    json(&train(&[
        "fig6",
        "--out",
        units.to_str().unwrap(),
        "--tasks",
        "T1,T9",
        "--seeds",
        "2",
        "--episodes",
        "8",
        "--unit",
        "0",
        "--units",
        "4",
        "--json",
    ]));
    let refused = train(&["merge", units.to_str().unwrap()]);
    assert!(!refused.status.success());
    let why = stderr(&refused);
    assert!(
        why.contains("fig6-unit-0-of-4.json is a unit of another protocol")
            || why.contains("is a unit of another protocol (tasks T1,T9; 2 seeds; 8 episodes"),
        "{why}"
    );
    assert!(why.contains("refusing to merge"), "{why}");
}
