//! `rig calibrate`: the calibration workbench on the command line, over `identify`.

use std::path::{Path, PathBuf};
use std::str::FromStr;

use anyhow::{Result, bail};
use clap::{Args, Subcommand};
use identify::{self, Additions, Comparison, Data, Split, json};
use report::history;
use twin::actuator::{ActuatorModel, EffectKind};
use twin::custom_term::{CustomTerm, TermSpec, parameter_names, parse_assignment};
use twin::joints::Joint;
use twin::measurement::Measurement;
use twin::model_file::{load_model, save_model};

#[derive(Subcommand)]
pub enum Calibrate {
    /// Free-run the model on the measured commands; errors on the validation part.
    Compare(Common),
    /// Rank the effects the model lacks by how much validation error each removes.
    Diagnose(Common),
    /// Refit the model (base first), adding effects; write the new model and its revision.
    Fit {
        #[command(flatten)]
        common: Common,
        /// An effect to add, e.g. `coulomb:yaw` (repeatable).
        #[arg(long = "add", value_parser = parse_effect_joint)]
        add: Vec<(EffectKind, Joint)>,
        /// A term of your own, `JOINT:NAME=EXPRESSION` over th, w, u, r, t and the other
        /// joints' th_J, w_J, u_J (rig-model.md §3), e.g. `yaw:ripple=-m*sin(24*th+p)` or
        /// `yaw:cable=-k*w_roll`; every other name is a parameter and must be declared, with
        /// a starting value (--param) or held (--hold) (repeatable).
        #[arg(long = "add-term", value_parser = TermSpec::from_str)]
        add_term: Vec<TermSpec>,
        /// An effect of the model to take out before fitting, e.g. `stribeck:pitch`, as a
        /// diagnosis' re-examination offers (repeatable; with --add, replaces it).
        #[arg(long = "remove", value_parser = parse_effect_joint)]
        remove: Vec<(EffectKind, Joint)>,
        /// A custom parameter's starting value, `NAME=VALUE` (repeatable).
        #[arg(long = "param", value_parser = parse_assignment)]
        param: Vec<(String, f64)>,
        /// A custom parameter held at its value instead of fitted (repeatable).
        #[arg(long = "hold")]
        hold: Vec<String>,
        /// Where to write the fitted model; its revision is appended to
        /// calibration-history.jsonl beside it.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Write the standard excitation as a commands file for `rig record` (its q_* columns are
    /// the nominal model's prediction from home).
    Excitation {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        #[arg(long, default_value_t = 0.01)]
        period: f64,
    },
    /// The workbench's loop: diagnose, add the top significant effect, refit, until nothing
    /// significant is left; prints the error after each revision.
    Loop {
        #[command(flatten)]
        common: Common,
        /// At most this many effects are added.
        #[arg(long, default_value_t = 6)]
        max: usize,
        /// Where to write the final model.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Fit the model as it is to each recording alone and compare its parameters: per
    /// parameter, whether the recordings agree, disagree (the rig changed between them, or the
    /// model lacks an effect) or do not determine it.
    Repeat {
        /// Two recordings or more (repeat --data), each fitted on its first 70 %.
        #[arg(long, required = true)]
        data: Vec<PathBuf>,
        /// Model TOML (§5); the nominal model when absent.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Print one JSON object on stdout and nothing else there.
        #[arg(long)]
        json: bool,
    },
    /// Write an HTML report with plots to DIR.
    Report {
        #[command(flatten)]
        common: Common,
        #[arg(long)]
        out: PathBuf,
    },
    /// Resample a log with irregular time stamps onto a uniform grid (linear interpolation of
    /// positions and goals), printing the jitter it removed.
    Import {
        /// The log: CSV with a header, one time column, and u_/p_/q_ columns (§4).
        #[arg(long)]
        data: PathBuf,
        /// The uniform period to resample to, seconds (a multiple of 1 ms).
        #[arg(long)]
        period: f64,
        #[arg(long)]
        out: PathBuf,
        /// The log's time column, seconds.
        #[arg(long, default_value = "t")]
        time_column: String,
    },
}

/// Builds the terms of `--add-term`; every `--param` and `--hold` must name a parameter of
/// one of them.
fn build_terms(
    specs: &[TermSpec],
    params: &[(String, f64)],
    hold: &[String],
) -> Result<Vec<(Joint, CustomTerm)>> {
    let mut used: Vec<String> = Vec::new();
    let mut terms = Vec::new();
    for spec in specs {
        used.extend(parameter_names(&spec.expression).map_err(anyhow::Error::msg)?);
        let term = spec
            .build(params, hold)
            .map_err(|m| anyhow::anyhow!("--add-term {}:{}: {m}", spec.joint, spec.name))?;
        terms.push((spec.joint, term));
    }
    for name in params.iter().map(|(n, _)| n).chain(hold) {
        if !used.contains(name) {
            bail!("--param/--hold `{name}`: no --add-term expression has a parameter of that name");
        }
    }
    Ok(terms)
}

#[derive(Args)]
pub struct Common {
    /// Measurement CSV (rig-model.md §4). Several (repeat --data) fit one model to all of
    /// them, each whole and each from its own start; they then need --validate.
    #[arg(long, required = true)]
    data: Vec<PathBuf>,
    /// Model TOML (§5); the nominal model when absent.
    #[arg(long)]
    model: Option<PathBuf>,
    /// A second recording to validate on: the whole of --data then estimates, and every
    /// error is of a free run of this file.
    #[arg(long)]
    validate: Option<PathBuf>,
    /// Print one JSON object on stdout and nothing else there.
    #[arg(long)]
    json: bool,
}

impl Common {
    /// The recordings, as messages name them.
    fn data_name(&self) -> String {
        let names: Vec<String> = self.data.iter().map(|p| p.display().to_string()).collect();
        names.join(" + ")
    }
}

fn parse_effect_joint(s: &str) -> Result<(EffectKind, Joint), String> {
    let (e, j) = s
        .split_once(':')
        .ok_or_else(|| format!("`{s}`: expected EFFECT:JOINT, e.g. coulomb:yaw"))?;
    let kind = EffectKind::from_name(e).ok_or_else(|| {
        let known: Vec<&str> = EffectKind::ALL.iter().map(|k| k.name()).collect();
        format!("unknown effect `{e}` (known: {})", known.join(", "))
    })?;
    let joint: Joint = j.parse()?;
    Ok((kind, joint))
}

/// The recordings and model of a command.
struct Loaded {
    m: Measurement,
    /// The further --data recordings (with --validate).
    more: Vec<Measurement>,
    validation: Option<Measurement>,
    model: ActuatorModel,
    split: Split,
}

impl Loaded {
    fn data(&self) -> Data<'_> {
        match &self.validation {
            Some(v) if !self.more.is_empty() => {
                let all: Vec<&Measurement> = std::iter::once(&self.m).chain(&self.more).collect();
                Data::several(&all, v)
            }
            Some(v) => Data::two_files(&self.m, v),
            None => Data::one_file(&self.m, &self.split),
        }
    }
}

fn load(common: &Common) -> Result<Loaded> {
    let mut recordings = Vec::new();
    for path in &common.data {
        let m = Measurement::load(path)?;
        if m.len() < 20 {
            bail!(
                "{}: {} samples are too few to estimate and validate",
                path.display(),
                m.len()
            );
        }
        recordings.push(m);
    }
    if recordings.len() > 1 {
        if common.validate.is_none() {
            bail!(
                "{} recordings given with --data: add --validate FILE, a recording none of them is, to judge the one model fitted to them all",
                recordings.len()
            );
        }
        let first = common.data[0].display().to_string();
        for (path, m) in common.data.iter().zip(&recordings).skip(1) {
            let name = path.display().to_string();
            if let Some(why) = Data::refuses_together((&first, &recordings[0]), (&name, m)) {
                bail!("{why}");
            }
        }
    }
    let mut recordings = recordings.into_iter();
    let m = recordings.next().expect("--data is required");
    let more: Vec<Measurement> = recordings.collect();
    let validation = match &common.validate {
        Some(path) => {
            let v = Measurement::load(path)?;
            if v.len() < 20 {
                bail!(
                    "{}: {} samples are too few to validate on",
                    path.display(),
                    v.len()
                );
            }
            if !m.joints().any(|j| v.has(j)) {
                bail!(
                    "{} and {} have no joint in common",
                    common.data_name(),
                    path.display()
                );
            }
            Some(v)
        }
        None => None,
    };
    let model = match &common.model {
        Some(p) => load_model(p)?,
        None => ActuatorModel::nominal(),
    };
    let split = Split::default_for(m.len());
    Ok(Loaded {
        m,
        more,
        validation,
        model,
        split,
    })
}

fn validation_title(common: &Common) -> String {
    match &common.validate {
        Some(v) => format!("validation errors (free run of {}):", v.display()),
        None => "validation errors (last 30 % of the file, free run):".to_string(),
    }
}

fn print_comparison(title: &str, c: &Comparison) {
    println!("{title}");
    let motor = c.motor_rmse.iter().any(Option::is_some);
    if motor {
        println!(
            "  {:<10} {:>14} {:>8} {:>18}",
            "joint", "RMSE", "fit %", "motor side RMSE"
        );
    } else {
        println!("  {:<10} {:>14} {:>8}", "joint", "RMSE", "fit %");
    }
    for j in c.joints() {
        let (scale, unit) = j.display_unit();
        let motor_side = match c.motor_rmse[j.index()] {
            Some(e) => format!(" {:>14.4} {unit:<3}", e * scale),
            None if motor => format!(" {:>18}", "-"),
            None => String::new(),
        };
        println!(
            "  {:<10} {:>10.4} {:<3} {:>8.1}{motor_side}",
            j.name(),
            c.rmse[j.index()] * scale,
            unit,
            c.fit_percent[j.index()]
        );
    }
    for j in Joint::ALL.into_iter().filter(|j| c.idle[j.index()]) {
        println!(
            "  {:<10} {:>14} {:>8}   never moves in the recording: left out of the fits and verdicts",
            j.name(),
            "idle",
            "-"
        );
    }
    match c.tip_rmse_mm {
        Some(tip) => println!("  tool tip   {tip:>10.3} mm"),
        None => println!("  (no tool-tip error: the recording lacks a joint that moves the tip)"),
    }
}

pub fn run(cmd: Calibrate) -> Result<()> {
    match cmd {
        Calibrate::Compare(common) => {
            let loaded = load(&common)?;
            let c = identify::compare_data(&loaded.model, &loaded.data());
            if common.json {
                println!("{}", json::comparison(&c));
            } else {
                print_comparison(&validation_title(&common), &c);
            }
        }
        Calibrate::Diagnose(common) => {
            let loaded = load(&common)?;
            let d = identify::diagnose_data(&loaded.model, &loaded.data());
            if let Some(why) = d.baseline.nothing_to_judge() {
                bail!("{}: {why}", common.data_name());
            }
            if common.json {
                println!("{}", json::diagnosis(&d));
            } else {
                print_comparison(
                    &format!(
                        "baseline (the model refitted as it is), {}",
                        validation_title(&common)
                    ),
                    &d.baseline,
                );
                println!("verdict per joint (the model as given):");
                for v in &d.verdicts {
                    println!("  {}", v.text);
                }
                if !d.reexamined.is_empty() {
                    println!("the effects the model has, tested again:");
                    for r in &d.reexamined {
                        println!("  {} {}", if r.offered { "!" } else { " " }, r.text);
                    }
                    for r in d.reexamined.iter().filter(|r| r.offered) {
                        let with = r
                            .replacement
                            .map(|k| format!(" --add {k}:{}", r.joint))
                            .unwrap_or_default();
                        println!(
                            "  offered: rig calibrate fit --data {}{}{} --remove {}:{}{with} --out NEW.toml",
                            common.data_name(),
                            common
                                .validate
                                .as_ref()
                                .map(|v| format!(" --validate {}", v.display()))
                                .unwrap_or_default(),
                            common
                                .model
                                .as_ref()
                                .map(|m| format!(" --model {}", m.display()))
                                .unwrap_or_default(),
                            r.effect,
                            r.joint
                        );
                    }
                }
                println!("missing effects, best first:");
                for c in d.candidates.iter().take(10) {
                    println!(
                        "  {} {:<13} {:<10} {:>5.1} %  {}",
                        if c.significant { "*" } else { " " },
                        c.effect.name(),
                        c.joint.name(),
                        100.0 * c.improvement,
                        c.evidence
                    );
                }
                let validate = common
                    .validate
                    .as_ref()
                    .map(|v| format!(" --validate {}", v.display()))
                    .unwrap_or_default();
                let model = common
                    .model
                    .as_ref()
                    .map(|m| format!(" --model {}", m.display()))
                    .unwrap_or_default();
                if !d.suggestions.is_empty() {
                    println!(
                        "terms of your own that would take error out of an unexplained joint, best first:"
                    );
                    for s in &d.suggestions {
                        println!(
                            "  {} {:.0} %: {}\n    {}",
                            s.joint,
                            100.0 * s.improvement,
                            s.text,
                            s.command(&format!("{}{validate}{model}", common.data_name()))
                        );
                    }
                }
                match d.candidates.iter().find(|c| c.significant) {
                    Some(c) => {
                        // Replaced effects go out and their simpler forms in, in one fit.
                        let swaps: String = c
                            .replaced
                            .iter()
                            .map(|(old, simpler)| {
                                format!(" --remove {old}:{j} --add {simpler}:{j}", j = c.joint)
                            })
                            .collect();
                        println!(
                            "next: rig calibrate fit --data {}{validate}{model}{swaps} --add {}:{} --out NEW.toml",
                            common.data_name(),
                            c.effect,
                            c.joint
                        )
                    }
                    None if d
                        .verdicts
                        .iter()
                        .all(|v| v.state == identify::VerdictState::Explained) =>
                    {
                        println!(
                            "nothing is missing: every joint's error is at its noise floor and what is left is white"
                        )
                    }
                    None => println!(
                        "no effect of the catalogue is significant, and not every joint is explained (above): look at the residual diagnostics (rig calibrate report) and try a term of your own with --add-term"
                    ),
                }
            }
        }
        Calibrate::Fit {
            common,
            add,
            add_term,
            remove,
            param,
            hold,
            out,
        } => {
            let terms = build_terms(&add_term, &param, &hold)?;
            let loaded = load(&common)?;
            let additions = Additions {
                effects: add.clone(),
                terms: terms.clone(),
                removals: remove.clone(),
            };
            let result = identify::fit_data(&loaded.model, &loaded.data(), &additions)
                .map_err(anyhow::Error::msg)?;
            if let Some(out) = &out {
                // A damaged history is refused before the model is written, so the two agree.
                let history = history::path_beside(out);
                if history.exists() {
                    history::read(&history)?;
                }
                save_model(&result.model, out)?;
                let added: Vec<String> = add
                    .iter()
                    .map(|(e, j)| format!("{e}:{j}"))
                    .chain(
                        terms
                            .iter()
                            .map(|(j, t)| format!("{j}:{}={}", t.name, t.expression())),
                    )
                    .collect();
                let removed: Vec<String> = remove.iter().map(|(e, j)| format!("{e}:{j}")).collect();
                let data_name = common.data_name();
                history::append(&history::NewRevision {
                    model: out,
                    data: Path::new(&data_name),
                    validated_on: common.validate.as_deref(),
                    added: &added,
                    removed: &removed,
                    after: &result.after,
                })?;
            }
            if common.json {
                println!("{}", json::fit_result(&result));
            } else {
                print_comparison("before:", &result.before);
                print_comparison("after:", &result.after);
                for k in &result.kept_start {
                    println!("kept the start: {k}");
                }
                println!("fitted parameters (± standard error):");
                for j in result
                    .after
                    .joints()
                    .filter(|j| !result.kept_start.iter().any(|k| k.joint == *j))
                {
                    let parts: Vec<String> = result.parameters[j.index()]
                        .iter()
                        .map(ToString::to_string)
                        .collect();
                    println!("  {:<10} {}", j.name(), parts.join(", "));
                }
                if result
                    .parameters
                    .iter()
                    .flatten()
                    .any(|p| !p.is_determined())
                {
                    println!("  {}", identify::NOT_DETERMINED_NOTE);
                }
                if let Some(out) = &out {
                    println!("wrote {}", out.display());
                }
            }
        }
        Calibrate::Excitation {
            out,
            seconds,
            period,
        } => {
            twin::actuator::period_steps(period).map_err(anyhow::Error::msg)?;
            if !(seconds > 0.0 && seconds <= 3600.0) {
                bail!("--seconds must be in (0, 3600]");
            }
            let m = Measurement::simulated(
                &ActuatorModel::nominal(),
                twin::board::HOME,
                identify::standard_excitation(seconds, period),
                period,
                None,
            );
            m.save(&out)?;
            eprintln!(
                "rig: wrote {} samples ({seconds} s) to {}",
                m.len(),
                out.display()
            );
        }
        Calibrate::Loop { common, max, out } => {
            let loaded = load(&common)?;
            let data = loaded.data();
            if let Some(why) = data.nothing_to_judge() {
                bail!("{}: {why}", common.data_name());
            }
            let joints: Vec<Joint> = data.joints().collect();
            let errors = |s: &identify::LoopStep| {
                let errors: Vec<String> = joints
                    .iter()
                    .map(|j| {
                        let (scale, unit) = j.display_unit();
                        format!("{j} {:.4} {unit}", s.comparison.rmse[j.index()] * scale)
                    })
                    .collect();
                errors.join(", ")
            };
            let line = |s: &identify::LoopStep| {
                let with: Vec<String> = s
                    .companions
                    .iter()
                    .map(|c| c.name().to_string())
                    .chain(
                        s.replaced
                            .iter()
                            .map(|(old, simpler)| format!("{simpler} for {old}")),
                    )
                    .collect();
                let what = match (s.added, s.removed) {
                    (Some((e, j)), Some((r, _))) => format!("{r} -> {e} on {j}"),
                    (None, Some((r, j))) => format!("- {r} on {j}"),
                    (Some((e, j)), None) if with.is_empty() => format!("+ {e} on {j}"),
                    (Some((e, j)), None) => format!("+ {e} with {} on {j}", with.join(", ")),
                    (None, None) => "refitted as given".to_string(),
                };
                format!("{what:<28} {}", errors(s))
            };
            let mut retries: Vec<serde_json::Value> = Vec::new();
            let steps = identify::workbench_loop(&loaded.model, &data, max, |event| {
                use identify::LoopEvent;
                match event {
                    LoopEvent::Step(s) if !common.json => println!("{}", line(s)),
                    LoopEvent::Step(_) => {}
                    LoopEvent::Refitted(s) if !common.json => {
                        println!("{:<28} {}", "  the diagnosis' refit:", errors(s))
                    }
                    LoopEvent::Refitted(_) => {}
                    LoopEvent::Retry {
                        joint,
                        without,
                        rmse,
                    } if !common.json => {
                        let (scale, unit) = joint.display_unit();
                        println!(
                            "{joint} is left unexplained at {:.4} {unit}; again from the start without {without} on {joint}:",
                            rmse * scale
                        );
                    }
                    LoopEvent::Retry { .. } => {}
                    LoopEvent::RetryEnded {
                        joint,
                        without,
                        best_so_far,
                        rmse_first,
                        rmse_retry,
                    } => {
                        retries.push(serde_json::json!({
                            "joint": joint.name(),
                            "without": without.name(),
                            "best_so_far": best_so_far,
                            "rmse_first": rmse_first,
                            "rmse_retry": rmse_retry,
                        }));
                        if !common.json {
                            let (scale, unit) = joint.display_unit();
                            let verdict = if best_so_far {
                                "ends better: the loop takes this path unless a later retry ends better still"
                            } else {
                                "does not end better: the loop keeps the path it had"
                            };
                            println!(
                                "without {without}: {joint} {:.4} {unit} against {:.4} {unit}; {verdict}",
                                rmse_retry * scale,
                                rmse_first * scale,
                            );
                        }
                    }
                }
            });
            let last = steps.last().expect("a first step");
            if !common.json {
                if !retries.is_empty() {
                    println!("the path kept:");
                    for s in &steps {
                        println!("  {}", line(s));
                    }
                }
                if last.verdicts.is_empty() {
                    println!(
                        "stopped after {max} additions (--max); diagnose the last model for its verdict"
                    );
                } else {
                    println!("ends on:");
                    for v in &last.verdicts {
                        println!("  {}", v.text);
                    }
                }
            }
            if let Some(out) = &out {
                save_model(&last.model, out)?;
            }
            if common.json {
                let steps: Vec<serde_json::Value> = steps
                    .iter()
                    .map(|s| {
                        serde_json::json!({
                            "added": s.added.map(|(e, j)| format!("{e}:{j}")),
                            "removed": s.removed.map(|(e, j)| format!("{e}:{j}")),
                            "with": s.companions.iter().map(|c| c.name()).collect::<Vec<_>>(),
                            "replaced": s.replaced.iter().map(|(old, simpler)| serde_json::json!({"effect": old.name(), "by": simpler.name()})).collect::<Vec<_>>(),
                            "validation": json::comparison(&s.comparison),
                            "verdict": json::verdicts(&s.verdicts),
                        })
                    })
                    .collect();
                println!(
                    "{}",
                    serde_json::json!({"steps": steps, "retries": retries, "model": json::model(&last.model)})
                );
            }
        }
        Calibrate::Import {
            data,
            period,
            out,
            time_column,
        } => {
            let text = twin::error::read_text(&data)?;
            let (m, jitter) = twin::import::import_log(&text, &data, period, &time_column)?;
            m.save(&out)?;
            let joints: Vec<&str> = m.joints().map(|j| j.name()).collect();
            eprintln!(
                "rig: {jitter}; wrote {} ({} of {} at {} ms)",
                out.display(),
                m.len(),
                joints.join(", "),
                period * 1000.0
            );
        }
        Calibrate::Repeat { data, model, json } => repeat(&data, model.as_deref(), json)?,
        Calibrate::Report { common, out } => {
            let loaded = load(&common)?;
            // (With several recordings the page names them all, and looks for a history
            // beside the first.)
            let data: Vec<&Path> = common.data.iter().map(PathBuf::as_path).collect();
            let sources = report::Sources {
                data: &data,
                validate: common.validate.as_deref(),
                model: common.model.as_deref(),
            };
            report::write(&out, &sources, &loaded.data(), &loaded.model)?;
            eprintln!(
                "rig: report written to {}",
                out.join("index.html").display()
            );
        }
    }
    Ok(())
}

fn repeat(paths: &[PathBuf], model: Option<&Path>, as_json: bool) -> Result<()> {
    let mut recordings = Vec::new();
    for path in paths {
        let m = Measurement::load(path)?;
        if m.len() < 20 {
            bail!("{}: {} samples are too few to fit", path.display(), m.len());
        }
        recordings.push(m);
    }
    let model = match model {
        Some(p) => load_model(p)?,
        None => ActuatorModel::nominal(),
    };
    let refs: Vec<&Measurement> = recordings.iter().collect();
    let r = identify::repeatability(&model, &refs).map_err(anyhow::Error::msg)?;
    if as_json {
        println!("{}", json::repeatability(&r, paths));
        return Ok(());
    }
    println!("recordings:");
    for (i, p) in paths.iter().enumerate() {
        println!("  #{} {}", i + 1, p.display());
    }
    println!("each fitted alone on its first 70 %; per parameter:");
    for p in &r.parameters {
        let values: Vec<String> = p
            .fits
            .iter()
            .map(|f| match f {
                Some(f) if f.is_determined() => format!("{:.5} ± {:.1e}", f.value, f.std_error),
                Some(f) => format!("{:.5} (no error)", f.value),
                None => "-".to_string(),
            })
            .collect();
        println!(
            "  {:<10} {:<22} {:<13} {}",
            p.joint.name(),
            p.name,
            p.agreement.name(),
            values.join("   ")
        );
    }
    for p in r
        .parameters
        .iter()
        .filter(|p| p.agreement == identify::Agreement::Agree && p.text.contains("pins it only"))
    {
        println!("{}", p.text);
    }
    let disagreeing: Vec<&identify::ParameterAcross> = r.disagreeing().collect();
    if disagreeing.is_empty() {
        println!(
            "no parameter disagrees (the limits: {} standard errors and {:.0} % of its size)",
            identify::DISAGREE_SIGMAS,
            100.0 * identify::REPEAT_TOLERANCE
        );
    } else {
        for p in disagreeing {
            println!("{}", p.text);
        }
    }
    let open = r
        .parameters
        .iter()
        .filter(|p| p.agreement == identify::Agreement::Undetermined)
        .count();
    if open > 0 {
        println!("{open} parameter(s) undetermined: some recording does not tell them");
    }
    Ok(())
}
