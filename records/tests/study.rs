//! The study from the database: eq. (7) per test, improvements, the group t-test and the report.

use records::db::{Phase, Records, TrialRow};
use records::stats::{Summary, student};
use records::study::{StudyConfig, results, test_score, write_report};

fn trial(ordinal: i64, outcome: &str, time_s: f64) -> TrialRow {
    TrialRow {
        ordinal,
        target: Some("T1".into()),
        outcome: outcome.into(),
        time_s,
        d_w: Some(0.5),
        score: 50.0 - time_s,
        path_length_m: 0.1,
        contacts: 0,
        detail: "{}".into(),
    }
}

#[test]
fn tests_scores_improvements_and_the_group_comparison() {
    let dir = tempfile::tempdir().unwrap();
    let mut db = Records::open(&dir.path().join("records.sqlite")).unwrap();
    let config = StudyConfig::default();
    // Station group: pre-test slower with a failure, post-test faster.
    let mut station_improvements = Vec::new();
    for (k, (pre_time, post_time)) in [(20.0, 8.0), (25.0, 12.0), (18.0, 9.0)]
        .into_iter()
        .enumerate()
    {
        let name = format!("station {k}");
        db.set_group(&name, Some("station"), "2026-12-01").unwrap();
        let pre = db
            .begin_session(
                &name,
                &format!("2026-12-01T0{k}:00:00Z"),
                Phase::PreTest,
                "T1,T2",
                None,
            )
            .unwrap();
        let pre_trials = [trial(0, "reached", pre_time), trial(1, "timed_out", 30.0)];
        for t in &pre_trials {
            db.add_trial(pre, t).unwrap();
        }
        let practice = db
            .begin_session(
                &name,
                &format!("2026-12-02T0{k}:00:00Z"),
                Phase::Practice,
                "T1",
                None,
            )
            .unwrap();
        db.add_trial(practice, &trial(0, "reached", 10.0)).unwrap();
        let post = db
            .begin_session(
                &name,
                &format!("2026-12-03T0{k}:00:00Z"),
                Phase::PostTest,
                "T1,T2",
                None,
            )
            .unwrap();
        let post_trials = [
            trial(0, "reached", post_time),
            trial(1, "reached", post_time),
        ];
        for t in &post_trials {
            db.add_trial(post, t).unwrap();
        }
        let (a, b) = (
            test_score(&config, &pre_trials),
            test_score(&config, &post_trials),
        );
        assert_eq!(a, 300.0 - (pre_time + 30.0) - 100.0, "eq. (7)");
        station_improvements.push(b - a);
    }
    // Box group: entered by hand.
    let box_improvements = [40.0, 55.0, 35.0];
    for (k, imp) in box_improvements.iter().enumerate() {
        let name = format!("box {k}");
        db.set_group(&name, Some("box"), "2026-12-01").unwrap();
        db.enter_score(&name, Phase::PreTest, 100.0, "2026-12-01")
            .unwrap();
        db.enter_score(&name, Phase::PostTest, 100.0 + imp, "2026-12-05")
            .unwrap();
    }
    let study = results(&db, &config).unwrap();
    assert_eq!(study.trainees.len(), 6);
    let s0 = study
        .trainees
        .iter()
        .find(|t| t.trainee == "station 0")
        .unwrap();
    assert_eq!(s0.improvement, Some(station_improvements[0]));
    assert_eq!(s0.practice_curve, vec![40.0]);
    let c = study.comparison.clone().expect("two groups");
    // Groups in alphabetical order: box, then station.
    assert_eq!((c.a.as_str(), c.b.as_str()), ("box", "station"));
    let expected = student(
        &Summary::of(&box_improvements).unwrap(),
        &Summary::of(&station_improvements).unwrap(),
    )
    .unwrap();
    assert_eq!(c.student, expected);
    let written = write_report(&dir.path().join("report"), &study).unwrap();
    assert_eq!(written.len(), 4);
    let html = std::fs::read_to_string(dir.path().join("report/index.html")).unwrap();
    assert!(html.contains("station 2") && html.contains(&format!("{:.3}", c.student.t)));
}
