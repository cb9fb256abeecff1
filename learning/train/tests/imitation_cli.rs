//! `train gail | bc | fig7 | fig8 | score` as scripts use them, on a small bundle built here,
//! and Fig. 8's finding on the bundle the station ships.

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::{json, train};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

const KINDS: [&str; 5] = ["expert", "ppo_corrected", "ppo_uncorrected", "gail", "bc"];

#[test]
fn a_small_bundle_through_every_imitation_command() {
    let tmp = tempfile::tempdir().unwrap();
    let bundle = tmp.path().join("bundle");
    let figures = tmp.path().join("figures");
    let config = tmp.path().join("config.json");
    std::fs::write(&config, r#"{"ppo_seeds": 1, "bc_epochs": 3}"#).unwrap();
    let g = json(&train(&[
        "gail",
        "--bundle",
        s(&bundle),
        "--figures",
        s(&figures),
        "--tasks",
        "T0,T9",
        "--rounds",
        "2",
        "--ppo-episodes",
        "32",
        "--config",
        s(&config),
        "--json",
    ]));
    assert_eq!(g["rounds"], 2);
    assert_eq!(g["completed"], true);
    for f in [
        "fig7_A_learn.png",
        "fig7_A_play.png",
        "fig7_table.md",
        "fig8.png",
        "fig8_table.csv",
    ] {
        assert!(figures.join(f).is_file(), "{f}");
    }

    // fig8: exactly {TASK: {KIND: {mean, std}}}, and the same numbers as the gail run printed.
    let f8 = json(&train(&["fig8", "--bundle", s(&bundle), "--json"]));
    let tasks: Vec<&String> = f8.as_object().unwrap().keys().collect();
    assert_eq!(tasks, ["T0", "T9"]);
    for t in ["T0", "T9"] {
        let row = f8[t].as_object().unwrap();
        assert_eq!(row.len(), 5);
        for k in KINDS {
            let m = row[k]["mean"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&m), "{t} {k} {m}");
            assert!(row[k]["std"].as_f64().unwrap() >= 0.0);
        }
    }
    assert_eq!(f8, g["fig8"]);

    let f7 = json(&train(&[
        "fig7",
        "--bundle",
        s(&bundle),
        "--out",
        s(&tmp.path().join("f7")),
        "--json",
    ]));
    assert_eq!(f7["rows"].as_array().unwrap().len(), 2);

    // score: a synthetic expert recording in the measurement format.
    let demos = tmp.path().join("demos");
    assert!(
        train(&["experts", "--task", "T9", "--out", s(&demos)])
            .status
            .success()
    );
    let csv: PathBuf = std::fs::read_dir(&demos)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let sc = json(&train(&[
        "score",
        "--bundle",
        s(&bundle),
        "--data",
        s(&csv),
        "--task",
        "T9",
        "--json",
    ]));
    let keys: Vec<&String> = sc.as_object().unwrap().keys().collect();
    assert_eq!(keys, ["d_w", "time_s"]);
    assert!((sc["time_s"].as_f64().unwrap() - 2.0).abs() < 1e-9);
    let weighted = json(&train(&[
        "score",
        "--bundle",
        s(&bundle),
        "--data",
        s(&csv),
        "--task",
        "T9",
        "--c5",
        "100",
        "--c6",
        "2",
        "--json",
    ]));
    let expected = 100.0 * sc["d_w"].as_f64().unwrap() - 2.0 * 2.0;
    assert!((weighted["score"].as_f64().unwrap() - expected).abs() < 1e-9);

    // correct: a stand-in PPO file takes another recording's roll, the rest bit-for-bit.
    let files: Vec<PathBuf> = {
        let mut v: Vec<PathBuf> = std::fs::read_dir(&demos)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        v.sort();
        v
    };
    let fixed_path = tmp.path().join("corrected.csv");
    let c = json(&train(&[
        "correct",
        "--ppo",
        s(&files[0]),
        "--expert",
        s(&files[7]),
        "--out",
        s(&fixed_path),
        "--json",
    ]));
    assert_eq!(c["samples"], 41);
    let read = |p: &Path| twin::trajectory::Trajectory::load(p).unwrap();
    let (ppo, expert, fixed) = (read(&files[0]), read(&files[7]), read(&fixed_path));
    for i in 0..ppo.len() {
        assert_eq!(&fixed.positions[i][..3], &ppo.positions[i][..3]);
        assert_eq!(fixed.positions[i][3], expert.positions[i][3]);
    }

    // bc from the bundle's demonstrations.
    let bc = json(&train(&[
        "bc",
        "--bundle",
        s(&bundle),
        "--task",
        "T0",
        "--checkpoint",
        s(&tmp.path().join("bc")),
        "--json",
    ]));
    assert_eq!(bc["task"], "T0");
    assert_eq!(bc["demonstrations"], 20);
    let eval = json(&train(&[
        "eval",
        "--checkpoint",
        s(&tmp.path().join("bc")),
        "--json",
    ]));
    assert_eq!(eval["final_test_return"], bc["final_test_return"]);

    // Bad input is named.
    let out = train(&[
        "score",
        "--bundle",
        s(&bundle),
        "--data",
        s(&csv),
        "--task",
        "T3",
        "--json",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not T3"));
    let out = train(&["fig8", "--bundle", s(&tmp.path().join("nope")), "--json"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("nope"));
    std::fs::write(&csv, "t,q_pitch\n0,0\n").unwrap();
    let out = train(&[
        "score",
        "--bundle",
        s(&bundle),
        "--data",
        s(&csv),
        "--task",
        "T9",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains(s(&csv)), "{err}");
}

#[test]
fn ctrl_c_during_gail_writes_a_bundle_that_says_it_is_incomplete() {
    use std::io::BufRead;
    let tmp = tempfile::tempdir().unwrap();
    let bundle = tmp.path().join("bundle");
    let config = tmp.path().join("config.json");
    std::fs::write(&config, r#"{"ppo_seeds": 1, "bc_epochs": 3}"#).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_train"))
        .args([
            "gail",
            "--bundle",
            s(&bundle),
            "--tasks",
            "T5",
            "--rounds",
            "1000000",
            "--ppo-episodes",
            "32",
            "--config",
            s(&config),
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(child.stderr.take().unwrap()).lines();
    for line in lines.by_ref() {
        if line.unwrap().contains("imitation: gail") {
            break;
        }
    }
    std::thread::sleep(std::time::Duration::from_millis(1500));
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .unwrap();
    let rest: Vec<String> = lines.map(|l| l.unwrap()).collect();
    let status = child.wait().unwrap();
    assert!(
        !status.success(),
        "an interrupted run must not look complete"
    );
    assert!(
        rest.iter().any(|l| l.contains("completed: false")),
        "{rest:?}"
    );
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(bundle.join("manifest.json")).unwrap())
            .unwrap();
    assert_eq!(manifest["completed"], false);
    let rounds = manifest["gail_rounds"].as_u64().unwrap();
    assert!(rounds >= 1 && rounds < 1_000_000, "{rounds}");
    // Still a valid bundle: it loads and scores.
    let f8 = json(&train(&["fig8", "--bundle", s(&bundle), "--json"]));
    assert!(f8["T5"]["expert"]["mean"].as_f64().is_some());
}

/// The shipped default bundle (assets/models/reach-bundle, made by `train gail` as assets/models/README.md
/// says) must show Fig. 8's finding on every task; GAIL must reach at least like the experts on
/// every task and move the handle more like them than PPO does on each task set; an idle hand
/// must not score like a demonstration.
#[test]
fn the_shipped_bundle_shows_the_papers_findings_on_every_task() {
    let bundle = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/models/reach-bundle");
    let f8 = json(&train(&["fig8", "--bundle", s(&bundle), "--json"]));
    let rows = f8.as_object().unwrap();
    assert_eq!(rows.len(), 12);
    for (task, row) in rows {
        let m = |k: &str| row[k]["mean"].as_f64().unwrap();
        assert!(
            m("expert") > m("ppo_uncorrected") && m("ppo_corrected") > m("ppo_uncorrected"),
            "{task}: {row}"
        );
    }
    let tmp = tempfile::tempdir().unwrap();
    let f7 = json(&train(&[
        "fig7",
        "--bundle",
        s(&bundle),
        "--out",
        s(tmp.path()),
        "--json",
    ]));
    let rows = f7["rows"].as_array().unwrap();
    for row in rows {
        let v = |k: &str| row[k].as_f64().unwrap();
        assert!(v("gail_return") >= v("expert_return"), "{row}");
    }
    // The handle: per task set, GAIL's roll is closer to the experts' than PPO's.
    for set in [0..8usize, 8..12] {
        let mean = |k: &str| {
            rows[set.clone()]
                .iter()
                .map(|r| r[k].as_f64().unwrap())
                .sum::<f64>()
                / set.len() as f64
        };
        assert!(
            mean("roll_error_gail_deg") < mean("roll_error_ppo_deg"),
            "{set:?}: {rows:?}"
        );
    }
    // A hand that never moves is no demonstration (every demo starts with a reaction time).
    let idle = tmp.path().join("idle.csv");
    let mut csv =
        String::from("t,u_pitch,u_yaw,u_insertion,u_roll,q_pitch,q_yaw,q_insertion,q_roll\n");
    for i in 0..200 {
        csv += &format!("{},0,0,0,0,0,0,0.28,0\n", i as f64 * 0.05);
    }
    std::fs::write(&idle, csv).unwrap();
    let sc = json(&train(&[
        "score",
        "--bundle",
        s(&bundle),
        "--data",
        s(&idle),
        "--task",
        "T0",
        "--json",
    ]));
    assert!(sc["d_w"].as_f64().unwrap() < 0.2, "{sc}");
}

/// Every file under `dir`, relative path → bytes.
fn files_under(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut std::collections::BTreeMap<String, Vec<u8>>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(root, &path, out);
            } else {
                let rel = path.strip_prefix(root).unwrap().display().to_string();
                out.insert(rel, std::fs::read(&path).unwrap());
            }
        }
    }
    let mut out = std::collections::BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

fn stderr_of(out: &std::process::Output) -> String {
    assert!(!out.status.success(), "expected a refusal");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// `train gail` on one machine and as stages (PPO in 3 units, train, evaluation in 2 units,
/// merge) write the same bundle and figures, byte for byte but the manifest's date, command
/// and timings; the stages refuse a missing unit and one of another protocol, naming them.
#[test]
fn the_stages_in_units_write_the_one_machine_bundle_byte_for_byte() {
    let tmp = tempfile::tempdir().unwrap();
    let config = tmp.path().join("config.json");
    // Two PPO seeds per task, so the train stage picks a best run from across units.
    std::fs::write(
        &config,
        r#"{"ppo_seeds": 2, "bc_epochs": 3, "skill": {"steps": 300}}"#,
    )
    .unwrap();
    let protocol = |episodes: &str| -> Vec<String> {
        [
            "--tasks",
            "T0,T9",
            "--seed",
            "3",
            "--rounds",
            "2",
            "--ppo-episodes",
            episodes,
            "--config",
            s(&config),
        ]
        .map(String::from)
        .to_vec()
    };
    let run = |head: &[&str], episodes: &str| {
        let mut args: Vec<String> = head.iter().map(|a| a.to_string()).collect();
        args.extend(protocol(episodes));
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        train(&refs)
    };
    let one = tmp.path().join("one");
    json(&run(
        &[
            "gail",
            "--bundle",
            s(&one.join("bundle")),
            "--figures",
            s(&one.join("figures")),
            "--json",
        ],
        "32",
    ));

    let dir = tmp.path().join("stages");
    let ppo_unit = |i: &str, dir: &Path, episodes: &str| {
        run(
            &[
                "gail",
                "--stage",
                "ppo",
                "--unit",
                i,
                "--units",
                "3",
                "--dir",
                s(dir),
                "--threads",
                "1",
                "--json",
            ],
            episodes,
        )
    };
    json(&ppo_unit("0", &dir, "32"));
    json(&ppo_unit("1", &dir, "32"));
    let train_stage = || {
        run(
            &["gail", "--stage", "train", "--dir", s(&dir), "--json"],
            "32",
        )
    };
    let why = stderr_of(&train_stage());
    assert!(
        why.contains("unit 2 of 3 missing") && why.contains("train gail --stage ppo"),
        "{why}"
    );
    // Unit 2 of another protocol (fewer PPO episodes): refused, both files named.
    let other = tmp.path().join("other");
    json(&ppo_unit("2", &other, "16"));
    std::fs::copy(
        other.join("gail-ppo-unit-2-of-3.json"),
        dir.join("gail-ppo-unit-2-of-3.json"),
    )
    .unwrap();
    let why = stderr_of(&train_stage());
    assert!(
        why.contains("gail-ppo-unit-2-of-3.json is a unit of another protocol")
            && why.contains("16 episodes")
            && why.contains("gail-ppo-unit-0-of-3.json"),
        "{why}"
    );
    json(&ppo_unit("2", &dir, "32"));
    // Whole PPO units, but the train stage asked for another protocol: refused.
    let why = stderr_of(&run(&["gail", "--stage", "train", "--dir", s(&dir)], "64"));
    assert!(why.contains("written for another protocol"), "{why}");
    assert!(!dir.join("gail-trained").exists());
    json(&train_stage());

    let evaluation_unit = |i: &str| {
        run(
            &[
                "gail",
                "--stage",
                "evaluation",
                "--unit",
                i,
                "--units",
                "2",
                "--dir",
                s(&dir),
                "--json",
            ],
            "32",
        )
    };
    json(&evaluation_unit("1"));
    let merge = || {
        train(&[
            "merge",
            s(&dir),
            "--bundle",
            s(&dir.join("bundle")),
            "--figures",
            s(&dir.join("figures")),
            "--json",
        ])
    };
    let why = stderr_of(&merge());
    assert!(
        why.contains("unit 0 of 2 missing") && why.contains("no partial bundle is written"),
        "{why}"
    );
    assert!(!dir.join("bundle").exists() && !dir.join("figures").exists());
    json(&evaluation_unit("0"));
    let merged = json(&merge());
    assert_eq!(merged["completed"], true);

    let (a, b) = (
        files_under(&one.join("bundle")),
        files_under(&dir.join("bundle")),
    );
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    assert!(
        a.keys().any(|k| k.starts_with("generators/T9")),
        "{:?}",
        a.keys()
    );
    for (rel, bytes) in &a {
        if rel != "manifest.json" {
            assert!(bytes == &b[rel], "bundle/{rel} differs");
        }
    }
    let (fa, fb) = (
        files_under(&one.join("figures")),
        files_under(&dir.join("figures")),
    );
    assert!(fa.contains_key("fig8.png") && fa.contains_key("fig7_table.md"));
    assert_eq!(fa, fb, "the figures differ");
    let manifest = |d: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(d.join("bundle/manifest.json")).unwrap()).unwrap()
    };
    let (ma, mb) = (manifest(&one), manifest(&dir));
    for field in [
        "files",
        "tasks",
        "config",
        "seed",
        "training_data_hash",
        "gail_rounds",
        "completed",
        "model_file",
    ] {
        assert_eq!(ma[field], mb[field], "manifest field {field}");
    }
    assert!(mb["stage_seconds"]["ppo"].as_f64().unwrap() > 0.0);
}
