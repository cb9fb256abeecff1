//! Set-up's course section: the trainee's course and where they stand on it, assigning a
//! course to the trainee or their group, and the course editor (steps in order, each with its
//! tasks, phase, and the gate's parts to meet or a number of attempts for a test). A course
//! is checked as it is typed and saved only whole (`records::courses`); the change goes to the
//! records through the lookups worker, so a slow server never holds the frame.

use bevy_egui::egui;
use records::courses::{ALL_PARTS, Assignee, Course, CourseStep};
use records::db::Phase;
use twin::board::TargetId;

use super::{PanelState, Requests, Shown, palette};
use crate::config::StationConfig;
use crate::lookups::{CourseChange, Lookup};

pub(super) fn show(
    ui: &mut egui::Ui,
    state: &mut PanelState,
    settings: &StationConfig,
    shown: &Shown,
    send: &mut Requests,
) {
    ui.heading("Course");
    let book = match shown.answers.courses_of(&settings.trainee) {
        None => {
            ui.horizontal(|ui| {
                ui.spinner();
                ui.label("reading the courses…");
            });
            return;
        }
        Some(Err(e)) => {
            ui.colored_label(palette::WARNING, format!("courses: {e}"));
            return;
        }
        Some(Ok(records)) => &records.courses,
    };
    standing(ui, settings, shown);
    let change = |send: &mut Requests, change: CourseChange| {
        send.lookup.write(Lookup::ChangeCourses {
            change,
            trainee: settings.trainee.clone(),
        });
    };

    // Assigning.
    ui.horizontal_wrapped(|ui| {
        ui.label("assign");
        egui::ComboBox::from_id_salt("assign course")
            .selected_text(state.assign_course.as_deref().unwrap_or("no course"))
            .show_ui(ui, |ui| {
                ui.selectable_value(&mut state.assign_course, None, "no course");
                for c in &book.courses {
                    ui.selectable_value(&mut state.assign_course, Some(c.name.clone()), &c.name);
                }
            });
        if ui
            .button(format!("to {}", settings.trainee))
            .on_hover_text("the trainee's own course (it wins over their group's)")
            .clicked()
        {
            let who = Assignee::Trainee(settings.trainee.clone());
            change(send, CourseChange::Assign(who, state.assign_course.clone()));
        }
        let group = settings.study_group.trim();
        if !group.is_empty() && ui.button(format!("to group {group}")).clicked() {
            let who = Assignee::Group(group.to_string());
            change(send, CourseChange::Assign(who, state.assign_course.clone()));
        }
    });
    if !book.assignments.is_empty() {
        egui::CollapsingHeader::new(format!("{} assignments", book.assignments.len()))
            .id_salt("assignments")
            .show(ui, |ui| {
                for (who, course) in &book.assignments {
                    ui.label(format!("{who}: {course}"));
                }
            });
    }

    // Editing.
    ui.horizontal(|ui| {
        ui.label("edit");
        let editing = state.course_draft.as_ref().map(|c| c.name.clone());
        egui::ComboBox::from_id_salt("edit course")
            .selected_text(editing.as_deref().unwrap_or("choose a course"))
            .show_ui(ui, |ui| {
                for c in &book.courses {
                    if ui
                        .selectable_label(editing.as_deref() == Some(&c.name), &c.name)
                        .clicked()
                    {
                        state.course_draft = Some(draft_of(c));
                    }
                }
            });
        if ui.button("new course").clicked() {
            state.course_draft = Some(new_course(book.courses.len()));
        }
    });
    // The trainee's own course is the one an instructor most likely came to change.
    if state.course_draft.is_none()
        && !state.course_editor_closed
        && let Some((course, _)) = &shown.course.course
    {
        state.course_draft = Some(draft_of(course));
    }
    let Some(draft) = &mut state.course_draft else {
        if let Some(done) = &shown.answers.course_change {
            said(ui, done);
        }
        return;
    };
    ui.horizontal(|ui| {
        ui.label("name");
        ui.text_edit_singleline(&mut draft.name);
    });
    let mut remove = None;
    let mut swap = None;
    let steps = draft.steps.len();
    for (i, step) in draft.steps.iter_mut().enumerate() {
        egui::Frame::group(ui.style()).show(ui, |ui| {
            ui.horizontal(|ui| {
                ui.strong(format!("{}.", i + 1));
                ui.add(egui::TextEdit::singleline(&mut step.name).desired_width(160.0));
                if ui.add_enabled(i > 0, egui::Button::new("up")).clicked() {
                    swap = Some(i - 1);
                }
                if ui
                    .add_enabled(i + 1 < steps, egui::Button::new("down"))
                    .clicked()
                {
                    swap = Some(i);
                }
                if ui.button("remove").clicked() {
                    remove = Some(i);
                }
            });
            step_editor(ui, i, step);
        });
    }
    if let Some(i) = remove {
        draft.steps.remove(i);
    }
    if let Some(i) = swap {
        draft.steps.swap(i, i + 1);
    }
    if ui.button("+ step").clicked() {
        draft.steps.push(CourseStep {
            name: format!("step {}", draft.steps.len() + 1),
            tasks: vec!["T0".into()],
            phase: Phase::Practice,
            gate: vec![ALL_PARTS.into()],
            attempts: None,
        });
    }
    let checked = draft.check(&crate::courses::gate_parts());
    match &checked {
        Ok(()) => {
            ui.label("the course is complete: it can be saved");
        }
        Err(e) => {
            ui.colored_label(palette::WARNING, e.to_string());
        }
    }
    let stored = book.course(draft.name.trim()).is_some();
    let mut close = false;
    ui.horizontal(|ui| {
        if ui
            .add_enabled(checked.is_ok(), egui::Button::new("save course"))
            .clicked()
        {
            change(send, CourseChange::Save(draft.clone()));
        }
        if ui
            .add_enabled(stored, egui::Button::new("delete course"))
            .on_hover_text("its assignments go with it")
            .clicked()
        {
            change(send, CourseChange::Delete(draft.name.trim().to_string()));
        }
        close = ui.button("close").clicked();
    });
    if close {
        state.course_draft = None;
        state.course_editor_closed = true;
    }
    if let Some(done) = &shown.answers.course_change {
        said(ui, done);
    }
}

/// What the last change did, or why the records refused it.
fn said(ui: &mut egui::Ui, done: &Result<String, String>) {
    match done {
        Ok(words) => ui.colored_label(palette::GOOD, words),
        Err(why) => ui.colored_label(palette::FAULT, why),
    };
}

/// The trainee's course and where they stand on it.
fn standing(ui: &mut egui::Ui, settings: &StationConfig, shown: &Shown) {
    let state = &*shown.course;
    let Some((course, who)) = &state.course else {
        ui.label(format!(
            "{} takes no course: the session is what Set-up chooses below.",
            settings.trainee
        ));
        return;
    };
    let why = match who {
        Assignee::Trainee(_) => "their own".to_string(),
        Assignee::Group(g) => format!("as group {g}"),
    };
    ui.label(format!(
        "{} takes `{}` ({why}): Set-up's tasks and phase follow the step they are on.",
        settings.trainee, course.name
    ));
    let Some(standing) = &state.standing else {
        ui.horizontal(|ui| {
            ui.spinner();
            ui.label("reading their trials and the gates…");
        });
        return;
    };
    ui.strong(standing.words(course));
    ui.horizontal_wrapped(|ui| {
        for t in &standing.tasks {
            let words = match standing.current(course).map(CourseStep::until) {
                Some(records::courses::Until::Attempts(n)) => {
                    format!(
                        "{}: {} of {n} attempts",
                        t.target,
                        t.attempts.min(n as usize)
                    )
                }
                _ if t.done => format!("{}: met", t.target),
                _ => format!(
                    "{}: {} of {} in a row{}",
                    t.target,
                    t.streak,
                    crate::gates::CONSECUTIVE,
                    if t.no_gate {
                        " (no gate: reaching it counts)"
                    } else {
                        ""
                    }
                ),
            };
            if t.done {
                ui.colored_label(palette::GOOD, words);
            } else {
                ui.label(words);
            }
        }
    });
}

/// One step's tasks, phase, and what it asks.
fn step_editor(ui: &mut egui::Ui, i: usize, step: &mut CourseStep) {
    ui.horizontal_wrapped(|ui| {
        ui.label("tasks");
        for t in TargetId::all() {
            let name = t.to_string();
            let mut on = step.tasks.contains(&name);
            if ui.checkbox(&mut on, &name).changed() {
                if on {
                    step.tasks.push(name);
                    // In the board's order, whatever order they were ticked in.
                    step.tasks
                        .sort_by_key(|n| n.parse::<TargetId>().map_or(99, |t| t.index()));
                } else {
                    step.tasks.retain(|n| *n != name);
                }
            }
        }
    });
    ui.horizontal(|ui| {
        ui.label("session");
        ui.selectable_value(&mut step.phase, Phase::Practice, "practice");
        ui.selectable_value(&mut step.phase, Phase::PreTest, "pre-test");
        ui.selectable_value(&mut step.phase, Phase::PostTest, "post-test");
    });
    let test = step.attempts.is_some();
    ui.horizontal(|ui| {
        if ui.radio(!test, "until the gate is met").clicked() && test {
            step.attempts = None;
            step.gate = vec![ALL_PARTS.into()];
        }
        if ui.radio(test, "a test: attempts each").clicked() && !test {
            step.attempts = Some(1);
            step.gate.clear();
        }
        if let Some(n) = &mut step.attempts {
            ui.add(egui::DragValue::new(n).range(1..=20));
        }
    });
    if step.attempts.is_none() {
        ui.horizontal_wrapped(|ui| {
            ui.label("gate");
            let mut all = step.gate.iter().any(|p| p == ALL_PARTS);
            if ui
                .checkbox(&mut all, "every part")
                .on_hover_text(format!(
                    "met on {} attempts in a row",
                    crate::gates::CONSECUTIVE
                ))
                .changed()
            {
                step.gate = if all {
                    vec![ALL_PARTS.into()]
                } else {
                    Vec::new()
                };
            }
            if !all {
                for part in crate::courses::gate_parts() {
                    let mut on = step.gate.iter().any(|p| p == part);
                    if ui
                        .checkbox(&mut on, part)
                        .on_hover_text(format!(
                            "step {}: {part} within the experts' benchmark",
                            i + 1
                        ))
                        .changed()
                    {
                        if on {
                            step.gate.push(part.to_string());
                        } else {
                            step.gate.retain(|p| p != part);
                        }
                    }
                }
            }
        });
    }
}

/// A stored course as the editor holds it: each step's sets spelled out as its targets.
fn draft_of(course: &Course) -> Course {
    let mut draft = course.clone();
    for step in &mut draft.steps {
        if let Ok(targets) = step.targets() {
            step.tasks = targets.iter().map(|t| t.to_string()).collect();
        }
    }
    draft
}

/// A new course to start from: the paper's sets, then a post-test.
fn new_course(existing: usize) -> Course {
    let names = |set: twin::board::TaskSet| -> Vec<String> {
        set.targets().iter().map(|t| t.to_string()).collect()
    };
    Course {
        name: format!("course {}", existing + 1),
        steps: vec![
            CourseStep {
                name: "learn set".into(),
                tasks: names(twin::board::TaskSet::Learn),
                phase: Phase::Practice,
                gate: vec![ALL_PARTS.into()],
                attempts: None,
            },
            CourseStep {
                name: "play set".into(),
                tasks: names(twin::board::TaskSet::Play),
                phase: Phase::Practice,
                gate: vec![ALL_PARTS.into()],
                attempts: None,
            },
            CourseStep {
                name: "post-test".into(),
                tasks: TargetId::all().map(|t| t.to_string()).collect(),
                phase: Phase::PostTest,
                gate: Vec::new(),
                attempts: Some(1),
            },
        ],
    }
}
