//! Where a trainee stands on their course (`records::courses`): the step they are on, judged
//! against the experts' gates (`gates.rs`) with the trainee's trials, and the session that
//! step opens. Each step counts the trials from the one that met the step before it, so a
//! course moves on only by what was done on it: a step with a gate is met once every task
//! met its gate (the parts the step names) on [`CONSECUTIVE`] attempts in a row; a test step
//! once every task has been attempted the step's number of times.
//!
//! A plain computation over the history the lookups worker read: cheap enough for a frame.

use bevy::prelude::*;
use records::courses::{ALL_PARTS, Assignee, Course, CourseStep, Until};
use twin::board::TargetId;

use crate::config::{StationConfig, TaskChoice};
use crate::gates::{CONSECUTIVE, GATED, Gate, Miss};
use crate::practice::TrialResult;

/// The gate's parts a course may name (besides `all`).
pub fn gate_parts() -> Vec<&'static str> {
    let mut parts = vec!["time", "score"];
    parts.extend(GATED.iter().map(|m| m.name()));
    parts
}

/// Whether a miss counts against a step's gate parts (not reaching the target always does).
fn counts(miss: Miss, parts: &[String]) -> bool {
    miss == Miss::NotReached
        || parts
            .iter()
            .any(|p| p.trim() == ALL_PARTS || p.trim() == miss.words())
}

/// One task of the step the trainee is on.
#[derive(Clone, Debug, PartialEq)]
pub struct TaskStanding {
    pub target: TargetId,
    /// Attempts on this step.
    pub attempts: usize,
    /// Attempts in a row meeting the step's gate (a gate step), up to [`CONSECUTIVE`].
    pub streak: usize,
    pub done: bool,
    /// The bundle has no gate for this task: only reaching it is judged.
    pub no_gate: bool,
}

/// A trainee's place on their course.
#[derive(Clone, Debug, PartialEq)]
pub struct Standing {
    pub course: String,
    /// The step they are on (`None`: the course is done).
    pub step: Option<usize>,
    pub steps: usize,
    /// The tasks of that step and how far each is.
    pub tasks: Vec<TaskStanding>,
    /// Where each step was met: the count of trials (in the history) up to and with the one
    /// that met it.
    pub met_after: Vec<usize>,
}

impl Standing {
    pub fn current<'c>(&self, course: &'c Course) -> Option<&'c CourseStep> {
        self.step.and_then(|i| course.steps.get(i))
    }

    /// "step 2 of 3 (play set)" or "done".
    pub fn words(&self, course: &Course) -> String {
        match self.current(course) {
            Some(step) => format!(
                "step {} of {} ({})",
                self.step.unwrap_or(0) + 1,
                self.steps,
                step.name
            ),
            None => format!("all {} steps done", self.steps),
        }
    }
}

/// Where the trainee stands on `course`, from their trials oldest first.
pub fn standing(course: &Course, gates: &[Gate], trials: &[&TrialResult]) -> Standing {
    let mut from = 0;
    let mut met_after = Vec::new();
    for (i, step) in course.steps.iter().enumerate() {
        let (tasks, met_at) = walk_step(step, gates, &trials[from..]);
        match met_at {
            Some(k) => {
                from += k + 1;
                met_after.push(from);
            }
            None => {
                return Standing {
                    course: course.name.clone(),
                    step: Some(i),
                    steps: course.steps.len(),
                    tasks,
                    met_after,
                };
            }
        }
    }
    Standing {
        course: course.name.clone(),
        step: None,
        steps: course.steps.len(),
        tasks: Vec::new(),
        met_after,
    }
}

/// The step's tasks after `trials`, and the index of the trial that met the step, if one did.
fn walk_step(
    step: &CourseStep,
    gates: &[Gate],
    trials: &[&TrialResult],
) -> (Vec<TaskStanding>, Option<usize>) {
    let targets = step.targets().unwrap_or_default();
    let mut tasks: Vec<TaskStanding> = targets
        .iter()
        .map(|&target| TaskStanding {
            target,
            attempts: 0,
            streak: 0,
            done: false,
            no_gate: !gates.iter().any(|g| g.target == target),
        })
        .collect();
    if tasks.is_empty() {
        return (tasks, None);
    }
    let until = step.until();
    for (k, trial) in trials.iter().enumerate() {
        let Some(task) = tasks
            .iter_mut()
            .find(|t| trial.target.as_deref() == Some(t.target.to_string().as_str()))
        else {
            continue;
        };
        task.attempts += 1;
        match &until {
            Until::Attempts(n) => task.done |= task.attempts >= *n as usize,
            Until::Gate(parts) => {
                let met = match gates.iter().find(|g| g.target == task.target) {
                    Some(gate) => !gate.misses(trial).into_iter().any(|m| counts(m, parts)),
                    None => trial.outcome == crate::practice::Outcome::Reached,
                };
                task.streak = if met {
                    (task.streak + 1).min(CONSECUTIVE)
                } else {
                    0
                };
                task.done |= task.streak >= CONSECUTIVE;
            }
        }
        if tasks.iter().all(|t| t.done) {
            return (tasks, Some(k));
        }
    }
    (tasks, None)
}

/// The settings of the session the step opens: its tasks, its phase, in the list's order
/// for a test (every task once, as the study's tests are given), free order for practice.
pub fn open_step(config: &mut StationConfig, step: &CourseStep) {
    let names: Vec<String> = step
        .targets()
        .unwrap_or_default()
        .iter()
        .map(|t| t.to_string())
        .collect();
    if !names.is_empty() {
        config.tasks = TaskChoice::Custom(names);
    }
    config.phase = step.phase;
    if matches!(step.until(), Until::Attempts(_)) {
        config.free_order = false;
    }
}

/// The trainee's course and where they stand on it, for the panels; kept up to date by
/// [`follow_course`] from the lookups' answers.
#[derive(Resource, Default, Debug)]
pub struct CourseState {
    /// Whose it is.
    pub trainee: String,
    /// Their course and why they take it (their own assignment or their group's).
    pub course: Option<(Course, Assignee)>,
    pub standing: Option<Standing>,
    /// What was last opened (trainee, course, step), so each new step is opened once and an
    /// instructor's own choice in Set-up stands until the trainee moves on.
    opened: Option<(String, String, Option<usize>)>,
    /// The trainee and the records' commit count their courses were last asked at.
    asked: Option<(String, usize)>,
    /// The same for their history (asked once they have a course).
    history_asked: Option<(String, usize)>,
    /// The rules the gates were asked for.
    gates_asked: Option<crate::practice::Rules>,
}

pub(crate) fn plugin(app: &mut App) {
    app.init_resource::<CourseState>().add_systems(
        Update,
        follow_course
            .in_set(CourseSystems)
            .after(crate::lookups::LookupSystems),
    );
}

/// Where the trainee's course is followed: after the lookups' answers are taken.
#[derive(SystemSet, Clone, Debug, PartialEq, Eq, Hash)]
pub struct CourseSystems;

/// Asks for the trainee's courses (and, once they have one, their history and the gates),
/// computes where they stand, and opens the step they are on in the settings.
pub fn follow_course(
    mut config: ResMut<StationConfig>,
    answers: Res<crate::lookups::Answers>,
    records: Option<Res<crate::records::RecordsLink>>,
    mut state: ResMut<CourseState>,
    mut lookups: MessageWriter<crate::lookups::Lookup>,
) {
    use crate::lookups::Lookup;
    let trainee = config.trainee.clone();
    let committed = records
        .as_ref()
        .and_then(|r| r.committed.lock().ok().map(|c| *c))
        .unwrap_or(0);
    let asked_now = (trainee.clone(), committed);
    let ask_again = state.asked.as_ref() != Some(&asked_now);
    if ask_again {
        // A new trainee or a new trial: their courses and history may have changed.
        state.asked = Some(asked_now);
        lookups.write(Lookup::Courses {
            trainee: trainee.clone(),
        });
    }
    if state.trainee != trainee {
        *state = CourseState {
            trainee: trainee.clone(),
            asked: state.asked.take(),
            gates_asked: state.gates_asked.take(),
            ..Default::default()
        };
    }
    let Some(Ok(records)) = answers.courses_of(&trainee) else {
        return;
    };
    let book = &records.courses;
    let group = records
        .group
        .as_deref()
        .or(Some(config.study_group.as_str()));
    state.course = book
        .course_of(&trainee, group)
        .map(|(c, who)| (c.clone(), who.clone()));
    let Some((course, _)) = state.course.clone() else {
        state.standing = None;
        return;
    };
    if state.history_asked.as_ref() != state.asked.as_ref() {
        state.history_asked = state.asked.clone();
        lookups.write(Lookup::History {
            trainee: trainee.clone(),
        });
    }
    let gates = match &answers.gates {
        Some((rules, Ok(gates))) if *rules == config.rules => gates.as_slice(),
        // Without a bundle there are no gates: each task is judged on reaching it.
        Some((rules, Err(_))) if *rules == config.rules => &[],
        _ => {
            if state.gates_asked.as_ref() != Some(&config.rules) {
                state.gates_asked = Some(config.rules.clone());
                lookups.write(Lookup::Gates {
                    rules: config.rules.clone(),
                });
            }
            return;
        }
    };
    let Some(Ok(history)) = answers.history_of(&trainee) else {
        return;
    };
    let trials: Vec<&TrialResult> = history.iter().map(|(_, t)| t).collect();
    let standing = standing(&course, gates, &trials);
    let now = (trainee.clone(), course.name.clone(), standing.step);
    if state.opened.as_ref() != Some(&now) {
        if let Some(step) = standing.current(&course) {
            open_step(&mut config, step);
        }
        state.opened = Some(now);
    }
    state.standing = Some(standing);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::practice::Outcome;
    use learning::debrief::Metric;

    fn course() -> Course {
        Course::from_toml(
            "name = \"c\"\n\
             [[step]]\nname = \"first\"\ntasks = [\"T1\", \"T2\"]\ngate = [\"time\"]\n\
             [[step]]\nname = \"second\"\ntasks = [\"T3\"]\ngate = [\"all\"]\n\
             [[step]]\nname = \"test\"\ntasks = [\"T1\", \"T3\"]\nphase = \"post_test\"\nattempts = 1\n",
            "c.toml",
            &gate_parts(),
        )
        .unwrap()
    }

    fn gate(n: usize) -> Gate {
        Gate {
            target: TargetId::new(n).unwrap(),
            max_time_s: 3.0,
            min_score: 40.0,
            experts: 5,
            limits: vec![(Metric::Overshoot, 3.0)],
        }
    }

    fn trial(target: &str, time_s: f64, score: f64) -> TrialResult {
        TrialResult::reached_for_tests(target, time_s, score)
    }

    #[test]
    fn a_step_is_met_by_consecutive_attempts_on_every_task_and_the_next_counts_from_there() {
        let c = course();
        let gates = [gate(1), gate(2), gate(3)];
        let fast = |t: &str| trial(t, 2.0, 10.0); // a low score: the first step gates time only
        let slow = |t: &str| trial(t, 5.0, 90.0);
        let at = |trials: &[TrialResult]| standing(&c, &gates, &trials.iter().collect::<Vec<_>>());
        assert_eq!(at(&[]).step, Some(0));
        // T1 twice in a row, T2 once, then slow: not yet.
        let mut h = vec![fast("T1"), fast("T1"), fast("T2"), slow("T2")];
        let s = at(&h);
        assert_eq!(s.step, Some(0));
        assert_eq!(
            s.tasks
                .iter()
                .map(|t| (t.attempts, t.streak, t.done))
                .collect::<Vec<_>>(),
            [(2, 2, true), (2, 0, false)]
        );
        h.push(fast("T2"));
        assert_eq!(at(&h).step, Some(0));
        h.push(fast("T2"));
        let s = at(&h);
        assert_eq!((s.step, s.met_after.clone()), (Some(1), vec![6]));
        // T3 met in every part counts only from here: two earlier good T3s would not have.
        h.extend([
            trial("T3", 2.0, 90.0),
            trial("T3", 2.0, 30.0),
            trial("T3", 2.0, 90.0),
        ]);
        assert_eq!(at(&h).step, Some(1));
        h.push(trial("T3", 2.0, 90.0));
        assert_eq!(at(&h).step, Some(2));
        // The test: one attempt each, whatever its result.
        h.push(slow("T1"));
        assert_eq!(at(&h).step, Some(2));
        h.push(TrialResult {
            outcome: Outcome::TimedOut,
            ..slow("T3")
        });
        let s = at(&h);
        assert_eq!((s.step, s.words(&c).as_str()), (None, "all 3 steps done"));
    }

    #[test]
    fn a_task_without_a_gate_is_judged_on_reaching_it_alone() {
        let c = course();
        let s = standing(&c, &[], &[&trial("T1", 9.0, 0.0), &trial("T1", 9.0, 0.0)]);
        assert!(s.tasks.iter().all(|t| t.no_gate));
        assert_eq!(s.tasks[0].streak, 2);
    }

    #[test]
    fn a_step_opens_its_tasks_and_phase() {
        let c = course();
        let mut config = StationConfig::default();
        open_step(&mut config, &c.steps[2]);
        assert_eq!(
            config.tasks,
            TaskChoice::Custom(vec!["T1".into(), "T3".into()])
        );
        assert_eq!(config.phase, records::db::Phase::PostTest);
        assert!(!config.free_order);
    }
}
