//! Curricula: an instructor's ordered course of steps (task sets with the parts of their
//! proficiency gates to meet, or a test of so many attempts), assigned to a trainee or to a
//! study group. The station opens a trainee on their course's next unmet step; which step
//! that is depends on the gates, which the station computes from the experts (this crate
//! stores the course, it does not judge it).
//!
//! Stored in the records database (migration 5: `courses`, `course_assignments`) on both
//! backends. On a lab's server the courses are the instructors' to change (roles.rs); each
//! sync round copies the server's courses and assignments into the station's file, so a
//! station whose server is away still opens a trainee on their step.
//!
//! Nothing invalid is stored: [`save_course`] checks the whole course first, and a course
//! file ([`Course::from_toml`]) is refused with the line and field of what is wrong.

use serde::{Deserialize, Serialize};
use twin::board::{TargetId, TaskSet};

use crate::db::{Phase, Records, RecordsError};

/// A course: its steps in the order a trainee takes them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Course {
    pub name: String,
    #[serde(rename = "step", default)]
    pub steps: Vec<CourseStep>,
}

/// One step of a course.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CourseStep {
    pub name: String,
    /// Targets by name (`T0`..`T11`); `learn` and `play` stand for the paper's two sets.
    pub tasks: Vec<String>,
    /// What the step's sessions are (a test step is usually `post_test`).
    #[serde(default = "practice")]
    pub phase: Phase,
    /// The parts of each task's proficiency gate to meet on consecutive attempts (`time`,
    /// `score`, or a motion measure such as `overshoot`; `all`: every part). Empty: the step
    /// is a test, done after [`CourseStep::attempts`].
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub gate: Vec<String>,
    /// A test step: done once each task has been attempted this many times.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub attempts: Option<u32>,
}

fn practice() -> Phase {
    Phase::Practice
}

/// What a step asks of the trainee before the course moves on.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Until {
    /// Every task's gate met, in the parts named, on the gate's consecutive attempts.
    Gate(Vec<String>),
    /// Every task attempted this many times.
    Attempts(u32),
}

/// The gate's part that stands for all of them in a course.
pub const ALL_PARTS: &str = "all";

impl CourseStep {
    /// The step's targets, sets expanded, each once, in the order named.
    pub fn targets(&self) -> Result<Vec<TargetId>, String> {
        let mut out = Vec::new();
        for name in &self.tasks {
            let more = match name.trim().to_ascii_lowercase().as_str() {
                "learn" => TaskSet::Learn.targets(),
                "play" => TaskSet::Play.targets(),
                _ => vec![name.trim().parse::<TargetId>()?],
            };
            for t in more {
                if !out.contains(&t) {
                    out.push(t);
                }
            }
        }
        if out.is_empty() {
            return Err("no tasks".into());
        }
        Ok(out)
    }

    /// What the step asks (assumes a checked course).
    pub fn until(&self) -> Until {
        match self.attempts {
            Some(n) if self.gate.is_empty() => Until::Attempts(n),
            _ => Until::Gate(self.gate.clone()),
        }
    }
}

/// A course that cannot be stored, and where: `place` is the course and the step (and the
/// file's line where it came from one), `field` the field at fault.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{place}, {field}: {message}")]
pub struct CourseError {
    pub place: String,
    pub field: String,
    pub message: String,
}

impl Course {
    /// Checks every step against the gate's parts the station knows (`gate_parts`, without
    /// [`ALL_PARTS`]); the first fault with its place.
    pub fn check(&self, gate_parts: &[&str]) -> Result<(), CourseError> {
        self.check_at(gate_parts, |_| None)
    }

    fn check_at(
        &self,
        gate_parts: &[&str],
        line_of_step: impl Fn(usize) -> Option<usize>,
    ) -> Result<(), CourseError> {
        let course = format!("course `{}`", self.name.trim());
        let fault = |place: String, field: &str, message: String| CourseError {
            place,
            field: field.into(),
            message,
        };
        if self.name.trim().is_empty() {
            return Err(fault(
                "a course".into(),
                "name",
                "a course needs a name".into(),
            ));
        }
        if self.steps.is_empty() {
            return Err(fault(
                course,
                "step",
                "a course needs at least one step".into(),
            ));
        }
        for (i, step) in self.steps.iter().enumerate() {
            let place = match line_of_step(i) {
                Some(line) => format!("{course}, step {} (`{}`, line {line})", i + 1, step.name),
                None => format!("{course}, step {} (`{}`)", i + 1, step.name),
            };
            if step.name.trim().is_empty() {
                return Err(fault(place, "name", "a step needs a name".into()));
            }
            if let Some(other) = self.steps[..i]
                .iter()
                .position(|s| s.name.trim() == step.name.trim())
            {
                return Err(fault(
                    place,
                    "name",
                    format!("step {} has this name already", other + 1),
                ));
            }
            if step.tasks.is_empty() {
                return Err(fault(
                    place,
                    "tasks",
                    "a step needs at least one task".into(),
                ));
            }
            step.targets().map_err(|e| {
                fault(
                    place.clone(),
                    "tasks",
                    format!("{e}, or `learn` / `play` for a set"),
                )
            })?;
            match (&step.attempts, step.gate.is_empty()) {
                (Some(_), false) => {
                    return Err(fault(
                        place,
                        "gate",
                        "a step has a gate or a number of attempts (a test), not both".into(),
                    ));
                }
                (Some(0), true) => {
                    return Err(fault(place, "attempts", "at least one attempt".into()));
                }
                (Some(_), true) => {}
                (None, true) => {
                    return Err(fault(
                        place,
                        "gate",
                        format!(
                            "a gate without a metric: name the parts to meet ({}, or `{ALL_PARTS}`), or give `attempts` for a test",
                            gate_parts.join(", ")
                        ),
                    ));
                }
                (None, false) => {
                    for part in &step.gate {
                        let part = part.trim();
                        if part != ALL_PARTS && !gate_parts.contains(&part) {
                            return Err(fault(
                                place,
                                "gate",
                                format!(
                                    "unknown part `{part}` (known: {}, `{ALL_PARTS}`)",
                                    gate_parts.join(", ")
                                ),
                            ));
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// A course from its TOML file (`file` names it in every message), checked: a syntax
    /// error with its line and column, a fault with its step's line and field.
    pub fn from_toml(text: &str, file: &str, gate_parts: &[&str]) -> Result<Course, String> {
        let course: Course = toml::from_str(text).map_err(|e| {
            let at = e
                .span()
                .map(|span| {
                    let before = &text[..span.start.min(text.len())];
                    let line = before.matches('\n').count() + 1;
                    let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
                    format!(":{line}:{column}")
                })
                .unwrap_or_default();
            format!("{file}{at}: {}", e.message())
        })?;
        let step_lines: Vec<usize> = text
            .lines()
            .enumerate()
            .filter(|(_, l)| l.trim_start().starts_with("[[step]]"))
            .map(|(i, _)| i + 1)
            .collect();
        course
            .check_at(gate_parts, |i| step_lines.get(i).copied())
            .map_err(|e| format!("{file}: {e}"))?;
        Ok(course)
    }

    /// The course as a TOML file (what [`Course::from_toml`] reads back).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }
}

/// Who a course is assigned to.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Assignee {
    Trainee(String),
    /// Every trainee of this study group (a trainee's own assignment wins).
    Group(String),
}

impl Assignee {
    fn kind(&self) -> &'static str {
        match self {
            Assignee::Trainee(_) => "trainee",
            Assignee::Group(_) => "group",
        }
    }
    fn name(&self) -> &str {
        match self {
            Assignee::Trainee(n) | Assignee::Group(n) => n,
        }
    }
}

impl std::fmt::Display for Assignee {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Assignee::Trainee(n) => write!(f, "trainee {n}"),
            Assignee::Group(n) => write!(f, "group {n}"),
        }
    }
}

/// Every course and every assignment in a database.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CourseBook {
    /// By name.
    pub courses: Vec<Course>,
    /// `(who, course name)`, trainees first, by name.
    pub assignments: Vec<(Assignee, String)>,
}

impl CourseBook {
    pub fn course(&self, name: &str) -> Option<&Course> {
        self.courses.iter().find(|c| c.name == name)
    }

    /// The course `trainee` takes: their own assignment, else their group's (`group`: the
    /// group the records or the station's set-up give them).
    pub fn course_of(&self, trainee: &str, group: Option<&str>) -> Option<(&Course, &Assignee)> {
        let own = Assignee::Trainee(trainee.to_string());
        let theirs = group
            .filter(|g| !g.trim().is_empty())
            .map(|g| Assignee::Group(g.trim().to_string()));
        [Some(own), theirs].into_iter().flatten().find_map(|who| {
            let (a, name) = self.assignments.iter().find(|(a, _)| *a == who)?;
            Some((self.course(name)?, a))
        })
    }
}

/// Stores `course` (a course of that name is replaced), checked first: nothing invalid is
/// written.
pub fn save_course(
    db: &Records,
    course: &Course,
    gate_parts: &[&str],
    now: &str,
) -> Result<(), RecordsError> {
    course.check(gate_parts).map_err(|e| db.fail(e))?;
    let steps = serde_json::to_string(&course.steps).map_err(|e| db.fail(e))?;
    db.exec(
        "INSERT INTO courses (name, steps, updated) VALUES (?1, ?2, ?3)
         ON CONFLICT (name) DO UPDATE SET steps = excluded.steps, updated = excluded.updated",
        &[course.name.trim().into(), steps.into(), now.into()],
    )?;
    Ok(())
}

/// Removes a course and its assignments (one transaction); how many assignments went with it.
/// An unknown name is an error.
pub fn delete_course(db: &Records, name: &str) -> Result<u64, RecordsError> {
    db.transaction(|db| {
        let id = course_id(db, name)?;
        let assignments = db.exec(
            "DELETE FROM course_assignments WHERE course_id = ?1",
            &[id.into()],
        )?;
        db.exec("DELETE FROM courses WHERE id = ?1", &[id.into()])?;
        Ok(assignments)
    })
}

fn course_id(db: &Records, name: &str) -> Result<i64, RecordsError> {
    db.rows(
        "SELECT id FROM courses WHERE name = ?1",
        &[name.trim().into()],
    )?
    .first()
    .map(|r| r.int(0).map_err(|e| db.fail(e)))
    .transpose()?
    .ok_or_else(|| db.fail(format!("no course named `{}`", name.trim())))
}

/// Assigns `course` to `who` (replacing what they had); `None` takes their assignment away.
pub fn assign(
    db: &Records,
    who: &Assignee,
    course: Option<&str>,
    now: &str,
) -> Result<(), RecordsError> {
    if who.name().trim().is_empty() {
        return Err(db.fail(format!("a course is assigned to a named {}", who.kind())));
    }
    let (kind, name) = (who.kind(), who.name().trim());
    match course {
        None => {
            db.exec(
                "DELETE FROM course_assignments WHERE assignee_kind = ?1 AND assignee = ?2",
                &[kind.into(), name.into()],
            )?;
        }
        Some(course) => {
            let id = course_id(db, course)?;
            db.exec(
                "INSERT INTO course_assignments (assignee_kind, assignee, course_id, assigned)
                 VALUES (?1, ?2, ?3, ?4)
                 ON CONFLICT (assignee_kind, assignee) DO UPDATE
                 SET course_id = excluded.course_id, assigned = excluded.assigned",
                &[kind.into(), name.into(), id.into(), now.into()],
            )?;
        }
    }
    Ok(())
}

/// Every course and assignment. A stored course this build cannot read is an error naming it.
pub fn course_book(db: &Records) -> Result<CourseBook, RecordsError> {
    let mut book = CourseBook::default();
    for r in db.rows("SELECT name, steps FROM courses ORDER BY name", &[])? {
        let name = r.text(0).map_err(|e| db.fail(e))?;
        let steps = r.text(1).map_err(|e| db.fail(e))?;
        let steps: Vec<CourseStep> = serde_json::from_str(&steps)
            .map_err(|e| db.fail(format!("course `{name}`: its steps cannot be read: {e}")))?;
        book.courses.push(Course { name, steps });
    }
    for r in db.rows(
        "SELECT a.assignee_kind, a.assignee, c.name FROM course_assignments a
         JOIN courses c ON c.id = a.course_id ORDER BY a.assignee_kind DESC, a.assignee",
        &[],
    )? {
        let text = |i| r.text(i).map_err(|e| db.fail(e));
        let who = match text(0)?.as_str() {
            "trainee" => Assignee::Trainee(text(1)?),
            _ => Assignee::Group(text(1)?),
        };
        book.assignments.push((who, text(2)?));
    }
    Ok(book)
}

/// The station's file takes the server's courses and assignments (all of them, in one
/// transaction): on a lab the server's are the ones that count.
pub(crate) fn pull_courses(local: &Records, server: &Records) -> Result<(), RecordsError> {
    let book = course_book(server)?;
    let now = twin::clock::now_rfc3339_utc();
    local.transaction(|db| {
        if course_book(db)? == book {
            return Ok(());
        }
        db.exec("DELETE FROM course_assignments", &[])?;
        db.exec("DELETE FROM courses", &[])?;
        for course in &book.courses {
            let steps = serde_json::to_string(&course.steps).map_err(|e| db.fail(e))?;
            db.exec(
                "INSERT INTO courses (name, steps, updated) VALUES (?1, ?2, ?3)",
                &[(&course.name).into(), steps.into(), (&now).into()],
            )?;
        }
        for (who, course) in &book.assignments {
            assign(db, who, Some(course), &now)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const PARTS: &[&str] = &["time", "score", "overshoot", "movements"];

    fn course() -> Course {
        Course::from_toml(
            "name = \"basic\"\n\
             [[step]]\nname = \"learn set\"\ntasks = [\"learn\"]\ngate = [\"all\"]\n\
             [[step]]\nname = \"play set\"\ntasks = [\"play\", \"T9\"]\ngate = [\"time\", \"overshoot\"]\n\
             [[step]]\nname = \"post-test\"\ntasks = [\"T1\", \"T9\"]\nphase = \"post_test\"\nattempts = 1\n",
            "basic.toml",
            PARTS,
        )
        .unwrap()
    }

    #[test]
    fn a_course_file_reads_with_its_sets_expanded_and_its_steps_in_order() {
        let c = course();
        assert_eq!(c.steps.len(), 3);
        assert_eq!(c.steps[0].targets().unwrap().len(), 8);
        // T9 is in the play set already: once.
        assert_eq!(c.steps[1].targets().unwrap().len(), 4);
        assert_eq!(
            c.steps[1].until(),
            Until::Gate(vec!["time".into(), "overshoot".into()])
        );
        assert_eq!(c.steps[2].until(), Until::Attempts(1));
        assert_eq!(c.steps[2].phase, Phase::PostTest);
        // What it writes it reads back.
        assert_eq!(
            Course::from_toml(&c.to_toml(), "again.toml", PARTS).unwrap(),
            c
        );
    }

    #[test]
    fn a_bad_course_file_is_refused_with_its_line_and_field() {
        let bad = |text: &str| Course::from_toml(text, "c.toml", PARTS).unwrap_err();
        let e = bad(
            "name = \"c\"\n[[step]]\nname = \"a\"\ntasks = [\"T1\"]\ngate = [\"time\"]\n[[step]]\nname = \"b\"\ntasks = [\"T12\"]\ngate = [\"time\"]\n",
        );
        assert!(
            e.contains("c.toml") && e.contains("step 2") && e.contains("line 6"),
            "{e}"
        );
        assert!(e.contains("tasks") && e.contains("T12"), "{e}");
        let e = bad("name = \"c\"\n[[step]]\nname = \"a\"\ntasks = [\"T1\"]\ngate = []\n");
        assert!(e.contains("gate: a gate without a metric"), "{e}");
        let e = bad("name = \"c\"\n[[step]]\nname = \"a\"\ntasks = [\"T1\"]\n");
        assert!(e.contains("gate without a metric"), "{e}");
        let e =
            bad("name = \"c\"\n[[step]]\nname = \"a\"\ntasks = [\"T1\"]\ngate = [\"overshot\"]\n");
        assert!(e.contains("unknown part `overshot`"), "{e}");
        let e = bad(
            "name = \"c\"\n[[step]]\nname = \"a\"\ntasks = [\"T1\"]\ngate = [\"time\"]\nattempts = 2\n",
        );
        assert!(e.contains("not both"), "{e}");
        let e = bad(
            "name = \"c\"\n[[step]]\nname = \"a\"\ntasks = [\"T1\"]\ngate = [\"time\"]\n[[step]]\nname = \"a\"\ntasks = [\"T2\"]\nattempts = 1\n",
        );
        assert!(e.contains("step 1 has this name"), "{e}");
        // A syntax error or an unknown field: the line and column.
        let e = bad("name = \"c\"\n[[step]]\nname = \"a\"\ntask = [\"T1\"]\n");
        assert!(e.starts_with("c.toml:4:1"), "{e}");
        let e = bad("name = \"c\"\n[[step]\n");
        assert!(e.starts_with("c.toml:2:"), "{e}");
        assert!(bad("name = \"c\"\n").contains("at least one step"));
    }

    #[test]
    fn a_trainees_own_assignment_wins_over_their_groups() {
        let c = course();
        let mut other = c.clone();
        other.name = "other".into();
        let book = CourseBook {
            courses: vec![c, other],
            assignments: vec![
                (Assignee::Trainee("ana".into()), "other".into()),
                (Assignee::Group("station".into()), "basic".into()),
            ],
        };
        assert_eq!(
            book.course_of("ana", Some("station")).unwrap().0.name,
            "other"
        );
        let (course, why) = book.course_of("ben", Some("station")).unwrap();
        assert_eq!(
            (course.name.as_str(), why),
            ("basic", &Assignee::Group("station".into()))
        );
        assert!(book.course_of("ben", None).is_none());
        assert!(book.course_of("ben", Some("box")).is_none());
    }
}
