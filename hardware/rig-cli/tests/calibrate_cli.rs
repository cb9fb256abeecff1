//! The workbench from the command line: a recording from the simulated rig over a real
//! pseudo-terminal, then `rig calibrate` finds the effects the rig's true model hides.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};

use twin::actuator::EffectKind;
use twin::joints::Joint;

const RIG: &str = env!("CARGO_BIN_EXE_rig");

struct SimDevice(Child, String);

impl SimDevice {
    fn spawn() -> SimDevice {
        let mut child = Command::new(RIG)
            .arg("sim-device")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        SimDevice(child, line.trim().to_string())
    }
}

impl Drop for SimDevice {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn rig(args: &[&str]) -> std::process::Output {
    Command::new(RIG).args(args).output().unwrap()
}

fn ok_json(args: &[&str]) -> serde_json::Value {
    let out = rig(args);
    assert!(
        out.status.success(),
        "rig {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "stdout of {args:?} is not one JSON object ({e}): {}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

#[test]
fn recorded_on_the_simulated_rig_the_hidden_effects_are_found_one_by_one() {
    let dev = SimDevice::spawn();
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let out = rig(&[
        "calibrate",
        "excitation",
        "--seconds",
        "25",
        "--out",
        &p("cmd.csv"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = rig(&[
        "record",
        "--port",
        &dev.1,
        "--commands",
        &p("cmd.csv"),
        "--out",
        &p("meas.csv"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // The engineer's loop: diagnose, add the top significant effect, refit, again.
    let meas = p("meas.csv");
    let mut model: Option<String> = None;
    let mut found = Vec::new();
    let mut tip_errors = Vec::new();
    let mut last = serde_json::Value::Null;
    for revision in 1..=7 {
        let mut args = vec!["calibrate", "diagnose", "--data", meas.as_str()];
        let model_arg = model.clone();
        if let Some(m) = &model_arg {
            args.extend(["--model", m.as_str()]);
        }
        args.push("--json");
        let d = ok_json(&args);
        last = d.clone();
        tip_errors.push(d["baseline"]["tip_rmse_mm"].as_f64().unwrap());
        let Some(top) = d["candidates"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["significant"].as_bool().unwrap())
            .cloned()
        else {
            break;
        };
        let add = format!(
            "{}:{}",
            top["effect"].as_str().unwrap(),
            top["joint"].as_str().unwrap()
        );
        found.push(add.clone());
        let next = p(&format!("rev{revision}.toml"));
        let mut fit = vec![
            "calibrate",
            "fit",
            "--data",
            meas.as_str(),
            "--add",
            &add,
            "--out",
            &next,
            "--json",
        ];
        if let Some(m) = &model_arg {
            fit.extend(["--model", m.as_str()]);
        }
        let f = ok_json(&fit);
        // The joint the effect was added to gets better (roll cannot move the tip, so the
        // tip error is checked over the revisions below).
        let joint = top["joint"].as_str().unwrap();
        let before = f["before"]["rmse"][joint].as_f64().unwrap();
        let after = f["after"]["rmse"][joint].as_f64().unwrap();
        assert!(
            after < before,
            "adding {add} after {found:?}: {joint} error {before} -> {after}; {f}"
        );
        model = Some(next);
    }
    for truth in [
        (EffectKind::Gravity, Joint::Pitch),
        (EffectKind::Delay, Joint::Pitch),
        (EffectKind::Coulomb, Joint::Yaw),
        (EffectKind::Backlash, Joint::Insertion),
        (EffectKind::Quantization, Joint::Roll),
    ] {
        let name = format!("{}:{}", truth.0, truth.1);
        let last_roll: Vec<&serde_json::Value> = last["candidates"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|c| c["joint"] == "roll")
            .collect();
        assert!(
            found.contains(&name),
            "{name} not found; found {found:?}; last roll candidates {last_roll:?}"
        );
    }
    assert!(
        tip_errors.windows(2).all(|w| w[1] <= w[0] * 1.02),
        "the error must fall revision by revision: {tip_errors:?}"
    );
    assert!(
        tip_errors.last().unwrap() < &(0.3 * tip_errors[0]),
        "{tip_errors:?}"
    );
    // Every revision was recorded beside the models.
    let history = std::fs::read_to_string(dir.path().join("calibration-history.jsonl")).unwrap();
    assert_eq!(history.lines().count(), found.len());

    // The report renders, with plots, and names what is (still) missing; beside the last
    // revision it also shows the error falling revision by revision.
    let last_model = model.clone().unwrap();
    let out = rig(&[
        "calibrate",
        "report",
        "--data",
        &p("meas.csv"),
        "--model",
        &last_model,
        "--out",
        &p("final"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(dir.path().join("final/history.png").exists());
    assert!(
        std::fs::read_to_string(dir.path().join("final/index.html"))
            .unwrap()
            .contains("No effect of the catalogue removes a significant share")
    );
    let out = rig(&[
        "calibrate",
        "report",
        "--data",
        &p("meas.csv"),
        "--out",
        &p("report"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let html = std::fs::read_to_string(dir.path().join("report/index.html")).unwrap();
    assert!(
        html.contains("Missing:"),
        "the nominal model lacks effects, the verdict must say so"
    );
    for png in [
        "overlay.png",
        "residual_velocity.png",
        "candidates.png",
        "command_correlation.png",
    ] {
        let bytes = std::fs::read(dir.path().join("report").join(png)).unwrap();
        assert_eq!(&bytes[..4], b"\x89PNG", "{png}");
    }
}

#[test]
fn bad_input_is_refused_with_its_place() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name);
    let header = "t,u_pitch,u_yaw,u_insertion,u_roll,q_pitch,q_yaw,q_insertion,q_roll";
    let rows: Vec<String> = (0..40)
        .map(|i| format!("{},0.1,0,0,0,0,0,0.28,0", i as f64 * 0.01))
        .collect();
    let good = format!("{header}\n{}\n", rows.join("\n"));
    let cases = [
        (
            "missing.csv",
            good.replace(",q_roll", "").replace(",0.28,0\n", ",0.28\n"),
            vec!["missing.csv:1", "q_roll", "missing column"],
        ),
        (
            "nan.csv",
            good.replacen("0.05,0.1,", "0.05,NaN,", 1),
            vec!["nan.csv:7", "u_pitch", "finite"],
        ),
        (
            "gap.csv",
            good.replacen("0.05,0.1,", "0.055,0.1,", 1),
            vec!["gap.csv:7", "t", "non-uniform"],
        ),
    ];
    for (name, text, needles) in cases {
        std::fs::write(p(name), text).unwrap();
        let out = rig(&[
            "calibrate",
            "compare",
            "--data",
            p(name).to_str().unwrap(),
            "--json",
        ]);
        assert!(!out.status.success());
        assert!(out.stdout.is_empty(), "nothing on stdout for an error");
        let err = String::from_utf8_lossy(&out.stderr);
        for n in needles {
            assert!(err.contains(n), "{name}: `{n}` not in {err}");
        }
    }
    std::fs::write(p("good.csv"), &good).unwrap();
    for (name, toml, needles) in [
        (
            "unknown.toml",
            "[joints.yaw.effects.magic]\nx = 1.0\n",
            vec![
                "unknown.toml:1",
                "joints.yaw.effects.magic",
                "unknown effect",
            ],
        ),
        (
            "negative.toml",
            "[joints.pitch]\ntau = -0.04\n",
            vec!["negative.toml:2", "joints.pitch.tau"],
        ),
    ] {
        std::fs::write(p(name), toml).unwrap();
        let out = rig(&[
            "calibrate",
            "diagnose",
            "--data",
            p("good.csv").to_str().unwrap(),
            "--model",
            p(name).to_str().unwrap(),
        ]);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        for n in needles {
            assert!(err.contains(n), "{name}: `{n}` not in {err}");
        }
    }
    // Every effect may sit on every joint now (rig-model.md §3); what is refused is a term
    // that names something unknown, a starting value that is not a number, a recording that
    // commands one joint twice, and a log that goes back in time. Nothing is written.
    let out_model = p("never.toml");
    let refused = |args: &[&str], needles: &[&str]| {
        let out = rig(args);
        assert!(!out.status.success(), "{args:?} succeeded");
        let err = String::from_utf8_lossy(&out.stderr);
        for n in needles {
            assert!(err.contains(n), "{args:?}: `{n}` not in {err}");
        }
        assert!(!out_model.exists(), "{args:?} wrote a model");
    };
    let good_path = p("good.csv");
    let good_path = good_path.to_str().unwrap();
    let never = out_model.to_str().unwrap();
    refused(
        &[
            "calibrate",
            "fit",
            "--data",
            good_path,
            "--add-term",
            "yaw:ripple=-m*sin(24*th)",
            "--param",
            "m=1",
            "--hold",
            "z",
            "--out",
            never,
        ],
        &["--hold", "`z`"],
    );
    // Every parameter is declared: one without a starting value is an unknown name.
    refused(
        &[
            "calibrate",
            "fit",
            "--data",
            good_path,
            "--add-term",
            "yaw:ripple=-m*sin(24*th+q)",
            "--param",
            "m=1",
            "--out",
            never,
        ],
        &["unknown name `q` at column 14", "--param q=VALUE"],
    );
    refused(
        &[
            "calibrate",
            "fit",
            "--data",
            good_path,
            "--add-term",
            "yaw:ripple=-m*sin(24*th)",
            "--param",
            "m=one",
            "--out",
            never,
        ],
        &["m=one", "not a finite number"],
    );
    // Another joint's reference is not a variable (its angle, velocity and command are), and
    // it is not a parameter either: refused with its column, nothing fitted.
    refused(
        &[
            "calibrate",
            "fit",
            "--data",
            good_path,
            "--add-term",
            "yaw:cpl=-kc*r_roll",
            "--param",
            "kc=0.5",
            "--out",
            never,
        ],
        &[
            "unknown name `r_roll` at column 5",
            "of another joint (roll) a term reads th_roll, w_roll, u_roll",
        ],
    );
    std::fs::write(
        p("term.toml"),
        "[joints.yaw.effects.custom.ripple]\nexpr = \"-m * sin(24 * th + q)\"\nm = 1.0\n",
    )
    .unwrap();
    refused(
        &[
            "calibrate",
            "fit",
            "--data",
            good_path,
            "--model",
            p("term.toml").to_str().unwrap(),
            "--out",
            never,
        ],
        &[
            "term.toml:2",
            "joints.yaw.effects.custom.ripple",
            "unknown name `q`",
        ],
    );
    std::fs::write(
        p("held.toml"),
        "[joints.yaw.effects.custom.ripple]\nexpr = \"-m * sin(24 * th)\"\nm = [1.0]\n",
    )
    .unwrap();
    refused(
        &[
            "calibrate",
            "fit",
            "--data",
            good_path,
            "--model",
            p("held.toml").to_str().unwrap(),
            "--out",
            never,
        ],
        &[
            "held.toml:3",
            "joints.yaw.effects.custom.ripple.m",
            "a number or { value",
        ],
    );
    std::fs::write(
        p("twice.csv"),
        "t,u_roll,p_roll,q_roll\n0,0,0,0\n0.01,0,0,0\n",
    )
    .unwrap();
    refused(
        &[
            "calibrate",
            "fit",
            "--data",
            p("twice.csv").to_str().unwrap(),
            "--out",
            never,
        ],
        &["twice.csv:1", "p_roll", "not both"],
    );
    std::fs::write(
        p("log.csv"),
        "stamp,p_roll,q_roll\n0.0,0,0\n0.007,0.1,0\n0.005,0.2,0\n",
    )
    .unwrap();
    refused(
        &[
            "calibrate",
            "import",
            "--data",
            p("log.csv").to_str().unwrap(),
            "--period",
            "0.01",
            "--time-column",
            "stamp",
            "--out",
            never,
        ],
        &["log.csv:4", "stamp", "does not increase"],
    );
}

/// A start with a log-space parameter near zero (k ≈ 2·10⁻¹⁰, where a loop on a BAM run
/// leaves the velocity feed-forward) once let the fit run k off to infinity: the model it
/// printed had k = inf and an infinite error. A fit never ends worse than it started.
#[test]
fn a_fit_never_hands_back_a_model_worse_than_its_start() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("start.toml");
    std::fs::write(
        &model,
        "[joints.roll]\nk = 1.7558483791568134e-10\ntau = 0.023170664961829866\n\
         [joints.roll.effects.coulomb]\nc = 4.82485726053945\n\
         [joints.roll.effects.gravity]\ng = 88.97213021210396\np = -0.08304402371671236\n\
         [joints.roll.effects.load_friction]\nmu = 0.38458729786732293\n\
         [joints.roll.effects.position_loop]\nkp = 2349.5025765928776\n",
    )
    .unwrap();
    let bam = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../assets/data/bam-sts3032/csv"
    );
    let j = ok_json(&[
        "calibrate",
        "fit",
        "--data",
        &format!("{bam}/m0.3247_l0.05_kp32_sin_sin.csv"),
        "--validate",
        &format!("{bam}/m0.3247_l0.05_kp32_up_and_down.csv"),
        "--model",
        model.to_str().unwrap(),
        "--add-term",
        "roll:drag=-b*w*abs(w)",
        "--param",
        "b=0.1",
        "--json",
    ]);
    let before = j["before"]["rmse"]["roll"].as_f64().unwrap();
    let after = j["after"]["rmse"]["roll"].as_f64().expect("a finite error");
    assert!(
        after.is_finite() && after < 1.05 * before,
        "{before} → {after}"
    );
    let k = j["model"]["roll"]["k"].as_f64().expect("a finite k");
    assert!(k.is_finite(), "k = {k}");
}

/// A benchmark case saved with `--save` is a recording and a model file `rig calibrate` takes:
/// the truth compared on its own recording ends within its floor, and the case's line names
/// the same lesson the saved recording's loop ends on.
#[test]
fn a_saved_benchmark_case_is_taken_through_calibrate_by_hand() {
    let dir = tempfile::tempdir().unwrap();
    let saved = dir.path().to_str().unwrap();
    let out = rig(&[
        "bench", "recovery", "--case", "1000243", "--json", "--save", saved,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let json: serde_json::Value =
        serde_json::from_str(&stdout[stdout.find("\n{").expect("the JSON after the table")..])
            .unwrap();
    let outcome = &json["outcomes"][0];
    let csv = dir.path().join("case-1000243.csv");
    let truth = dir.path().join("case-1000243.truth.toml");
    let csv = csv.to_str().unwrap();
    let truth = truth.to_str().unwrap();
    let compared = ok_json(&[
        "calibrate",
        "compare",
        "--data",
        csv,
        "--model",
        truth,
        "--json",
    ]);
    let joints = compared["joints"].as_array().unwrap();
    assert!(!joints.is_empty(), "{compared}");
    let looped = ok_json(&["calibrate", "loop", "--data", csv, "--json"]);
    // A case that hides nothing: the bench's lesson is that nothing was added, and so is
    // the loop's on the saved file.
    assert_eq!(outcome["truth"], "none", "{outcome}");
    let added: Vec<String> = Joint::ALL
        .iter()
        .filter_map(|j| looped["model"][j.name()]["effects"].as_object())
        .flat_map(|e| e.keys().cloned().collect::<Vec<_>>())
        .collect();
    assert_eq!(
        outcome["lesson"] == "none",
        added.is_empty(),
        "{outcome} against {added:?}"
    );
}

/// `--list` names the cases a seed draws without running them, and a number it prints is the
/// case `--case` runs: the same description.
#[test]
fn the_recovery_list_names_the_cases_case_runs() {
    let out = rig(&[
        "bench", "recovery", "--cases", "12", "--seed", "5", "--list",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let listed = String::from_utf8_lossy(&out.stdout).into_owned();
    let lines: Vec<&str> = listed.lines().collect();
    assert_eq!(lines.len(), 12, "{listed}");
    let numbers: Vec<u64> = lines
        .iter()
        .map(|l| {
            l.split('\t')
                .next()
                .unwrap()
                .parse()
                .expect("a case number")
        })
        .collect();
    assert_eq!(numbers[0], 5 * 1_000_003, "{listed}");
    assert!(numbers.windows(2).all(|w| w[1] == w[0] + 1), "{listed}");
    // The first case that hides nothing is quick to run; its line must be the listed one.
    let (number, line) = numbers
        .iter()
        .zip(&lines)
        .find(|(_, l)| l.split('\t').nth(1) == Some("no effect"))
        .map(|(n, l)| (*n, *l))
        .unwrap_or((numbers[0], lines[0]));
    let out = rig(&[
        "bench",
        "recovery",
        "--case",
        &number.to_string(),
        "--verbose",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let description = line.splitn(3, '\t').nth(2).unwrap();
    assert!(
        stderr.contains(&format!("{number}: {description} ->")),
        "{line} against {stderr}"
    );
}

#[test]
fn the_loop_says_which_path_it_tried_again_and_which_it_kept() {
    // A cogging ripple and an acceleration limit on roll (case 1000035 of the recovery
    // bench): the first path takes Stribeck and ends unexplained; the path without it ends
    // on the truth.
    let csv = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../identify/tests/data/cogging-and-accel-limit.csv"
    );
    let looped = ok_json(&["calibrate", "loop", "--data", csv, "--json"]);
    let retries = looped["retries"].as_array().expect("retries");
    assert!(
        retries.iter().any(|r| r["joint"] == "roll"
            && r["without"] == "stribeck"
            && r["best_so_far"] == true
            && r["rmse_retry"].as_f64() < r["rmse_first"].as_f64()),
        "{retries:?}"
    );
    let mut effects: Vec<String> = looped["model"]["roll"]["effects"]
        .as_object()
        .expect("roll's effects")
        .keys()
        .cloned()
        .collect();
    effects.sort();
    assert_eq!(effects, ["accel_limit", "cogging"], "{looped}");
    // The steps are the kept path's: none adds Stribeck.
    let steps = looped["steps"].as_array().unwrap();
    assert!(
        steps.iter().all(|s| s["added"] != "stribeck:roll"),
        "{steps:?}"
    );
}
