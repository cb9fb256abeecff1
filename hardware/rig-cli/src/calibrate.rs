//! `rig calibrate`: the calibration workbench on the command line, over `identify`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use identify::{self, Comparison, Split, json};
use twin::actuator::{ActuatorModel, EffectKind};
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
    /// Write an HTML report with plots to DIR.
    Report {
        #[command(flatten)]
        common: Common,
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Args)]
pub struct Common {
    /// Measurement CSV (rig-model.md §4).
    #[arg(long)]
    data: PathBuf,
    /// Model TOML (§5); the nominal model when absent.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Print one JSON object on stdout and nothing else there.
    #[arg(long)]
    json: bool,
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
    if !kind.applies_to(joint) {
        return Err(format!("{kind} does not apply to {joint}"));
    }
    Ok((kind, joint))
}

fn load(common: &Common) -> Result<(Measurement, ActuatorModel, Split)> {
    let m = Measurement::load(&common.data)?;
    if m.len() < 20 {
        bail!(
            "{}: {} samples are too few to estimate and validate",
            common.data.display(),
            m.len()
        );
    }
    let model = match &common.model {
        Some(p) => load_model(p)?,
        None => ActuatorModel::nominal(),
    };
    let split = Split::default_for(m.len());
    Ok((m, model, split))
}

fn print_comparison(title: &str, c: &Comparison) {
    println!("{title}");
    println!("  {:<10} {:>14} {:>8}", "joint", "RMSE", "fit %");
    for j in Joint::ALL {
        let (scale, unit) = j.display_unit();
        println!(
            "  {:<10} {:>10.4} {:<3} {:>8.1}",
            j.name(),
            c.rmse[j.index()] * scale,
            unit,
            c.fit_percent[j.index()]
        );
    }
    println!("  tool tip   {:>10.3} mm", c.tip_rmse_mm);
}

pub fn run(cmd: Calibrate) -> Result<()> {
    match cmd {
        Calibrate::Compare(common) => {
            let (m, model, split) = load(&common)?;
            let c = identify::compare(&model, &m, &split);
            if common.json {
                println!("{}", json::comparison(&c));
            } else {
                print_comparison("validation errors (last 30 % of the file, free run):", &c);
            }
        }
        Calibrate::Diagnose(common) => {
            let (m, model, split) = load(&common)?;
            let d = identify::diagnose(&model, &m, &split);
            if common.json {
                println!("{}", json::diagnosis(&d));
            } else {
                print_comparison("baseline (the model refitted as it is):", &d.baseline);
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
                match d.candidates.iter().find(|c| c.significant) {
                    Some(c) => println!(
                        "next: rig calibrate fit --data {} --add {}:{} --out NEW.toml",
                        common.data.display(),
                        c.effect,
                        c.joint
                    ),
                    None => println!(
                        "no significant missing effect: the model explains this measurement"
                    ),
                }
            }
        }
        Calibrate::Fit { common, add, out } => {
            let (m, model, split) = load(&common)?;
            let result = identify::fit(&model, &m, &split, &add).map_err(anyhow::Error::msg)?;
            if let Some(out) = &out {
                save_model(&result.model, out)?;
                append_history(out, &common.data, &add, &result.after)?;
            }
            if common.json {
                println!("{}", json::fit_result(&result));
            } else {
                print_comparison("before:", &result.before);
                print_comparison("after:", &result.after);
                println!("fitted parameters (± standard error):");
                for j in Joint::ALL {
                    let parts: Vec<String> = result.parameters[j.index()]
                        .iter()
                        .map(|p| format!("{} = {:.5} ± {:.1e}", p.name, p.value, p.std_error))
                        .collect();
                    println!("  {:<10} {}", j.name(), parts.join(", "));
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
            let commands = identify::standard_excitation(seconds, period);
            let positions = twin::actuator::simulate(
                &ActuatorModel::nominal(),
                twin::board::HOME,
                &commands,
                period,
                None,
            );
            let m = Measurement::new(period, commands, positions);
            m.save(&out)?;
            eprintln!(
                "rig: wrote {} samples ({seconds} s) to {}",
                m.len(),
                out.display()
            );
        }
        Calibrate::Report { common, out } => {
            let (m, model, split) = load(&common)?;
            crate::report::write(
                &out,
                &common.data,
                common.model.as_deref(),
                &m,
                &model,
                &split,
            )?;
            eprintln!(
                "rig: report written to {}",
                out.join("index.html").display()
            );
        }
    }
    Ok(())
}

/// The model revisions written into one directory, oldest first.
pub fn history_path(model_file: &Path) -> PathBuf {
    model_file
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .join("calibration-history.jsonl")
}

fn append_history(
    model_file: &Path,
    data: &Path,
    added: &[(EffectKind, Joint)],
    after: &Comparison,
) -> Result<()> {
    use std::io::Write;
    let path = history_path(model_file);
    let revision = std::fs::read_to_string(&path)
        .map(|t| t.lines().filter(|l| !l.trim().is_empty()).count())
        .unwrap_or(0)
        + 1;
    let record = serde_json::json!({
        "revision": revision,
        "model": model_file.display().to_string(),
        "data": data.display().to_string(),
        "added": added.iter().map(|(e, j)| format!("{e}:{j}")).collect::<Vec<_>>(),
        "validation": json::comparison(after),
    });
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .with_context(|| format!("opening {}", path.display()))?;
    writeln!(f, "{record}").with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
