//! `station study ttest`: the summary-statistics calculator instructors use on published
//! tables; the paper's Table I is the first check.

use std::process::Command;

fn station(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_station"))
        .args(args)
        .output()
        .expect("station runs")
}

fn succeeded(out: &std::process::Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn table_one_from_the_command_line() {
    let out = station(&[
        "study",
        "ttest",
        "--a",
        "178.48,86.97,25",
        "--b",
        "101.96,75.97,25",
        "--json",
    ]);
    succeeded(&out);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!((v["t"].as_f64().unwrap() - 3.313).abs() < 5e-4, "{v}");
    assert_eq!(v["df"].as_f64().unwrap(), 48.0);
    assert!(v["p_two_sided"].as_f64().unwrap() < 0.005);
    let out = station(&[
        "study",
        "ttest",
        "--a",
        "10,2,8",
        "--b",
        "12.5,5,15",
        "--welch",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // scipy.stats.ttest_ind_from_stats(..., equal_var=False): t = -1.69842, p = 0.104895.
    assert!(
        (v["t"].as_f64().unwrap() + 1.6984155512168935).abs() < 1e-9,
        "{v}"
    );
    assert!(
        (v["p_two_sided"].as_f64().unwrap() - 0.10489503753384327).abs() < 1e-9,
        "{v}"
    );
}

#[test]
fn bad_summaries_are_named_and_help_lists_the_subcommands() {
    let out = station(&["study", "ttest", "--a", "178.48,86.97", "--b", "1,1,5"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--a") && err.contains("MEAN,SD,N"), "{err}");
    let out = station(&["study", "ttest", "--a", "1,1,1", "--b", "1,1,5"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("at least 2"));
    let help = String::from_utf8_lossy(&station(&["--help"]).stdout).to_string();
    assert!(help.contains("study"), "{help}");
}

#[test]
fn groups_and_hand_entered_scores_make_a_report() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let data = data.to_str().unwrap();
    let improvements = [
        ("s1", "station", 80.0),
        ("s2", "station", 95.0),
        ("b1", "box", 30.0),
        ("b2", "box", 50.0),
    ];
    for (name, group, imp) in improvements {
        let out = station(&[
            "--data-dir",
            data,
            "study",
            "group",
            "--trainee",
            name,
            "--group",
            group,
        ]);
        succeeded(&out);
        let post = format!("{}", 100.0 + imp);
        let out = station(&[
            "--data-dir",
            data,
            "study",
            "enter",
            "--trainee",
            name,
            "--pre",
            "100",
            "--post",
            &post,
        ]);
        succeeded(&out);
    }
    let report = dir.path().join("report");
    let out = station(&[
        "--data-dir",
        data,
        "study",
        "report",
        "--out",
        report.to_str().unwrap(),
        "--json",
    ]);
    succeeded(&out);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let c = &v["comparison"];
    assert_eq!(c["a"], "box");
    assert_eq!(c["summary_b"]["mean"].as_f64().unwrap(), 87.5);
    // Box 30, 50 against station 80, 95: pooled t by hand = (40 − 87.5) / sqrt(((200 + 112.5)/2)·(1/2 + 1/2)).
    let t = (40.0 - 87.5) / ((200.0f64 + 112.5) / 2.0).sqrt();
    assert!(
        (c["student"]["t"].as_f64().unwrap() - t).abs() < 1e-9,
        "{c}"
    );
    for f in ["index.html", "improvement.png", "curves.png", "study.json"] {
        assert!(report.join(f).is_file(), "{f}");
    }
    // Nothing to enter is refused.
    let out = station(&["--data-dir", data, "study", "enter", "--trainee", "x"]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn a_trainees_trials_export_as_csv_and_a_wrong_name_is_said() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let data = data.to_str().unwrap();
    let out = station(&[
        "--data-dir",
        data,
        "study",
        "demo",
        "--trainee",
        "Demo, D.",
        "--sessions",
        "3",
    ]);
    succeeded(&out);
    let csv_path = dir.path().join("demo.csv");
    let out = station(&[
        "--data-dir",
        data,
        "records",
        "export",
        "--trainee",
        "Demo, D.",
        "--out",
        csv_path.to_str().unwrap(),
    ]);
    succeeded(&out);
    let csv = std::fs::read_to_string(&csv_path).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert!(
        lines[0].starts_with("trainee,group,station,session_started,phase"),
        "{}",
        lines[0]
    );
    assert!(lines.len() > 3, "{csv}");
    assert!(
        lines[1..].iter().all(|l| l.starts_with("\"Demo, D.\",")),
        "{csv}"
    );
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        said.contains(&format!("{} trials", lines.len() - 1)),
        "{said}"
    );

    let out = station(&[
        "--data-dir",
        data,
        "records",
        "export",
        "--trainee",
        "Nobody",
        "--out",
        dir.path().join("none.csv").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no trainee named \"Nobody\""));
    assert!(
        !dir.path().join("none.csv").exists(),
        "nothing half-written"
    );
}
