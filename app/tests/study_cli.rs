//! `station study ttest`: the summary-statistics calculator instructors use on published
//! tables; the paper's Table I is the first check.

use std::process::Command;

fn station(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_station"))
        .args(args)
        .output()
        .expect("station runs")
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
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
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
