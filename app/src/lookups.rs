//! What the panels show but must not compute inside a frame: the trainee's history from the
//! records database, the proficiency gates (the experts' demonstrations run through the
//! practice engine), the workbench's measured-against-twin overlay (a free-run simulation),
//! and the serial ports and USB cameras present (device scans that can block).
//!
//! A panel writes a [`Lookup`] message and draws the last [`Answers`]; one worker thread does
//! the work in order and a system moves its answers into the resource. A slow database or a
//! hanging device scan therefore delays an answer, never a frame.

use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};

use bevy::prelude::*;
use learning::bundle::Bundle;
use learning::scoring::Scorer;
use twin::actuator::ActuatorModel;
use twin::measurement::Measurement;

use records::courses::{Assignee, Course, CourseBook};

use crate::config::Dirs;
use crate::gates::Gate;
use crate::practice::{Rules, TrialResult};

/// Every finished trial of a trainee, with the start of the session it belongs to, oldest first.
pub type History = Vec<(String, TrialResult)>;

/// Where a trainee's history is read from: the station's records database, or a test double.
pub trait HistorySource: Send + Sync + 'static {
    fn history(&self, trainee: &str) -> Result<History, String>;

    /// Every course and assignment, and what the records say of `trainee` (their group,
    /// another trainee their name collides with). A source without courses (a test double
    /// of the history alone) has none.
    fn courses(&self, _trainee: &str) -> Result<TraineeRecords, String> {
        Ok(TraineeRecords::default())
    }

    /// Where the records are read, in words (a server without its password, or a file).
    fn place(&self) -> String {
        "the records".into()
    }

    /// Every trainee with their group and history, the courses, and where they were read.
    fn everyone(&self) -> Result<Everyone, String> {
        Err("these records keep no list of trainees".into())
    }

    /// Makes a change to the courses; what was done, in words.
    fn change_courses(&self, _change: &CourseChange) -> Result<String, String> {
        Err("these records keep no courses".into())
    }
}

/// The courses, and what the records say of one trainee.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TraineeRecords {
    pub courses: CourseBook,
    /// Their study group in the records.
    pub group: Option<String>,
    /// Why their name may not start a session: another trainee it is to a person
    /// (`records::db::Records::name_collision`), or whose session files would share its
    /// folder.
    pub collision: Option<String>,
}

/// Why `name` collides with `other`, or nothing.
pub fn collision_words(name: &str, other: &str) -> String {
    format!(
        "the trainee name {name:?} collides with {other:?}, already in the records (the same to a person, or the same session folder): use that name, or one clearly different"
    )
}

/// Another trainee of `db` that `name` collides with, in words.
pub fn name_collision(db: &records::db::Records, name: &str) -> Result<Option<String>, String> {
    if let Some(other) = db.name_collision(name).map_err(|e| e.to_string())? {
        return Ok(Some(collision_words(name, &other)));
    }
    let folder = crate::session::file_safe(name);
    Ok(db
        .trainees()
        .map_err(|e| e.to_string())?
        .into_iter()
        .find(|(other, _)| other != name && crate::session::file_safe(other) == folder)
        .map(|(other, _)| collision_words(name, &other)))
}

/// What the lab view is made from.
#[derive(Clone, Debug, Default)]
pub struct Everyone {
    /// Where it was read (a server's address without its password, or the file).
    pub place: String,
    /// `(trainee, group, history)`, by name.
    pub trainees: Vec<(String, Option<String>, History)>,
    pub courses: CourseBook,
}

/// A change an instructor makes to the courses (Set-up's course editor).
#[derive(Clone, Debug, PartialEq)]
pub enum CourseChange {
    Save(Course),
    Delete(String),
    /// `None`: the assignment taken away.
    Assign(Assignee, Option<String>),
}

/// The records: the lab's server when one is set (every station's trials), else, or while
/// the server is away, the records database in the data directory.
pub struct RecordsDatabase {
    dirs: Dirs,
    server: Option<String>,
    /// The server's connection, kept between lookups (opening one logs in and checks the
    /// schema); dropped when it breaks.
    connection: Mutex<Option<records::db::Records>>,
}

impl RecordsDatabase {
    pub fn new(dirs: Dirs, server: Option<String>) -> Self {
        RecordsDatabase {
            dirs,
            server,
            connection: Mutex::new(None),
        }
    }

    pub fn dirs(&self) -> &Dirs {
        &self.dirs
    }
}

impl RecordsDatabase {
    /// `read` on the server when one is set and answers, else on the station's own file.
    fn read<T>(
        &self,
        read: impl Fn(&records::db::Records) -> Result<T, String>,
    ) -> Result<T, String> {
        if let Some(url) = &self.server {
            let mut connection = self.connection.lock().unwrap_or_else(|p| p.into_inner());
            if connection
                .as_ref()
                .is_none_or(records::db::Records::is_broken)
            {
                *connection = records::db::Records::open_url(url).ok();
            }
            if let Some(server) = connection.as_ref()
                && let Ok(answer) = read(server)
            {
                return Ok(answer);
            }
        }
        let db = records::db::Records::open(&crate::records::database_path(&self.dirs))
            .map_err(|e| e.to_string())?;
        read(&db)
    }
}

impl HistorySource for RecordsDatabase {
    fn history(&self, trainee: &str) -> Result<History, String> {
        self.read(|db| history_in(db, trainee))
    }

    fn place(&self) -> String {
        match &self.server {
            Some(url) => records::pg::redact(url),
            None => crate::records::database_path(&self.dirs)
                .display()
                .to_string(),
        }
    }

    fn everyone(&self) -> Result<Everyone, String> {
        self.read(|db| {
            let trainees = db
                .trainees()
                .map_err(|e| e.to_string())?
                .into_iter()
                .map(|(name, group)| {
                    let history = history_in(db, &name)?;
                    Ok((name, group, history))
                })
                .collect::<Result<Vec<_>, String>>()?;
            Ok(Everyone {
                place: db.place().to_string(),
                trainees,
                courses: records::courses::course_book(db).map_err(|e| e.to_string())?,
            })
        })
    }

    fn courses(&self, trainee: &str) -> Result<TraineeRecords, String> {
        self.read(|db| {
            Ok(TraineeRecords {
                courses: records::courses::course_book(db).map_err(|e| e.to_string())?,
                group: db.group_of(trainee).map_err(|e| e.to_string())?,
                collision: name_collision(db, trainee)?,
            })
        })
    }

    /// On the lab's server when one is set (the courses every station follows; a server
    /// that is away is an error, not a change made here that the next sync would undo),
    /// else in the station's own file.
    fn change_courses(&self, change: &CourseChange) -> Result<String, String> {
        let db = match &self.server {
            Some(url) => records::db::Records::open_url(url),
            None => records::db::Records::open(&crate::records::database_path(&self.dirs)),
        }
        .map_err(|e| e.to_string())?;
        let now = twin::clock::now_rfc3339_utc();
        let done = match change {
            CourseChange::Save(course) => {
                records::courses::save_course(&db, course, &crate::courses::gate_parts(), &now)
                    .map(|()| format!("course `{}` saved", course.name.trim()))
            }
            CourseChange::Delete(name) => records::courses::delete_course(&db, name)
                .map(|n| format!("course `{name}` removed, and {n} assignments with it")),
            CourseChange::Assign(who, Some(course)) => {
                records::courses::assign(&db, who, Some(course), &now)
                    .map(|()| format!("{who} takes `{course}`"))
            }
            CourseChange::Assign(who, None) => records::courses::assign(&db, who, None, &now)
                .map(|()| format!("{who} takes no course")),
        };
        done.map(|words| format!("{words} ({})", db.place()))
            .map_err(|e| e.to_string())
    }
}

/// Every finished trial of `trainee` in the station's own records database, oldest session
/// first.
pub fn history(dirs: &Dirs, trainee: &str) -> Result<History, String> {
    let db = records::db::Records::open(&crate::records::database_path(dirs))
        .map_err(|e| e.to_string())?;
    history_in(&db, trainee)
}

/// Every finished trial of `trainee` in `db`; on a server each session says its station.
pub fn history_in(db: &records::db::Records, trainee: &str) -> Result<History, String> {
    let sessions = db.history(trainee).map_err(|e| e.to_string())?;
    Ok(sessions
        .into_iter()
        .flat_map(|(session, trials)| {
            let label = match &session.station {
                Some(station) => format!("{} · {station}", session.started),
                None => session.started.clone(),
            };
            trials.into_iter().filter_map(move |t| {
                serde_json::from_str(&t.detail)
                    .ok()
                    .map(|r| (label.clone(), r))
            })
        })
        .collect())
}

/// Where requests go to the worker and its answers come back into [`Answers`].
#[derive(SystemSet, Clone, Debug, PartialEq, Eq, Hash)]
pub struct LookupSystems;

/// The history source the worker uses; inserted before startup to replace the database.
#[derive(Resource, Clone)]
pub struct HistoryFrom(pub Arc<dyn HistorySource>);

/// A request from a panel.
#[derive(Message, Clone, Debug)]
pub enum Lookup {
    History {
        trainee: String,
    },
    Gates {
        rules: Rules,
    },
    /// Measured against the model's free run on one joint, at most 1500 points each.
    Overlay {
        /// Which state of the workbench it is (its count of changes to recordings or model).
        key: usize,
        model: ActuatorModel,
        measurement: Arc<Measurement>,
    },
    SerialPorts,
    Cameras,
    /// Every course, and the records' group of this trainee.
    Courses {
        trainee: String,
    },
    /// Every trainee of the records with their row of the lab view.
    Lab {
        rules: Rules,
        cusum: records::cusum::CusumSettings,
    },
    /// A printable report of `trainee` written into `out` (`trainee_report.rs`).
    Report {
        trainee: String,
        rules: Rules,
        cusum: records::cusum::CusumSettings,
        out: std::path::PathBuf,
    },
    /// A change to the courses, then the courses read again for `trainee`.
    ChangeCourses {
        change: CourseChange,
        trainee: String,
    },
}

/// The measured and simulated series of every joint the measurement holds, for the revision
/// in `key`.
#[derive(Clone, Debug)]
pub struct Overlay {
    pub key: usize,
    /// `(joint, measured, simulated)`, each `[t, position]`.
    pub joints: Vec<(twin::joints::Joint, Vec<[f64; 2]>, Vec<[f64; 2]>)>,
}

/// The last answer to each kind of lookup, and what is still being worked on.
#[derive(Resource, Default)]
pub struct Answers {
    /// `(trainee, their trials or why they could not be read)`.
    pub history: Option<(String, Result<History, String>)>,
    /// The gates for the rules they were computed with; `Err` when there is no bundle.
    pub gates: Option<(Rules, Result<Vec<Gate>, String>)>,
    pub overlay: Option<Overlay>,
    pub ports: Option<Vec<String>>,
    pub cameras: Option<Vec<(u32, String)>>,
    /// `(trainee, every course and the trainee's group in the records, or why not)`.
    pub courses: Option<(String, Result<TraineeRecords, String>)>,
    /// Where the last report was written (its index.html), or why it was not.
    pub report: Option<Result<std::path::PathBuf, String>>,
    /// The lab view, or why it could not be made.
    pub lab: Option<Result<crate::lab::LabView, String>>,
    /// What the last change to the courses did, or why it was refused.
    pub course_change: Option<Result<String, String>>,
    /// Lookups sent and not answered yet.
    pub pending: usize,
}

impl Answers {
    pub fn history_of(&self, trainee: &str) -> Option<&Result<History, String>> {
        self.history
            .as_ref()
            .filter(|(who, _)| who == trainee)
            .map(|(_, h)| h)
    }

    pub fn courses_of(&self, trainee: &str) -> Option<&Result<TraineeRecords, String>> {
        self.courses
            .as_ref()
            .filter(|(who, _)| who == trainee)
            .map(|(_, c)| c)
    }
}

enum Answer {
    History(String, Result<History, String>),
    Gates(Rules, Result<Vec<Gate>, String>),
    Overlay(Overlay),
    Ports(Vec<String>),
    Cameras(Vec<(u32, String)>),
    Courses(String, Result<TraineeRecords, String>),
    Lab(Result<crate::lab::LabView, String>),
    Report(Result<std::path::PathBuf, String>),
    /// What the change did, and the courses read again after it.
    CourseChanged(
        Result<String, String>,
        String,
        Result<TraineeRecords, String>,
    ),
}

/// What the worker needs besides the request: the models for the gates.
struct Context {
    history: Arc<dyn HistorySource>,
    bundle: Option<Arc<Bundle>>,
    scorer: Option<Scorer>,
    /// The last gates computed and their rules (the experts' runs take a while; the lab
    /// view and the review ask for the same ones).
    gates: Mutex<Option<(Rules, Result<Vec<Gate>, String>)>>,
}

impl Context {
    fn gates(&self, rules: &Rules) -> Result<Vec<Gate>, String> {
        let mut cache = self.gates.lock().unwrap_or_else(|p| p.into_inner());
        if let Some((for_rules, gates)) = cache.as_ref()
            && for_rules == rules
        {
            return gates.clone();
        }
        let gates = match (&self.bundle, &self.scorer) {
            (Some(bundle), Some(scorer)) => Ok(crate::gates::expert_gates(bundle, scorer, rules)),
            _ => Err("proficiency gates need the model bundle (its expert demonstrations)".into()),
        };
        *cache = Some((rules.clone(), gates.clone()));
        gates
    }
}

/// Writes `trainee`'s report into `out`; its index.html.
fn report(
    context: &Context,
    trainee: &str,
    rules: &Rules,
    cusum: records::cusum::CusumSettings,
    out: &std::path::Path,
) -> Result<std::path::PathBuf, String> {
    let test = records::cusum::CusumTest::new(cusum)?;
    let history = context.history.history(trainee)?;
    let TraineeRecords { courses, group, .. } = context.history.courses(trainee)?;
    let gates = context.gates(rules).unwrap_or_default();
    let place = context.history.place();
    crate::trainee_report::write(
        out,
        &crate::trainee_report::ReportInput {
            trainee,
            group,
            history: &history,
            courses: &courses,
            gates: &gates,
            test: &test,
            place: &place,
        },
    )?;
    Ok(out.join("index.html"))
}

/// Every trainee of the records, each with their row of the lab view.
fn lab_view(
    context: &Context,
    rules: &Rules,
    cusum: records::cusum::CusumSettings,
) -> Result<crate::lab::LabView, String> {
    let test = records::cusum::CusumTest::new(cusum)?;
    let everyone = context.history.everyone()?;
    // Without a bundle there are no gates: each task is judged on reaching it.
    let gates = context.gates(rules).unwrap_or_default();
    let rows = everyone
        .trainees
        .into_iter()
        .map(|(trainee, group, history)| {
            crate::lab::trainee_row(&trainee, group, &history, &everyone.courses, &gates, &test)
        })
        .collect();
    Ok(crate::lab::LabView {
        place: everyone.place,
        test,
        rows,
    })
}

#[derive(Resource)]
struct Worker {
    requests: Mutex<Sender<Lookup>>,
    answers: Mutex<Receiver<Answer>>,
}

pub(crate) fn plugin(app: &mut App) {
    app.add_message::<Lookup>()
        .init_resource::<Answers>()
        .add_systems(Startup, start_worker)
        .add_systems(
            Update,
            (send_lookups, take_answers).chain().in_set(LookupSystems),
        );
}

fn start_worker(
    mut commands: Commands,
    dirs: Res<Dirs>,
    settings: Res<crate::config::StationConfig>,
    models: Res<crate::models::Models>,
    source: Option<Res<HistoryFrom>>,
) {
    let context = Context {
        history: source.map(|s| s.0.clone()).unwrap_or_else(|| {
            Arc::new(RecordsDatabase::new(
                dirs.clone(),
                settings.records_address(),
            ))
        }),
        bundle: models.bundle.clone(),
        scorer: models.scorer.clone(),
        gates: Mutex::new(None),
    };
    let (request_tx, request_rx) = channel::<Lookup>();
    let (answer_tx, answer_rx) = channel();
    crate::priority::spawn_worker("panel lookups", move || {
        for request in request_rx {
            if answer_tx.send(answer(&context, request)).is_err() {
                break;
            }
        }
    })
    .expect("spawning the lookup thread");
    commands.insert_resource(Worker {
        requests: Mutex::new(request_tx),
        answers: Mutex::new(answer_rx),
    });
}

fn answer(context: &Context, request: Lookup) -> Answer {
    match request {
        Lookup::Courses { trainee } => {
            let courses = context.history.courses(&trainee);
            Answer::Courses(trainee, courses)
        }
        Lookup::ChangeCourses { change, trainee } => {
            let done = context.history.change_courses(&change);
            let courses = context.history.courses(&trainee);
            Answer::CourseChanged(done, trainee, courses)
        }
        Lookup::History { trainee } => {
            let h = context.history.history(&trainee);
            Answer::History(trainee, h)
        }
        Lookup::Gates { rules } => {
            let gates = context.gates(&rules);
            Answer::Gates(rules, gates)
        }
        Lookup::Lab { rules, cusum } => Answer::Lab(lab_view(context, &rules, cusum)),
        Lookup::Report {
            trainee,
            rules,
            cusum,
            out,
        } => Answer::Report(report(context, &trainee, &rules, cusum, &out)),
        Lookup::Overlay {
            key,
            model,
            measurement: m,
        } => {
            let sim = identify::free_run(&model, &m);
            let stride = (m.len() / 1500).max(1);
            let series = |of: &dyn Fn(usize) -> f64| -> Vec<[f64; 2]> {
                (0..m.len().min(sim.len()))
                    .step_by(stride)
                    .map(|i| [i as f64 * m.period, of(i)])
                    .collect()
            };
            Answer::Overlay(Overlay {
                key,
                joints: m
                    .joints()
                    .map(|j| {
                        let i = j.index();
                        (j, series(&|k| m.positions[k][i]), series(&|k| sim[k][i]))
                    })
                    .collect(),
            })
        }
        Lookup::SerialPorts => Answer::Ports(link::rig::serial_ports().unwrap_or_default()),
        Lookup::Cameras => Answer::Cameras(vision::list_devices()),
    }
}

fn send_lookups(
    mut lookups: MessageReader<Lookup>,
    worker: Option<Res<Worker>>,
    mut answers: ResMut<Answers>,
) {
    let Some(worker) = worker else { return };
    let requests = worker.requests.lock().expect("lookup requests");
    for lookup in lookups.read() {
        if requests.send(lookup.clone()).is_ok() {
            answers.pending += 1;
        }
    }
}

fn take_answers(worker: Option<Res<Worker>>, mut answers: ResMut<Answers>) {
    let Some(worker) = worker else { return };
    let received = worker.answers.lock().expect("lookup answers");
    while let Ok(answer) = received.try_recv() {
        answers.pending = answers.pending.saturating_sub(1);
        match answer {
            Answer::History(trainee, h) => answers.history = Some((trainee, h)),
            Answer::Gates(rules, g) => answers.gates = Some((rules, g)),
            Answer::Overlay(o) => answers.overlay = Some(o),
            Answer::Ports(p) => answers.ports = Some(p),
            Answer::Cameras(c) => answers.cameras = Some(c),
            Answer::Courses(trainee, c) => answers.courses = Some((trainee, c)),
            Answer::Lab(lab) => answers.lab = Some(lab),
            Answer::Report(r) => answers.report = Some(r),
            Answer::CourseChanged(done, trainee, c) => {
                answers.course_change = Some(done);
                answers.courses = Some((trainee, c));
            }
        }
    }
}
