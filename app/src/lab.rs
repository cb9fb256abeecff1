//! The instructor's view of the lab: every trainee in the records (the station's own file, or
//! the lab's server across stations) with their course step, their last session, their
//! standing against each task's gate and a CUSUM learning curve per task. A plain computation
//! over what the lookups worker read: it runs there, never in a frame.
//!
//! A CUSUM attempt fails when it misses any part of its task's gate (`gates.rs`; a task the
//! bundle has no gate for fails when it is not reached), so "proficient by CUSUM" and "passed
//! the gate" judge the same attempts, one by a run of two, the other by a rate.

use records::courses::CourseBook;
use records::cusum::{Curve, CusumTest};
use twin::board::TargetId;

use crate::gates::{Gate, Miss, progress};
use crate::lookups::History;
use crate::practice::{Outcome, TrialResult};

/// One task of one trainee.
#[derive(Clone, Debug, PartialEq)]
pub struct TaskRow {
    pub target: TargetId,
    pub attempts: usize,
    /// Met its gate on the consecutive attempts it asks.
    pub passed: bool,
    /// The CUSUM curve of the attempts (a failure: any part of the gate missed).
    pub curve: Curve,
}

/// One trainee.
#[derive(Clone, Debug, PartialEq)]
pub struct TraineeRow {
    pub trainee: String,
    pub group: Option<String>,
    pub sessions: usize,
    pub trials: usize,
    /// The last session's label (its start, and its station on a server).
    pub last_session: Option<String>,
    /// `(course, "step 2 of 3 (play set)")`.
    pub course: Option<(String, String)>,
    /// Every task attempted, in the board's order.
    pub tasks: Vec<TaskRow>,
    /// The part of the gates missed most over the tasks not yet passed (each task's last
    /// five attempts), and how many of those attempts missed it.
    pub holding_back: Option<(Miss, usize)>,
}

impl TraineeRow {
    pub fn passed(&self) -> usize {
        self.tasks.iter().filter(|t| t.passed).count()
    }

    /// Tasks whose CUSUM has crossed its limit.
    pub fn proficient(&self) -> Vec<TargetId> {
        self.tasks
            .iter()
            .filter(|t| t.curve.proficient_at.is_some())
            .map(|t| t.target)
            .collect()
    }
}

/// The lab as the instructor's page shows it.
#[derive(Clone, Debug)]
pub struct LabView {
    /// Where it was read (the server's address without its password, or the file).
    pub place: String,
    pub test: CusumTest,
    pub rows: Vec<TraineeRow>,
}

/// Whether `trial` fails its task for the CUSUM.
pub fn failed(gate: Option<&Gate>, trial: &TrialResult) -> bool {
    match gate {
        Some(gate) => !gate.met_by(trial),
        None => trial.outcome != Outcome::Reached,
    }
}

/// One trainee's row from their history (oldest first).
pub fn trainee_row(
    trainee: &str,
    group: Option<String>,
    history: &History,
    courses: &CourseBook,
    gates: &[Gate],
    test: &CusumTest,
) -> TraineeRow {
    let trials: Vec<&TrialResult> = history.iter().map(|(_, t)| t).collect();
    let mut tasks = Vec::new();
    let mut missed: std::collections::BTreeMap<Miss, usize> = Default::default();
    for target in TargetId::all() {
        let name = target.to_string();
        let attempts: Vec<TrialResult> = trials
            .iter()
            .filter(|t| t.target.as_deref() == Some(name.as_str()))
            .map(|t| (*t).clone())
            .collect();
        if attempts.is_empty() {
            continue;
        }
        let gate = gates.iter().find(|g| g.target == target);
        let failures: Vec<bool> = attempts.iter().map(|t| failed(gate, t)).collect();
        let standing = gate.map(|g| progress(g, &attempts));
        if let Some(p) = standing.as_ref().filter(|p| !p.passed) {
            for t in attempts.iter().rev().take(5) {
                for m in p.gate.misses(t) {
                    *missed.entry(m).or_default() += 1;
                }
            }
        }
        tasks.push(TaskRow {
            target,
            attempts: attempts.len(),
            passed: standing.is_some_and(|p| p.passed),
            curve: test.curve(&failures),
        });
    }
    let holding_back = missed
        .into_iter()
        .max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)));
    let mut sessions: Vec<&String> = history.iter().map(|(s, _)| s).collect();
    sessions.dedup();
    let course = courses
        .course_of(trainee, group.as_deref())
        .map(|(course, _)| {
            let standing = crate::courses::standing(course, gates, &trials);
            (course.name.clone(), standing.words(course))
        });
    TraineeRow {
        trainee: trainee.to_string(),
        group,
        sessions: sessions.len(),
        trials: trials.len(),
        last_session: history.last().map(|(s, _)| s.clone()),
        course,
        tasks,
        holding_back,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use records::cusum::CusumSettings;

    fn trial(target: &str, time_s: f64) -> TrialResult {
        TrialResult::reached_for_tests(target, time_s, 50.0)
    }

    fn t1_gate() -> Gate {
        Gate {
            target: TargetId::new(1).unwrap(),
            max_time_s: 3.0,
            min_score: 40.0,
            experts: 5,
            limits: Vec::new(),
        }
    }

    #[test]
    fn a_trainees_row_has_each_task_attempted_with_its_gate_and_curve() {
        let gate = t1_gate();
        let test = CusumTest::new(CusumSettings::default()).unwrap();
        // Two slow attempts, then 25 good ones on T1; one T2 attempt (no gate: reached).
        let mut history: History = (0..2)
            .map(|_| ("s1".to_string(), trial("T1", 5.0)))
            .collect();
        history.extend((0..25).map(|_| ("s2".to_string(), trial("T1", 2.0))));
        history.push(("s2".to_string(), trial("T2", 9.0)));
        let row = trainee_row(
            "ana",
            None,
            &history,
            &CourseBook::default(),
            &[gate],
            &test,
        );
        assert_eq!((row.sessions, row.trials), (2, 28));
        assert_eq!(row.last_session.as_deref(), Some("s2"));
        assert_eq!(row.tasks.len(), 2);
        let t1 = &row.tasks[0];
        assert!(t1.passed);
        assert_eq!(t1.curve.values.len(), 27);
        // Up by 1 − s twice, then down by s per success until h below the highest point.
        let first = 1.0 - test.s;
        assert!((t1.curve.values[1] - 2.0 * first).abs() < 1e-12);
        let at = t1
            .curve
            .proficient_at
            .expect("25 successes cross the limit");
        assert_eq!(at, 2 + (test.h / test.s - 1e-9).ceil() as usize);
        assert!(!row.tasks[1].passed, "no gate: not passed");
        assert_eq!(row.tasks[1].curve.values, vec![-test.s]);
        assert_eq!(row.proficient(), vec![TargetId::new(1).unwrap()]);
        // T1 is passed and T2 has no gate: nothing holds them back.
        assert_eq!(row.holding_back, None);
        // With only the slow attempts, time does (2 of 2).
        let slow: History = history[..2].to_vec();
        let gate = t1_gate();
        let row = trainee_row("ana", None, &slow, &CourseBook::default(), &[gate], &test);
        assert_eq!(row.holding_back, Some((Miss::Time, 2)));
    }
}
