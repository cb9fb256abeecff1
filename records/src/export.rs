//! A trainee's or a group's trials as CSV, one row per trial, for a spreadsheet or a
//! statistics package: who, where, when, which part of the study, and every measure the
//! station stores of the trial.

use crate::db::{Records, RecordsError};

/// Whose trials.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Selection {
    Trainee(String),
    Group(String),
    Everyone,
}

/// The header row, in the order every row follows.
pub const COLUMNS: &[&str] = &[
    "trainee",
    "group",
    "station",
    "session_started",
    "phase",
    "tasks",
    "trial",
    "target",
    "outcome",
    "time_s",
    "d_w",
    "score",
    "path_length_m",
    "contacts",
];

/// One CSV field: quoted where it holds a comma, a quote, a line break or leading or trailing
/// spaces (RFC 4180), and a text that a spreadsheet would run as a formula (`=`, `+`, `-`,
/// `@` first) prefixed with `'` so a name never becomes a command.
fn field(text: &str) -> String {
    let guarded = if text.starts_with(['=', '+', '-', '@']) && text.parse::<f64>().is_err() {
        format!("'{text}")
    } else {
        text.to_string()
    };
    if guarded.contains([',', '"', '\n', '\r']) || guarded.trim() != guarded {
        format!("\"{}\"", guarded.replace('"', "\"\""))
    } else {
        guarded
    }
}

fn number(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        String::new()
    }
}

/// The selected trials as CSV text (a header, then one row per trial, oldest session first
/// per trainee, trainees by name); the count of trials. A selection that matches no trainee is
/// an error naming it, not an empty file.
pub fn trials_csv(db: &Records, selection: &Selection) -> Result<(String, usize), RecordsError> {
    let trainees: Vec<(String, Option<String>)> = db
        .trainees()?
        .into_iter()
        .filter(|(name, group)| match selection {
            Selection::Trainee(t) => name == t,
            Selection::Group(g) => group.as_deref() == Some(g.as_str()),
            Selection::Everyone => true,
        })
        .collect();
    if trainees.is_empty() {
        let what = match selection {
            Selection::Trainee(t) => format!("no trainee named {t:?}"),
            Selection::Group(g) => format!("no trainee in group {g:?}"),
            Selection::Everyone => "no trainees yet".to_string(),
        };
        return Err(db.fail(what));
    }
    let mut out = COLUMNS.join(",");
    out.push_str("\r\n");
    let mut count = 0;
    for (name, group) in &trainees {
        for (session, trials) in db.history(name)? {
            for t in trials {
                let row = [
                    field(name),
                    field(group.as_deref().unwrap_or("")),
                    field(session.station.as_deref().unwrap_or("")),
                    field(&session.started),
                    field(session.phase.as_str()),
                    field(&session.tasks),
                    t.ordinal.to_string(),
                    field(t.target.as_deref().unwrap_or("")),
                    field(&t.outcome),
                    number(t.time_s),
                    t.d_w.map_or(String::new(), number),
                    number(t.score),
                    number(t.path_length_m),
                    t.contacts.to_string(),
                ];
                out.push_str(&row.join(","));
                out.push_str("\r\n");
                count += 1;
            }
        }
    }
    Ok((out, count))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::db::{Phase, TrialRow};

    #[test]
    fn fields_that_would_break_a_row_or_run_as_a_formula_are_quoted() {
        assert_eq!(field("plain"), "plain");
        assert_eq!(field("Smith, J."), "\"Smith, J.\"");
        assert_eq!(field("say \"hi\""), "\"say \"\"hi\"\"\"");
        assert_eq!(field("two\nlines"), "\"two\nlines\"");
        assert_eq!(field("=HYPERLINK(\"x\")"), "\"'=HYPERLINK(\"\"x\"\")\"");
        assert_eq!(field("@SUM(A1)"), "'@SUM(A1)");
        assert_eq!(field("-3.5"), "-3.5");
        assert_eq!(field(" padded"), "\" padded\"");
    }

    #[test]
    fn a_group_exports_its_trainees_trials_and_nobody_elses() {
        let dir = tempfile::tempdir().unwrap();
        let mut db = Records::open(&dir.path().join("r.sqlite")).unwrap();
        for (name, group, n) in [
            ("Ann, A.", "station", 2),
            ("Bo", "box", 1),
            ("Cy", "station", 1),
        ] {
            db.set_group(name, Some(group), "2026-12-01T08:00:00Z")
                .unwrap();
            let s = db
                .begin_session(name, "2026-12-01T09:00:00Z", Phase::PreTest, "T1,T2", None)
                .unwrap();
            for k in 0..n {
                db.add_trial(
                    s,
                    &TrialRow {
                        ordinal: k,
                        target: Some(format!("T{}", k + 1)),
                        outcome: "reached".into(),
                        time_s: 4.25,
                        d_w: if k == 0 { Some(0.5) } else { None },
                        score: 61.5,
                        path_length_m: 0.31,
                        contacts: 2,
                        detail: "{}".into(),
                    },
                )
                .unwrap();
            }
        }
        let (csv, n) = trials_csv(&db, &Selection::Group("station".into())).unwrap();
        assert_eq!(n, 3);
        let lines: Vec<&str> = csv.split("\r\n").filter(|l| !l.is_empty()).collect();
        assert_eq!(lines[0], COLUMNS.join(","));
        assert_eq!(
            lines[1],
            "\"Ann, A.\",station,,2026-12-01T09:00:00Z,pre_test,\"T1,T2\",0,T1,reached,4.25,0.5,61.5,0.31,2"
        );
        // No D_w: an empty field, not a zero.
        assert!(lines[2].contains(",reached,4.25,,61.5,"), "{}", lines[2]);
        assert!(lines[3].starts_with("Cy,"));
        assert!(!csv.contains("Bo,"));
        let (_, n) = trials_csv(&db, &Selection::Trainee("Bo".into())).unwrap();
        assert_eq!(n, 1);
        let e = trials_csv(&db, &Selection::Group("nobody".into()))
            .unwrap_err()
            .to_string();
        assert!(e.contains("no trainee in group \"nobody\""), "{e}");
    }
}
