//! Several recordings from the command line: one model fitted to all of them (`--data A
//! --data B --validate C`), and `rig calibrate repeat`, which says per parameter whether the
//! recordings agree.

use std::process::Command;

use identify::standard_excitation;
use twin::actuator::{ActuatorModel, Effect, MeasurementNoise};
use twin::board::HOME;
use twin::joints::{Joint, JointVector};
use twin::measurement::Measurement;
use twin::model_file::save_model;

const RIG: &str = env!("CARGO_BIN_EXE_rig");

fn rig(args: &[&str]) -> std::process::Output {
    Command::new(RIG).args(args).output().unwrap()
}

fn with_coulomb(c: f64) -> ActuatorModel {
    let mut m = ActuatorModel::nominal();
    m.joint_mut(Joint::Yaw).set_effect(Effect::Coulomb { c });
    m
}

fn save_day(
    dir: &std::path::Path,
    name: &str,
    truth: &ActuatorModel,
    scale: f64,
    seed: u64,
) -> String {
    let commands: Vec<JointVector> = standard_excitation(20.0, 0.01)
        .into_iter()
        .map(|u| u.map(|x| scale * x))
        .collect();
    let noise = MeasurementNoise {
        std: [1e-4, 1e-4, 2e-5, 1e-4],
        seed,
    };
    let path = dir.join(name);
    Measurement::simulated(truth, HOME, commands, 0.01, Some(&noise))
        .save(&path)
        .unwrap();
    path.to_str().unwrap().to_string()
}

#[test]
fn several_recordings_fit_one_model_and_repeat_says_where_they_disagree() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model.toml");
    save_model(&with_coulomb(0.2), &model).unwrap();
    let model = model.to_str().unwrap();
    let truth = with_coulomb(0.35);
    let a = save_day(dir.path(), "a.csv", &truth, 1.0, 1);
    let b = save_day(dir.path(), "b.csv", &truth, 0.8, 2);
    let c = save_day(dir.path(), "c.csv", &truth, 0.9, 3);
    let worn = save_day(dir.path(), "worn.csv", &with_coulomb(0.35 * 1.3), 0.8, 4);

    // Several --data need a recording to judge on.
    let out = rig(&[
        "calibrate",
        "fit",
        "--data",
        &a,
        "--data",
        &b,
        "--model",
        model,
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--validate"));

    let out = rig(&[
        "calibrate",
        "fit",
        "--data",
        &a,
        "--data",
        &b,
        "--validate",
        &c,
        "--model",
        model,
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let fitted: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let c_fit = fitted["model"]["yaw"]["effects"]["coulomb"]["c"]
        .as_f64()
        .unwrap_or_else(|| panic!("{fitted}"));
    assert!((c_fit - 0.35).abs() < 0.02 * 0.35, "c = {c_fit}");

    // The report names every recording the model was fitted to, and the one it was judged on.
    let pages = dir.path().join("report");
    let out = rig(&[
        "calibrate",
        "report",
        "--data",
        &a,
        "--data",
        &b,
        "--validate",
        &c,
        "--model",
        model,
        "--out",
        pages.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let page = std::fs::read_to_string(pages.join("index.html")).unwrap();
    assert!(
        page.contains(&format!("<code>{a}</code> + <code>{b}</code>"))
            && page.contains(&format!("free-run simulation of <code>{c}</code>")),
        "{}",
        &page[..page.len().min(2000)]
    );

    // The same rig twice agrees; a friction grown by 30 % disagrees there only.
    let same = rig(&[
        "calibrate",
        "repeat",
        "--data",
        &a,
        "--data",
        &b,
        "--model",
        model,
        "--json",
    ]);
    assert!(
        same.status.success(),
        "{}",
        String::from_utf8_lossy(&same.stderr)
    );
    let same: serde_json::Value = serde_json::from_slice(&same.stdout).unwrap();
    let verdicts = |v: &serde_json::Value| -> Vec<(String, String, String)> {
        v["parameters"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| {
                (
                    p["joint"].as_str().unwrap().to_string(),
                    p["name"].as_str().unwrap().to_string(),
                    p["agreement"].as_str().unwrap().to_string(),
                )
            })
            .collect()
    };
    let all_same = verdicts(&same);
    assert!(
        all_same
            .iter()
            .any(|(j, n, _)| j == "yaw" && n == "coulomb.c")
    );
    assert!(
        all_same.iter().all(|(_, _, a)| a == "agree"),
        "{all_same:?}"
    );
    let changed = rig(&[
        "calibrate",
        "repeat",
        "--data",
        &a,
        "--data",
        &worn,
        "--model",
        model,
    ]);
    assert!(
        changed.status.success(),
        "{}",
        String::from_utf8_lossy(&changed.stderr)
    );
    let text = String::from_utf8_lossy(&changed.stdout);
    assert!(text.contains("yaw coulomb.c: disagree"), "{text}");
    assert_eq!(text.matches(": disagree").count(), 1, "{text}");
    // One recording is not a repeatability check.
    let out = rig(&["calibrate", "repeat", "--data", &a]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("two recordings"));
}
