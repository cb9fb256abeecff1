//! The station's command line.

use std::path::PathBuf;

use bevy::prelude::*;
use clap::Parser;

#[derive(Parser, Debug, Clone, Resource, Default)]
#[command(
    name = "station",
    version,
    about = "Laparoscopy training station (simulated rig by default)"
)]
#[command(group(clap::ArgGroup::new("opened").args(["workbench", "browse"])))]
pub struct StationArgs {
    /// Serial port of a real rig (or of `rig sim-device`); overrides the saved choice.
    #[arg(long)]
    pub port: Option<String>,
    /// Where the settings live (default: the user's config directory).
    #[arg(long)]
    pub config_dir: Option<PathBuf>,
    /// Where sessions are recorded (default: the user's data directory).
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// Open on the practice page with a session started (for a trainee's kiosk).
    #[arg(long)]
    pub practise: bool,
    /// Open on the camera panel (the engineer checking vision).
    #[arg(long, conflicts_with = "practise")]
    pub camera: bool,
    /// Open on the review page (the instructor's way in).
    #[arg(long, conflicts_with_all = ["practise", "camera"])]
    pub review: bool,
    /// Open on the lab page: every trainee of the records (the instructor's overview).
    #[arg(long, conflicts_with_all = ["practise", "camera", "review"])]
    pub lab: bool,
    /// Open on Set-up (the course editor there shows the trainee's course).
    #[arg(long, conflicts_with_all = ["practise", "camera", "review", "lab"])]
    pub setup: bool,
    /// Open on the workbench with this measurement loaded (the engineer's way in); given
    /// more than once, the recordings are fitted together and the last one validates.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["practise", "camera", "review"])]
    pub workbench: Vec<PathBuf>,
    /// Open on the workbench with the desktop's file dialog, to choose the measurement there.
    #[arg(long, conflicts_with_all = ["practise", "camera", "review", "workbench"])]
    pub browse: bool,
    /// With --workbench or --browse: diagnose the measurement as soon as it is read.
    #[arg(long, requires = "opened")]
    pub diagnose: bool,
    /// Smoke mode: render this many frames, then exit.
    #[arg(long)]
    pub frames: Option<u32>,
    /// With --frames: write a screenshot of the last frame here (PNG).
    #[arg(long, requires = "frames")]
    pub screenshot: Option<PathBuf>,
    /// With --frames: at exit, write how the station and the rig's control loop kept up
    /// (`{"frames", "watchdog_trips", "faults", "control_period_ms": {"mean", "p99", "max"}}`).
    #[arg(long, requires = "frames")]
    pub report_json: Option<PathBuf>,
    /// The records to use: a lab's server (`postgres://user:password@host/db`) or a SQLite
    /// file. For the station this replaces the saved `records_server` (it still writes its
    /// own file first); for the instructor tools it is where they read and write.
    #[arg(long, global = true, value_name = "URL|FILE")]
    pub records: Option<String>,
    /// Instructor tools that run without opening the station.
    #[command(subcommand)]
    pub command: Option<StationCommand>,
}

#[derive(clap::Subcommand, Debug, Clone)]
pub enum StationCommand {
    /// The study mode's statistics.
    #[command(subcommand)]
    Study(StudyCommand),
    /// A lab's records server.
    #[command(subcommand)]
    Records(RecordsCommand),
}

#[derive(clap::Subcommand, Debug, Clone)]
pub enum RecordsCommand {
    /// N station processes write M trials each at once, each into its own file with its sync
    /// pushing to the server at --url; then the server is read back and every trial counted.
    Bench {
        #[arg(long)]
        url: String,
        #[arg(long, default_value_t = 8)]
        stations: usize,
        #[arg(long, default_value_t = 200)]
        trials: usize,
        /// Pause between one station's trials, ms (0: as fast as the files commit).
        #[arg(long, default_value_t = 0)]
        pace_ms: u64,
        /// Print {"written", "read_back", "duplicates", "lost", "commit_ms": {"p50", "p99"}, …}.
        #[arg(long)]
        json: bool,
        /// Each station pushes under a station login of its own (made by --url's login, the
        /// server's admin, after `records init-server`, and removed at the end): the
        /// locked-down lab's path, row-level policies and all.
        #[arg(long)]
        station_logins: bool,
    },
    /// Sets a lab's server up, as its admin (the login that owns the records database):
    /// migrates it, makes the station and instructor roles, their grants and row-level
    /// policies (docs/lab.md). Run again after an upgrade.
    InitServer {
        #[arg(long)]
        url: String,
    },
    /// A trainee's or a group's trials as CSV (one row per trial: who, where, when, phase and
    /// every measure), from --records (a server or a file) or this station's own file.
    Export {
        #[arg(long, group = "whose")]
        trainee: Option<String>,
        #[arg(long, group = "whose")]
        group: Option<String>,
        /// Every trainee.
        #[arg(long, group = "whose")]
        everyone: bool,
        /// The CSV file to write (written whole or not at all).
        #[arg(long)]
        out: PathBuf,
    },
    /// A printable report of one trainee (index.html with its plots): course step, learning
    /// curves, each task's gate and what holds them back, CUSUM per task, the last session
    /// with its debriefs. From --records (a server or a file) or this station's own file.
    Report {
        #[arg(long)]
        trainee: String,
        /// The directory to write (made if needed).
        #[arg(long)]
        out: PathBuf,
    },
    /// Erases a trainee, as the admin: every session, trial and score of theirs leaves the
    /// server now and each station's file (and its session files) at its next sync, and the
    /// server refuses them from then on. Irreversible: --yes confirms.
    Erase {
        #[arg(long)]
        url: String,
        #[arg(long)]
        trainee: String,
        #[arg(long)]
        yes: bool,
    },
    /// Makes a login for a station or an instructor, or gives it a new password, as the
    /// admin. The password: LAPSIM_NEW_PASSWORD, else the first line of stdin.
    AddLogin {
        #[arg(long)]
        url: String,
        /// A station's login; its name is the station's `station_id`.
        #[arg(
            long,
            conflicts_with = "instructor",
            required_unless_present = "instructor"
        )]
        station: Option<String>,
        #[arg(long)]
        instructor: Option<String>,
    },
    /// One station of the benchmark (started by `records bench`).
    #[command(hide = true)]
    BenchStation {
        #[arg(long)]
        dir: PathBuf,
        #[arg(long)]
        url: String,
        #[arg(long)]
        station: String,
        #[arg(long)]
        trials: usize,
        #[arg(long, default_value_t = 0)]
        pace_ms: u64,
    },
    /// Where this station's trials stand on the server: connected, and how many wait.
    Status,
    /// Curricula (docs/station.md, "Courses"): courses stored from their TOML files, listed,
    /// assigned to a trainee or a group, or removed, in --records (a lab's server or a file)
    /// or this station's own file.
    #[command(subcommand)]
    Course(CourseCommand),
}

#[derive(clap::Subcommand, Debug, Clone)]
pub enum CourseCommand {
    /// Stores the course of a TOML file (one of that name is replaced), checked whole first.
    Put { file: PathBuf },
    /// Every course with its steps, and who takes which.
    List,
    /// Prints a stored course as its TOML file (to edit and put back).
    Show { name: String },
    /// Assigns a course to a trainee or to every trainee of a group (a trainee's own
    /// assignment wins); `--none` takes the assignment away.
    Assign {
        #[arg(required_unless_present = "none", conflicts_with = "none")]
        course: Option<String>,
        #[arg(long)]
        none: bool,
        #[arg(long, group = "who", required = true)]
        trainee: Option<String>,
        #[arg(long, group = "who")]
        group: Option<String>,
    },
    /// Removes a course, and its assignments with it.
    Remove { name: String },
}

#[derive(clap::Subcommand, Debug, Clone)]
pub enum StudyCommand {
    /// Two-sample t-test from summary statistics (for example a published table): Student's
    /// pooled test, or Welch's with --welch.
    Ttest {
        /// Group A as MEAN,SD,N (sample standard deviation).
        #[arg(long, value_parser = parse_summary)]
        a: records::stats::Summary,
        /// Group B as MEAN,SD,N.
        #[arg(long, value_parser = parse_summary)]
        b: records::stats::Summary,
        /// Welch's test (unequal variances) instead of the pooled one.
        #[arg(long)]
        welch: bool,
        /// Print one JSON object: {"t", "df", "p_two_sided"}.
        #[arg(long)]
        json: bool,
    },
    /// Put a trainee in a study group (e.g. station, box).
    Group {
        #[arg(long)]
        trainee: String,
        #[arg(long)]
        group: String,
    },
    /// Enter a trainee's test scores by hand (the box-training group has no station sessions).
    Enter {
        #[arg(long)]
        trainee: String,
        #[arg(long)]
        pre: Option<f64>,
        #[arg(long)]
        post: Option<f64>,
    },
    /// The validity check: synthetic trainees from novice to expert-like scored by the
    /// station (rules from the settings, the model bundle's discriminator); Spearman's ρ.
    Validity {
        #[arg(long, default_value_t = 10)]
        trainees: usize,
        #[arg(long)]
        json: bool,
    },
    /// Sessions of a synthetic trainee whose skill rises session by session, written to the
    /// records (marked synthetic), to see the review page before there are trainees.
    Demo {
        #[arg(long, default_value = "demo trainee (synthetic)")]
        trainee: String,
        #[arg(long, default_value_t = 4)]
        sessions: usize,
        /// The first session's skill (0 novice … 1 expert-like).
        #[arg(long, default_value_t = 0.15)]
        first_skill: f64,
        /// The skill the last session reaches.
        #[arg(long, default_value_t = 0.85)]
        final_skill: f64,
    },
    /// The study report from the records: eq. (7) test scores, improvements, the group
    /// t-tests and plots (index.html, improvement.png, curves.png, study.json).
    Report {
        #[arg(long, default_value = "study-report")]
        out: PathBuf,
        #[arg(long, default_value_t = 300.0)]
        c7: f64,
        #[arg(long, default_value_t = 100.0)]
        c8: f64,
        /// Print the results as JSON too.
        #[arg(long)]
        json: bool,
    },
}

/// `MEAN,SD,N`, e.g. `178.48,86.97,25`.
fn parse_summary(text: &str) -> Result<records::stats::Summary, String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [mean, sd, n] = parts[..] else {
        return Err(format!(
            "expected MEAN,SD,N (e.g. 178.48,86.97,25), got {text:?}"
        ));
    };
    let number = |name: &str, v: &str| -> Result<f64, String> {
        v.parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("{name} must be a number, got {v:?}"))
    };
    let n: usize = n
        .parse()
        .map_err(|_| format!("N must be a whole number, got {n:?}"))?;
    Ok(records::stats::Summary {
        mean: number("MEAN", mean)?,
        sd: number("SD", sd)?,
        n,
    })
}

/// Runs an instructor tool; the exit code.
pub fn run_command(
    command: StationCommand,
    records: Option<&str>,
    dirs: &crate::config::Dirs,
) -> i32 {
    let done = match command {
        StationCommand::Study(c) => run_study(c, records, dirs),
        StationCommand::Records(c) => run_records(c, records, dirs),
    };
    match done {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("station: {e}");
            2
        }
    }
}

/// The records the instructor tools use: `--records` (a server or a file), else this
/// station's own file.
fn open_records(
    records: Option<&str>,
    dirs: &crate::config::Dirs,
) -> Result<records::db::Records, String> {
    use records::db::Records;
    match records {
        Some(url) if Records::is_server_address(url) => Records::open_url(url),
        Some(file) => Records::open(std::path::Path::new(file)),
        None => Records::open(&crate::records::database_path(dirs)),
    }
    .map_err(|e| e.to_string())
}

fn run_study(
    command: StudyCommand,
    records: Option<&str>,
    dirs: &crate::config::Dirs,
) -> Result<(), String> {
    use records::db::Phase;
    let open = || open_records(records, dirs);
    let now = twin::clock::now_rfc3339_utc();
    match command {
        StudyCommand::Ttest { a, b, welch, json } => {
            let r = if welch {
                records::stats::welch(&a, &b)
            } else {
                records::stats::student(&a, &b)
            }
            .map_err(|e| e.to_string())?;
            if json {
                println!(
                    "{}",
                    serde_json::json!({"t": r.t, "df": r.df, "p_two_sided": r.p_two_sided})
                );
            } else {
                let name = if welch { "Welch" } else { "Student (pooled)" };
                println!(
                    "{name}: t = {:.3}, df = {:.2}, two-sided p = {:.4}",
                    r.t, r.df, r.p_two_sided
                );
            }
        }
        StudyCommand::Group { trainee, group } => {
            open()?
                .set_group(&trainee, Some(&group), &now)
                .map_err(|e| e.to_string())?;
        }
        StudyCommand::Enter { trainee, pre, post } => {
            if pre.is_none() && post.is_none() {
                return Err("give --pre, --post or both".into());
            }
            let db = open()?;
            for (phase, score) in [(Phase::PreTest, pre), (Phase::PostTest, post)] {
                if let Some(score) = score {
                    if !score.is_finite() {
                        return Err(format!("{}: the score must be a number", phase.as_str()));
                    }
                    db.enter_score(&trainee, phase, score, &now)
                        .map_err(|e| e.to_string())?;
                }
            }
        }
        StudyCommand::Validity { trainees, json } => {
            if trainees < 3 {
                return Err("--trainees must be at least 3".into());
            }
            let (config, _) = crate::config::load(&dirs.config_file());
            let models = crate::models::load(&config);
            let scorer = models
                .scorer
                .ok_or_else(|| models.problem.unwrap_or_default())?;
            let (rows, rho, rho_d_w) =
                crate::synthetic_trainees::validity(&config.rules, &scorer, trainees);
            let independent = crate::independent_trainees::validity(&config.rules, &scorer);
            if json {
                println!(
                    "{}",
                    serde_json::json!({
                        "trainees": rows,
                        "spearman_score": rho,
                        "spearman_d_w": rho_d_w,
                        "independent": independent,
                    })
                );
            } else {
                println!("The station's own synthetic trainees (the experts' motion model):");
                println!("skill  mean score  mean D_w  mean time (s)");
                for r in &rows {
                    println!(
                        "{:5.2}  {:10.1}  {:8.3}  {:13.2}",
                        r.skill, r.mean_score, r.mean_d_w, r.mean_time_s
                    );
                }
                println!(
                    "Spearman rho (skill, score) = {rho:.3}; (skill, D_w alone) = {rho_d_w:.3}"
                );
                let v = &independent;
                println!();
                println!(
                    "The independent generator (submovements with bell-shaped speed, band-limited tremor; {} levels x 2 wrists x {} per task):",
                    crate::independent_trainees::LEVELS.len(),
                    crate::independent_trainees::SEEDS
                );
                println!("task   rho(D_w)  rho(score)");
                for (task, r) in &v.per_task {
                    println!("{task:5}  {:8.3}  {:10.3}", r.d_w, r.score);
                }
                println!("all    {:8.3}  {:10.3}", v.overall.d_w, v.overall.score);
                println!(
                    "still wrist {:.3} / {:.3}; turning wrist {:.3} / {:.3}; every time fixed (D_w alone) {:.3}",
                    v.still_wrist.d_w,
                    v.still_wrist.score,
                    v.turning_wrist.d_w,
                    v.turning_wrist.score,
                    v.time_matched.d_w
                );
                println!(
                    "experts (both wrists) above every intermediate trainee: {} (smallest margin {:+.3} in D_w, on {})",
                    if v.expert_margin > 0.0 { "yes" } else { "NO" },
                    v.expert_margin,
                    v.expert_margin_task
                );
            }
        }
        StudyCommand::Demo {
            trainee,
            sessions,
            first_skill,
            final_skill,
        } => {
            if sessions == 0 {
                return Err("--sessions must be at least 1".into());
            }
            if !(0.15..=1.0).contains(&final_skill) {
                return Err(format!(
                    "--final-skill must be 0.15 to 1, not {final_skill}"
                ));
            }
            // One session a day from 2026-01-01 09:00 UTC.
            const FIRST_DAY: u64 = 1_767_258_000;
            let (config, _) = crate::config::load(&dirs.config_file());
            let models = crate::models::load(&config);
            let scorer = models
                .scorer
                .ok_or_else(|| models.problem.unwrap_or_default())?;
            let written: Vec<(String, Vec<crate::practice::TrialResult>)> = (0..sessions)
                .map(|k| {
                    // From a novice towards the experts, one step a session.
                    let skill = first_skill
                        + (final_skill - first_skill) * k as f64 / (sessions.max(2) - 1) as f64;
                    (
                        twin::clock::rfc3339_utc(FIRST_DAY + 86_400 * k as u64),
                        crate::synthetic_trainees::session(
                            skill,
                            &config.rules,
                            &scorer,
                            k as u64 + 1,
                        ),
                    )
                })
                .collect();
            let mut db = open()?;
            let added = crate::records::store_synthetic_sessions(&mut db, &trainee, &written)?;
            println!("wrote {added} trials in {sessions} sessions for {trainee:?}");
        }
        StudyCommand::Report { out, c7, c8, json } => {
            let db = open()?;
            let study = records::study::results(&db, &records::study::StudyConfig { c7, c8 })
                .map_err(|e| e.to_string())?;
            let written = records::study::write_report(&out, &study)?;
            if json {
                println!("{}", serde_json::to_string(&study).expect("serialises"));
            }
            for w in written {
                eprintln!("station: wrote {}", w.display());
            }
        }
    }
    Ok(())
}

/// 64 bits from the kernel's random source (a throwaway password).
fn random_u64() -> u64 {
    use std::io::Read;
    let mut bytes = [0u8; 8];
    match std::fs::File::open("/dev/urandom").and_then(|mut f| f.read_exact(&mut bytes)) {
        Ok(()) => u64::from_le_bytes(bytes),
        Err(_) => std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64),
    }
}

fn run_course(
    command: CourseCommand,
    records: Option<&str>,
    dirs: &crate::config::Dirs,
) -> Result<(), String> {
    use records::courses::{self, Assignee, Course, Until};
    let db = open_records(records, dirs)?;
    let now = twin::clock::now_rfc3339_utc();
    let parts = crate::courses::gate_parts();
    match command {
        CourseCommand::Put { file } => {
            let text = std::fs::read_to_string(&file)
                .map_err(|e| format!("{}: cannot read: {e}", file.display()))?;
            let course = Course::from_toml(&text, &file.display().to_string(), &parts)?;
            courses::save_course(&db, &course, &parts, &now).map_err(|e| e.to_string())?;
            println!(
                "course `{}` ({} steps) stored in {}",
                course.name,
                course.steps.len(),
                db.place()
            );
        }
        CourseCommand::List => {
            let book = courses::course_book(&db).map_err(|e| e.to_string())?;
            if book.courses.is_empty() {
                println!("no courses in {}", db.place());
            }
            for course in &book.courses {
                println!("{}", course.name);
                for (i, step) in course.steps.iter().enumerate() {
                    let tasks: Vec<String> = step
                        .targets()
                        .unwrap_or_default()
                        .iter()
                        .map(|t| t.to_string())
                        .collect();
                    let until = match step.until() {
                        Until::Gate(parts) => format!("gate: {}", parts.join(", ")),
                        Until::Attempts(n) => format!("a test: {n} attempts each"),
                    };
                    println!(
                        "  {}. {} [{}] {}, {until}",
                        i + 1,
                        step.name,
                        tasks.join(" "),
                        step.phase.as_str()
                    );
                }
            }
            for (who, course) in &book.assignments {
                println!("{who}: {course}");
            }
        }
        CourseCommand::Show { name } => {
            let book = courses::course_book(&db).map_err(|e| e.to_string())?;
            let course = book
                .course(&name)
                .ok_or_else(|| format!("{}: no course named `{name}`", db.place()))?;
            print!("{}", course.to_toml());
        }
        CourseCommand::Assign {
            course,
            none: _,
            trainee,
            group,
        } => {
            let who = match (trainee, group) {
                (Some(t), _) => Assignee::Trainee(t),
                (None, Some(g)) => Assignee::Group(g),
                (None, None) => return Err("--trainee NAME or --group NAME".into()),
            };
            courses::assign(&db, &who, course.as_deref(), &now).map_err(|e| e.to_string())?;
            match course {
                Some(c) => println!("{who} takes `{c}` ({})", db.place()),
                None => println!("{who} takes no course ({})", db.place()),
            }
        }
        CourseCommand::Remove { name } => {
            let n = courses::delete_course(&db, &name).map_err(|e| e.to_string())?;
            println!(
                "course `{name}` removed with its {n} assignments ({})",
                db.place()
            );
        }
    }
    Ok(())
}

fn run_records(
    command: RecordsCommand,
    records: Option<&str>,
    dirs: &crate::config::Dirs,
) -> Result<(), String> {
    match command {
        RecordsCommand::Bench {
            url,
            stations,
            trials,
            pace_ms,
            json,
            station_logins,
        } => {
            if stations == 0 || trials == 0 {
                return Err("--stations and --trials must be at least 1".into());
            }
            // Throwaway logins: a password of the run's own, never printed.
            let password = format!("bench-{:016x}", random_u64());
            let made = std::cell::RefCell::new(Vec::new());
            let exe = std::env::current_exe().map_err(|e| e.to_string())?;
            let work = dirs.data.join("records-bench");
            // Each run starts from empty station files.
            let _ = std::fs::remove_dir_all(&work);
            let result = records::lab::run_bench(&url, stations, trials, &work, |_, dir, id| {
                let station_url = if station_logins {
                    if let Err(e) = records::roles::add_login(
                        &url,
                        records::roles::Login::Station,
                        id,
                        &password,
                    ) {
                        eprintln!("station: {e}");
                    }
                    made.borrow_mut().push(id.to_string());
                    records::pg::with_login(&url, id, &password)
                } else {
                    url.clone()
                };
                let mut c = std::process::Command::new(&exe);
                c.args([
                    "records",
                    "bench-station",
                    "--url",
                    &station_url,
                    "--station",
                    id,
                ])
                .arg("--dir")
                .arg(dir)
                .args(["--trials", &trials.to_string()])
                .args(["--pace-ms", &pace_ms.to_string()]);
                c
            });
            for login in made.into_inner() {
                if let Err(e) = records::roles::drop_login(&url, &login) {
                    eprintln!("station: bench login {login} left on the server: {e}");
                }
            }
            let result = result?;
            let _ = std::fs::remove_dir_all(&work);
            if json {
                println!("{}", serde_json::to_string(&result).expect("serialises"));
            } else {
                println!(
                    "{} stations × {} trials in {:.1} s: written {}, read back {}, duplicates {}, lost {}",
                    result.stations,
                    result.trials_per_station,
                    result.seconds,
                    result.written,
                    result.read_back,
                    result.duplicates,
                    result.lost
                );
                println!(
                    "commit of one trial: on the server p50 {:.2} ms, p99 {:.2} ms; in the station's own SQLite file p50 {:.2} ms, p99 {:.2} ms",
                    result.commit_ms.p50,
                    result.commit_ms.p99,
                    result.local_commit_ms.p50,
                    result.local_commit_ms.p99
                );
            }
            if result.lost > 0 || result.duplicates > 0 {
                return Err(format!(
                    "{} trials lost and {} duplicated",
                    result.lost, result.duplicates
                ));
            }
        }
        RecordsCommand::BenchStation {
            dir,
            url,
            station,
            trials,
            pace_ms,
        } => {
            let report = records::lab::run_station(
                &dir,
                &url,
                &station,
                trials,
                std::time::Duration::from_millis(pace_ms),
                std::time::Duration::from_secs(120),
            )
            .map_err(|e| e.to_string())?;
            println!("{}", serde_json::to_string(&report).expect("serialises"));
        }
        RecordsCommand::InitServer { url } => {
            let report = records::roles::init_server(&url).map_err(|e| e.to_string())?;
            println!(
                "{}: records at schema {}; roles {} and {} with their grants and row-level policies{}",
                records::pg::redact(&url),
                report.schema_version,
                records::roles::STATION_ROLE,
                records::roles::INSTRUCTOR_ROLE,
                if report.roles_made.is_empty() {
                    " (the roles were there: grants and policies renewed)".to_string()
                } else {
                    format!(" (made now: {})", report.roles_made.join(", "))
                }
            );
            println!(
                "next: `station records add-login --url … --station NAME` for each station (NAME is its station_id), `--instructor NAME` for each instructor"
            );
        }
        RecordsCommand::Export {
            trainee,
            group,
            everyone,
            out,
        } => {
            use records::export::Selection;
            let selection = match (trainee, group, everyone) {
                (Some(t), _, _) => Selection::Trainee(t),
                (None, Some(g), _) => Selection::Group(g),
                (None, None, true) => Selection::Everyone,
                (None, None, false) => {
                    return Err("whose trials: --trainee NAME, --group NAME or --everyone".into());
                }
            };
            let db = open_records(records, dirs)?;
            let (csv, n) =
                records::export::trials_csv(&db, &selection).map_err(|e| e.to_string())?;
            twin::error::write_atomically(&out, csv.as_bytes())
                .map_err(|e| format!("{}: cannot write: {e}", out.display()))?;
            println!(
                "{n} trials from {} written to {}",
                db.place(),
                out.display()
            );
        }
        RecordsCommand::Report { trainee, out } => {
            let (config, _) = crate::config::load(&dirs.config_file());
            let models = crate::models::load(&config);
            let gates = match (&models.bundle, &models.scorer) {
                (Some(bundle), Some(scorer)) => {
                    crate::gates::expert_gates(bundle, scorer, &config.rules)
                }
                // Without the bundle there are no gates; the report says what it can.
                _ => Vec::new(),
            };
            let db = open_records(records, dirs)?;
            let history = crate::lookups::history_in(&db, &trainee)?;
            let group = db.group_of(&trainee).map_err(|e| e.to_string())?;
            let courses = records::courses::course_book(&db).map_err(|e| e.to_string())?;
            let test = records::cusum::CusumTest::new(config.cusum)?;
            let written = crate::trainee_report::write(
                &out,
                &crate::trainee_report::ReportInput {
                    trainee: &trainee,
                    group,
                    history: &history,
                    courses: &courses,
                    gates: &gates,
                    test: &test,
                    place: db.place(),
                },
            )?;
            for w in written {
                eprintln!("station: wrote {}", w.display());
            }
        }
        RecordsCommand::Erase { url, trainee, yes } => {
            if !yes {
                return Err(format!(
                    "erasing {trainee:?} cannot be undone: add --yes to confirm"
                ));
            }
            let erased = records::erasure::erase(&url, &trainee).map_err(|e| e.to_string())?;
            println!(
                "{trainee:?} erased at {} (server time): {} sessions, {} trials, {} scores gone from the server; each station drops its copy at its next sync",
                erased.at, erased.sessions, erased.trials, erased.scores
            );
        }
        RecordsCommand::AddLogin {
            url,
            station,
            instructor,
        } => {
            let (kind, name) = match (station, instructor) {
                (Some(s), _) => (records::roles::Login::Station, s),
                (None, Some(i)) => (records::roles::Login::Instructor, i),
                (None, None) => return Err("--station NAME or --instructor NAME".into()),
            };
            let password = match std::env::var("LAPSIM_NEW_PASSWORD") {
                Ok(p) if !p.is_empty() => p,
                _ => {
                    eprintln!("password for {name} (one line; at least 12 characters):");
                    let mut line = String::new();
                    std::io::stdin()
                        .read_line(&mut line)
                        .map_err(|e| format!("reading the password: {e}"))?;
                    line.trim_end_matches(['\r', '\n']).to_string()
                }
            };
            records::roles::add_login(&url, kind, &name, &password).map_err(|e| e.to_string())?;
            println!(
                "login {name} ready as {}: its address is {}",
                match kind {
                    records::roles::Login::Station => "a station (adds only its own sessions)",
                    records::roles::Login::Instructor => "an instructor",
                },
                records::pg::with_login(&url, &name, "PASSWORD")
            );
        }
        RecordsCommand::Course(command) => run_course(command, records, dirs)?,
        RecordsCommand::Status => {
            let (mut config, _) = crate::config::load(&dirs.config_file());
            if let Some(url) = records {
                if !records::db::Records::is_server_address(url) {
                    return Err(format!(
                        "--records takes a lab's server (postgres://…) here; this station's own file is {}",
                        crate::records::database_path(dirs).display()
                    ));
                }
                config.records_server = Some(url.to_string());
            }
            let Some(url) = config.records_address() else {
                println!("no records server set: this station keeps its records alone");
                return Ok(());
            };
            let local = records::db::Records::open(&crate::records::database_path(dirs))
                .map_err(|e| e.to_string())?;
            let waiting = records::sync::backlog(&local, &records::pg::redact(&url))
                .map_err(|e| e.to_string())?;
            match records::db::Records::open_url(&url) {
                Ok(server) => println!(
                    "records server {} reached as station {:?}, {}: {} trials there from every station; {waiting} of this station's trials not yet sent",
                    server.place(),
                    config.station_name(),
                    server.security().unwrap_or_default(),
                    server.trial_count().map_err(|e| e.to_string())?
                ),
                Err(e) => println!("{e}\n{waiting} of this station's trials wait on this station"),
            }
        }
    }
    Ok(())
}
