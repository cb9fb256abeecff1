//! `rig`: the rig's command line. Thin: every piece of work is in the `hardware` library.

mod calibrate;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use link::device::{DeviceConfig, DeviceCore};
use link::protocol::{Mode, ReplayAction, ReplayEventKind};
use link::rig::{Rig, RigEvent, SerialRig};
use twin::actuator::{ActuatorModel, Effect, EffectKind, Twin};
use twin::joints::{Joint, JointVector};
use twin::measurement::u_column;
use twin::session::SessionRecording;
use twin::trajectory::Trajectory;
use twin::true_model::{default_noise, default_true_model};

#[derive(Parser)]
#[command(
    name = "rig",
    version,
    about = "The laparoscopy rig: simulated device, recording, replay, export, benchmarks"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Serve the simulated rig on a pseudo-terminal. Prints its path (/dev/pts/N) first.
    SimDevice {
        /// The simulated rig's true dynamics (default: the built-in model with hidden effects,
        /// the same as assets/models/sim-rig-true.toml).
        #[arg(long)]
        model: Option<PathBuf>,
        /// Scale of the encoder noise (0 turns it off).
        #[arg(long, default_value_t = 1.0)]
        noise_scale: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Stream the u_* columns of a measurement-format file and write what the rig measured.
    Record {
        #[arg(long)]
        port: String,
        #[arg(long)]
        commands: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// Upload a trajectory (t, q_* columns) and replay it; Ctrl-C stops the rig.
    Replay {
        #[arg(long)]
        port: String,
        trajectory: PathBuf,
        /// Joints left to the hand during the replay, e.g. `--free roll`.
        #[arg(long, value_delimiter = ',')]
        free: Vec<Joint>,
        /// Write what the joints did during playback (t, q_* at 10 ms). With `--free roll`
        /// this is the live trajectory correction: the expert's handle motion, which
        /// `train correct` puts into the replayed trajectory.
        #[arg(long)]
        record: Option<PathBuf>,
    },
    /// Convert a session recording to a measurement CSV.
    Export {
        session: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// List the serial ports present.
    Ports,
    /// List the USB cameras (index and name).
    Cameras,
    /// Render the synthetic board camera's view (and its labels) at some joints, to check a
    /// camera calibration against the real camera's image.
    CameraFrame {
        /// PNG of the frame.
        #[arg(long)]
        out: PathBuf,
        /// PNG of the labels (shaft blue, tip yellow, targets red).
        #[arg(long)]
        labels: Option<PathBuf>,
        /// pitch,yaw,insertion,roll in rad and m (default: home).
        #[arg(long, value_delimiter = ',')]
        joints: Vec<f64>,
        /// Camera calibration TOML (default: the station's board camera).
        #[arg(long)]
        calibration: Option<PathBuf>,
    },
    /// Write the default board-camera calibration as TOML (a template to edit).
    CameraCalibration {
        #[arg(long)]
        out: PathBuf,
    },
    /// The calibration workbench: compare the twin with a measurement, find and fit what is missing.
    #[command(subcommand)]
    Calibrate(calibrate::Calibrate),
    /// Benchmarks (not tests): the twin's speed and the decoder's robustness.
    #[command(subcommand)]
    Bench(Bench),
}

#[derive(Subcommand)]
enum Bench {
    /// Simulated 50 ms environment steps per second, four joints, every effect on, one core.
    Twin {
        #[arg(long, default_value_t = 2_000_000)]
        steps: usize,
        /// Also one custom term on every joint (an expression, compiled once).
        #[arg(long)]
        custom: bool,
        /// Only these effects (comma-separated catalogue names), on every joint; all when absent.
        #[arg(long, value_delimiter = ',', conflicts_with = "model")]
        effects: Vec<String>,
        /// This model file instead (rig-model.md §5), e.g. the one a training run uses.
        #[arg(long)]
        model: Option<PathBuf>,
    },
    /// `calibrate diagnose` on a synthetic measurement with a hidden effect (default 60 s at 100 Hz).
    Diagnose {
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
    },
    /// The workbench's lesson over random truths recorded through the twin with noise: the
    /// confusion table (truth against lesson) and the shares of right lessons, false
    /// explained, blocked candidates and panics. Ctrl-C stops after the case under way and
    /// reports the cases done.
    Recovery {
        #[arg(long, default_value_t = 300)]
        cases: u64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Every case's outcome as one JSON object, after the table (on stdout).
        #[arg(long)]
        json: bool,
        /// One line per case as it ends (truth, lesson, right or not), on stderr.
        #[arg(long)]
        verbose: bool,
        /// Cases run at once, one thread each (the result is the same for any number).
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Only the case of this number, as `--verbose` prints it (repeatable): to look at
        /// one case again; --cases and --seed are then not used.
        #[arg(long = "case")]
        only: Vec<u64>,
        /// Writes each case's recording (`case-N.csv`) and its truth (`case-N.truth.toml`)
        /// into this directory, to run `rig calibrate` on them by hand.
        #[arg(long, value_name = "DIR")]
        save: Option<PathBuf>,
        /// The most effects the loop may add per case.
        #[arg(long, default_value_t = identify::recovery::RECOVERY_MAX_ADDITIONS)]
        max_additions: usize,
        /// Only print the cases drawn, one per line (number, class, and what is hidden and
        /// how it is recorded, separated by tabs), without running the loop: to pick cases
        /// for --case.
        #[arg(long, conflicts_with_all = ["json", "verbose", "save"])]
        list: bool,
    },
    /// Random and mutated frames through the decoder.
    Decoder {
        #[arg(long, default_value_t = 1_000_000)]
        frames: u64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

fn main() {
    if let Err(e) = run(Cli::parse()) {
        eprintln!("rig: error: {e:#}");
        std::process::exit(1);
    }
}

fn interrupt_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    let _ = ctrlc::set_handler(move || f.store(true, Ordering::SeqCst));
    flag
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::SimDevice {
            model,
            noise_scale,
            seed,
        } => sim_device(model.as_deref(), noise_scale, seed),
        Command::Record {
            port,
            commands,
            out,
        } => record(&port, &commands, &out),
        Command::Replay {
            port,
            trajectory,
            free,
            record,
        } => replay(&port, &trajectory, &free, record.as_deref()),
        Command::Export { session, out } => {
            let rec = SessionRecording::load(&session)?;
            if rec.truncated {
                eprintln!(
                    "rig: note: the last line of {} was cut off and is left out",
                    session.display()
                );
            }
            let m = rec.to_measurement(&session)?;
            m.save(&out)?;
            eprintln!("rig: wrote {} samples to {}", m.len(), out.display());
            Ok(())
        }
        Command::Ports => {
            let ports = link::rig::serial_ports().context("listing serial ports")?;
            if ports.is_empty() {
                eprintln!("rig: no serial ports found");
            }
            for p in ports {
                println!("{p}");
            }
            Ok(())
        }
        Command::Cameras => {
            let cameras = vision::list_devices();
            if cameras.is_empty() {
                eprintln!("rig: no USB cameras found");
            }
            for (i, name) in cameras {
                println!("{i}\t{name}");
            }
            Ok(())
        }
        Command::CameraFrame {
            out,
            labels,
            joints,
            calibration,
        } => camera_frame(&out, labels.as_deref(), &joints, calibration.as_deref()),
        Command::CameraCalibration { out } => {
            let text = vision::CameraCalibration::board_camera().to_toml();
            twin::error::write_text(&out, &text)?;
            eprintln!("rig: wrote {}", out.display());
            Ok(())
        }
        Command::Calibrate(c) => calibrate::run(c),
        Command::Bench(Bench::Twin {
            steps,
            custom,
            effects,
            model,
        }) => {
            let kinds = effects
                .iter()
                .map(|e| {
                    EffectKind::from_name(e).ok_or_else(|| anyhow::anyhow!("unknown effect `{e}`"))
                })
                .collect::<Result<Vec<_>>>()?;
            let (mut m, what) = match &model {
                Some(path) => (
                    twin::model_file::load_model(path)?,
                    format!("the model of {}", path.display()),
                ),
                None => (
                    all_effects_model(&kinds),
                    if kinds.is_empty() {
                        format!("all {} effects", EffectKind::ALL.len())
                    } else {
                        kinds
                            .iter()
                            .map(|k| k.name())
                            .collect::<Vec<_>>()
                            .join(", ")
                    },
                ),
            };
            if custom {
                add_custom_terms(&mut m);
            }
            bench_twin(steps, &m, &what, custom)
        }
        Command::Bench(Bench::Diagnose { seconds }) => bench_diagnose(seconds),
        Command::Bench(Bench::Decoder { frames, seed }) => bench_decoder(frames, seed),
        Command::Bench(Bench::Recovery {
            cases,
            seed,
            json,
            verbose,
            jobs,
            only,
            save,
            max_additions,
            list,
        }) => bench_recovery(
            cases,
            seed,
            &only,
            jobs,
            json,
            verbose,
            save.as_deref(),
            max_additions,
            list,
        ),
    }
}

fn sim_device(model: Option<&Path>, noise_scale: f64, seed: u64) -> Result<()> {
    let model = match model {
        Some(p) => twin::model_file::load_model(p)?,
        None => default_true_model(),
    };
    if !(noise_scale.is_finite() && noise_scale >= 0.0) {
        bail!("--noise-scale must be ≥ 0");
    }
    let mut noise = default_noise(seed);
    noise.std.iter_mut().for_each(|s| *s *= noise_scale);
    let config = DeviceConfig {
        model,
        noise: (noise_scale > 0.0).then_some(noise),
        ..DeviceConfig::default()
    };
    let pty = link::pty::Pty::open().context("opening a pseudo-terminal")?;
    println!("{}", pty.path().display());
    use std::io::Write;
    std::io::stdout().flush()?;
    eprintln!(
        "rig: simulated rig serving on {} (Ctrl-C to stop)",
        pty.path().display()
    );
    // The device's 100 Hz loop asks for the highest priority, as the station's control
    // thread does.
    match link::priority::raise_loop_thread() {
        Ok(got) => eprintln!("rig: device loop at raised priority: {got}"),
        Err(why) => eprintln!("rig: device loop at normal priority: {why}"),
    }
    let stop = interrupt_flag();
    let stats = link::pty::serve(&pty, DeviceCore::new(config), &stop)?;
    eprintln!("rig: stopped; {stats:?}");
    Ok(())
}

fn record(port: &str, commands: &Path, out: &Path) -> Result<()> {
    let required: Vec<String> = Joint::ALL.iter().map(|&j| u_column(j)).collect();
    let required: Vec<&str> = required.iter().map(String::as_str).collect();
    let table = twin::csv::read_table(commands, &required)?;
    let cols: Vec<usize> = required
        .iter()
        .map(|c| table.column_index(c).expect("required"))
        .collect();
    let u: Vec<JointVector> = table
        .rows
        .iter()
        .map(|r| std::array::from_fn(|j| r[cols[j]]))
        .collect();
    let mut rig = SerialRig::open(port)?;
    eprintln!("rig: connected to {} ({})", rig.info().firmware, port);
    let cancel = interrupt_flag();
    let bar = ProgressBar::new(u.len() as u64).with_style(
        ProgressStyle::with_template(
            "recording {bar:40} {pos}/{len} samples, {elapsed} of ~{duration}",
        )
        .expect("template"),
    );
    let result = rig.record(&u, table.period, &cancel, &mut |n| {
        bar.set_position(n as u64)
    });
    bar.finish_and_clear();
    let measurement = match result {
        Ok(m) => m,
        Err(link::rig::RigError::Interrupted) => {
            bail!("interrupted: nothing written, the rig is idle")
        }
        Err(e) => return Err(e.into()),
    };
    measurement.save(out)?;
    eprintln!(
        "rig: wrote {} samples at {} s to {}",
        measurement.len(),
        measurement.period,
        out.display()
    );
    Ok(())
}

fn replay(port: &str, path: &Path, free: &[Joint], record: Option<&Path>) -> Result<()> {
    let trajectory = Trajectory::load(path)?;
    let mut rig = SerialRig::open(port)?;
    rig.clear_faults()?;
    rig.upload_trajectory(&trajectory)?;
    let free_mask = free.iter().fold(0u8, |m, j| m | (1 << j.index()));
    rig.replay(ReplayAction::Start, free_mask)?;
    let cancel = interrupt_flag();
    let bar = ProgressBar::new(trajectory.len() as u64).with_style(
        ProgressStyle::with_template("{msg:12} {bar:40} {pos}/{len} samples").expect("template"),
    );
    bar.set_message("approaching");
    let started = Instant::now();
    let mut playing = false;
    let mut recorded: Vec<(f64, JointVector)> = Vec::new();
    loop {
        if cancel.load(Ordering::SeqCst) {
            rig.replay(ReplayAction::Stop, 0)?;
            bar.abandon_with_message("stopped");
            bail!("interrupted: replay stopped");
        }
        rig.heartbeat()?;
        let state = rig.wait(Duration::from_millis(20))?;
        bar.set_position(state.replay_index as u64);
        if playing {
            recorded.push((state.time_ms as f64 * 1e-3, state.q));
        }
        for event in rig.take_events() {
            match event {
                RigEvent::Replay {
                    event: ReplayEventKind::Playing,
                    ..
                } => {
                    playing = true;
                    bar.set_message("playing");
                }
                RigEvent::Replay {
                    event: ReplayEventKind::Finished,
                    ..
                } => {
                    bar.finish_with_message("finished");
                    eprintln!(
                        "rig: replay of {} samples done in {:.1} s",
                        trajectory.len(),
                        started.elapsed().as_secs_f64()
                    );
                    if let Some(out) = record {
                        let played = Trajectory::from_timed_samples(&recorded, 0.01);
                        if played.len() < 2 {
                            bail!("no telemetry arrived during the replay; nothing to record");
                        }
                        played.save(out)?;
                        eprintln!(
                            "rig: recorded {:.2} s of playback in {}",
                            played.duration(),
                            out.display()
                        );
                    }
                    return Ok(());
                }
                RigEvent::Replay {
                    event: ReplayEventKind::Stopped,
                    ..
                } => bail!("the rig stopped the replay"),
                RigEvent::Fault { code, .. } => bail!("rig fault: {}", code.describe()),
                _ => {}
            }
        }
        if state.mode == Mode::Idle && started.elapsed() > Duration::from_secs(1) {
            bail!("the rig went idle during the replay");
        }
    }
}

/// Every effect of the catalogue (or those in `only`) on every joint.
fn all_effects_model(only: &[EffectKind]) -> ActuatorModel {
    let mut m = ActuatorModel::nominal();
    for j in Joint::ALL {
        for kind in EffectKind::ALL {
            if !only.is_empty() && !only.contains(&kind) {
                continue;
            }
            let effect = match kind {
                EffectKind::Delay => Effect::Delay { d: 0.010 },
                EffectKind::Saturation => Effect::Saturation { v: 0.7 },
                EffectKind::Coulomb => Effect::Coulomb { c: 0.3 },
                EffectKind::Stribeck => Effect::Stribeck { s: 0.2, vs: 0.05 },
                EffectKind::Hysteresis => Effect::Hysteresis { c: 0.3, x0: 0.001 },
                EffectKind::Gravity => Effect::Gravity { g: 0.8, p: 0.05 },
                EffectKind::LoadFriction => Effect::LoadFriction { mu: 0.3 },
                EffectKind::Drag => Effect::Drag { cd: 0.2 },
                EffectKind::Offset => Effect::Offset { o: 0.01 },
                EffectKind::Cogging => Effect::Cogging {
                    m: 0.05,
                    n: 24.0,
                    p: 0.3,
                },
                EffectKind::PositionLoop => Effect::PositionLoop { kp: 2.0 },
                EffectKind::Backlash => Effect::Backlash { b: 0.001 },
                EffectKind::Elastic => Effect::Elastic {
                    f: 20.0,
                    zeta: 0.1,
                    rho: 0.5,
                },
                EffectKind::AccelLimit => Effect::AccelLimit { a: 20.0 },
                EffectKind::Quantization => Effect::Quantization { r: 0.0005 },
            };
            m.joint_mut(j).set_effect(effect);
        }
    }
    m
}

/// One custom term per joint (a cogging ripple written as an expression).
fn add_custom_terms(m: &mut ActuatorModel) {
    for j in Joint::ALL {
        let term = twin::custom_term::CustomTerm::new(
            "ripple",
            "-m * sin(n * th + p) * (1 + e * tanh(w / 0.01))",
            vec![
                twin::custom_term::TermParameter::free("m", 0.05),
                twin::custom_term::TermParameter::free("p", 0.0),
                twin::custom_term::TermParameter::free("e", 0.1),
                twin::custom_term::TermParameter::fixed("n", 36.0),
            ],
        )
        .expect("a valid term");
        m.joint_mut(j).set_custom_term(term);
    }
}

fn bench_twin(steps: usize, model: &ActuatorModel, what: &str, custom: bool) -> Result<()> {
    let mut twin = Twin::new(model, twin::board::HOME);
    // An episode's commands change every step and reverse, so friction and backlash are busy;
    // they are computed beforehand so that only the twin is timed. A fresh twin every 40 steps,
    // as an environment resets each episode.
    let episode: Vec<JointVector> = (0..40)
        .map(|i| {
            let phase = i as f64 * 0.157;
            [
                0.4 * phase.sin(),
                -0.4 * phase.cos(),
                0.02 * phase.sin(),
                1.0 * phase.cos(),
            ]
        })
        .collect();
    let mut checksum = 0.0;
    let start = Instant::now();
    for i in 0..steps {
        twin.advance(&episode[i % 40], 50);
        checksum += twin.measure()[0];
        if i % 40 == 39 {
            twin = Twin::new(model, twin::board::HOME);
        }
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "twin: {steps} env steps of 50 ms (4 joints, {what}{}) in {secs:.3} s = {:.0} steps/s on one core (checksum {checksum:.3})",
        if custom {
            " and one custom term each"
        } else {
            ""
        },
        steps as f64 / secs
    );
    Ok(())
}

fn bench_diagnose(seconds: f64) -> Result<()> {
    use identify::{Split, diagnose};
    // The simulated rig's true model hides five effects; measure it through an excitation
    // like the workbench's standard one.
    let truth = default_true_model();
    let period = 0.01;
    let m = twin::measurement::Measurement::simulated(
        &truth,
        twin::board::HOME,
        identify::standard_excitation(seconds, period),
        period,
        Some(&default_noise(7)),
    );
    let split = Split::default_for(m.len());
    let start = Instant::now();
    let d = diagnose(&ActuatorModel::nominal(), &m, &split);
    let secs = start.elapsed().as_secs_f64();
    // The parts a diagnosis adds on top of its fits, timed again alone.
    let data = identify::Data::one_file(&m, &split);
    let part = Instant::now();
    let forces = identify::force_diagnostics_data(&d.baseline_model, &data);
    let force_secs = part.elapsed().as_secs_f64();
    let part = Instant::now();
    let floors: Vec<f64> = data
        .joints()
        .map(|j| {
            identify::noise_floor(&m.positions.iter().map(|q| q[j.index()]).collect::<Vec<_>>())
        })
        .collect();
    let floor_secs = part.elapsed().as_secs_f64();
    println!(
        "diagnose: {} samples ({seconds} s at 100 Hz), {} candidates of the whole catalogue, verdicts and suggestions, in {secs:.2} s",
        m.len(),
        d.candidates.len()
    );
    println!(
        "  of which (timed alone, one thread): force diagnostics of {} joints {force_secs:.2} s, noise floors of {} joints {floor_secs:.2} s",
        forces.len(),
        floors.len()
    );
    for v in &d.verdicts {
        println!("  {}", v.text);
    }
    for s in &d.suggestions {
        println!(
            "  suggested on {}: {} ({:.0} %)",
            s.joint,
            s.expr,
            100.0 * s.improvement
        );
    }
    for c in d.candidates.iter().filter(|c| c.significant) {
        println!(
            "  significant: {} on {} ({:.0} % of its error)",
            c.effect,
            c.joint,
            100.0 * c.improvement
        );
    }
    Ok(())
}

fn bench_recovery(
    cases: u64,
    seed: u64,
    only: &[u64],
    jobs: usize,
    json: bool,
    verbose: bool,
    save: Option<&Path>,
    max_additions: usize,
    list: bool,
) -> Result<()> {
    use identify::recovery::{Report, draw_case, run_case};
    if let Some(dir) = save {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    // Case i of seed s is the same case whatever the number of cases asked for.
    let case_number = |i: u64| match only.get(i as usize) {
        Some(&n) => n,
        None => seed.wrapping_mul(1_000_003).wrapping_add(i),
    };
    let cases = if only.is_empty() {
        cases
    } else {
        only.len() as u64
    };
    if list {
        for i in 0..cases {
            let case = draw_case(case_number(i));
            println!("{}\t{}\t{}", case.seed, case.class.name(), case.description);
        }
        return Ok(());
    }
    let cancel = interrupt_flag();
    let bar = ProgressBar::new(cases).with_style(
        ProgressStyle::with_template(
            "recovery {bar:40} {pos}/{len} cases, {elapsed} ({eta} left) {msg}",
        )
        .expect("template"),
    );
    let start = Instant::now();
    // Cases on `jobs` threads, each taking the next case number; the report keeps case order.
    let next = std::sync::atomic::AtomicU64::new(0);
    let done = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1) {
            scope.spawn(|| {
                loop {
                    if cancel.load(Ordering::SeqCst) {
                        return;
                    }
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= cases {
                        return;
                    }
                    let case = draw_case(case_number(i));
                    if let Some(dir) = save {
                        let saved = case
                            .measurement
                            .save(&dir.join(format!("case-{}.csv", case.seed)))
                            .and_then(|()| {
                                twin::model_file::save_model(
                                    &case.truth,
                                    &dir.join(format!("case-{}.truth.toml", case.seed)),
                                )
                            });
                        if let Err(e) = saved {
                            bar.suspend(|| eprintln!("rig: case {}: {e}", case.seed));
                        }
                    }
                    let outcome = run_case(&case, max_additions);
                    if verbose {
                        // Printed even where the bar is hidden (stderr not a terminal).
                        bar.suspend(|| {
                            eprintln!(
                                "{} {}: {} -> {} ({:.1}× floor){}{}",
                                match (outcome.right, outcome.look_alike) {
                                    (true, _) => "right",
                                    (false, true) => "ALIKE",
                                    (false, false) => "WRONG",
                                },
                                case.seed,
                                case.description,
                                outcome.lesson,
                                outcome.error_over_floor,
                                match (outcome.retries, outcome.retries_kept) {
                                    (0, _) => String::new(),
                                    (n, k) => format!(" [tried again {n}, kept {k}]"),
                                },
                                outcome
                                    .panic
                                    .as_deref()
                                    .map(|p| format!(" panic: {p}"))
                                    .unwrap_or_default()
                            )
                        });
                    }
                    let mut done = done.lock().expect("the outcomes");
                    done.push((i, outcome));
                    let right = done.iter().filter(|(_, o)| o.right).count();
                    bar.set_message(format!("{right} right"));
                    bar.inc(1);
                }
            });
        }
    });
    if cancel.load(Ordering::SeqCst) {
        bar.suspend(|| eprintln!("interrupted: the report below holds the cases done"));
    }
    let mut done = done.into_inner().expect("the outcomes");
    done.sort_by_key(|(i, _)| *i);
    let report = Report {
        outcomes: done.into_iter().map(|(_, o)| o).collect(),
    };
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    let which = if only.is_empty() {
        format!("seed {seed}")
    } else {
        "the cases asked for".to_string()
    };
    println!(
        "recovery: {} cases, {which}, in {secs:.0} s on {jobs} threads ({:.1} s a case, release build recommended)",
        report.outcomes.len(),
        secs / report.outcomes.len().max(1) as f64
    );
    println!("{report}");
    if json {
        let outcomes: Vec<serde_json::Value> = report
            .outcomes
            .iter()
            .map(|o| {
                serde_json::json!({
                    "seed": o.seed,
                    "class": o.class.name(),
                    "case": o.description,
                    "truth": o.truth,
                    "lesson": o.lesson,
                    "right": o.right,
                    "equivalent": o.equivalent,
                    "look_alike": o.look_alike,
                    "invisible": o.invisible,
                    "extra": o.extra,
                    "false_explained": o.false_explained,
                    "blocked": o.blocked,
                    "panic": o.panic,
                    "error_over_floor": o.error_over_floor,
                    "retries": o.retries,
                    "retries_kept": o.retries_kept,
                })
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({ "seed": seed, "seconds": secs, "outcomes": outcomes })
        );
    }
    Ok(())
}

fn bench_decoder(frames: u64, seed: u64) -> Result<()> {
    let start = Instant::now();
    let (outcome, stats) = link::protocol::fuzz::run(frames, seed);
    let secs = start.elapsed().as_secs_f64();
    println!(
        "decoder: {} frames ({} bytes) in {secs:.2} s = {:.0} frames/s, {:.1} MB/s",
        outcome.frames_sent,
        outcome.bytes,
        outcome.frames_sent as f64 / secs,
        outcome.bytes as f64 / secs / 1e6
    );
    println!(
        "decoder: intact frames decoded {}/{}, corrupt frames accepted {}, rejected blocks {} ({stats:?})",
        outcome.valid_decoded_intact,
        outcome.valid_sent,
        outcome.corrupt_accepted,
        stats.rejected()
    );
    if outcome.corrupt_accepted > 0 || outcome.valid_decoded_intact != outcome.valid_sent {
        bail!("the decoder lost intact frames or accepted corrupt ones");
    }
    Ok(())
}

fn camera_frame(
    out: &Path,
    labels: Option<&Path>,
    joints: &[f64],
    calibration: Option<&Path>,
) -> Result<()> {
    use vision::{CameraCalibration, Randomisation, SyntheticCamera, write_png};
    let calibration = match calibration {
        Some(p) => CameraCalibration::load(p)?,
        None => CameraCalibration::board_camera(),
    };
    let q = match joints {
        [] => twin::board::HOME,
        [p, y, i, r] => [*p, *y, *i, *r],
        _ => anyhow::bail!("--joints takes pitch,yaw,insertion,roll"),
    };
    if !twin::kinematics::in_workspace(&q) {
        anyhow::bail!("--joints {q:?} are outside the workspace");
    }
    let frame = SyntheticCamera::new(calibration.clone(), Randomisation::none(), 1).render(&q);
    write_png(out, calibration.width, calibration.height, &frame.frame.rgb)?;
    if let Some(path) = labels {
        const COLOURS: [[u8; 3]; 4] = [[0, 0, 0], [40, 110, 255], [255, 220, 0], [220, 40, 40]];
        let rgb: Vec<u8> = frame
            .classes
            .iter()
            .flat_map(|&c| COLOURS[c as usize])
            .collect();
        write_png(path, calibration.width, calibration.height, &rgb)?;
    }
    eprintln!("rig: wrote {}", out.display());
    Ok(())
}
