//! `train segmenter | segmenter-eval`: the vision model.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use learning::segmentation::onnx;
use learning::segmentation::train::{self, SegmenterConfig};
use serde_json::json;
use vision::segmentation::{Segmentation, locate_tip, overlay};
use vision::segmenter::Segmenter;
use vision::{CameraCalibration, Randomisation, write_png};

use crate::{bar, interrupt_on_ctrl_c};

#[derive(clap::Subcommand)]
pub enum VisionCommand {
    /// Trains the segmenter on synthetic frames, exports it to ONNX, checks the file against
    /// burn and evaluates it through ONNX Runtime on held-out frames.
    Segmenter {
        /// The ONNX file written (atomically; a manifest `FILE.json` goes beside it).
        #[arg(long, default_value = "assets/models/segmenter.onnx")]
        out: PathBuf,
        /// Where the report (markdown, sample overlays, loss curve) goes.
        #[arg(long, default_value = "docs/results/vision")]
        report: PathBuf,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Training frames and steps (override the config).
        #[arg(long)]
        frames: Option<usize>,
        #[arg(long)]
        steps: Option<usize>,
        /// Settings as JSON (any subset of the fields of `SegmenterConfig`).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Held-out frames for the evaluation.
        #[arg(long, default_value_t = 200)]
        eval_images: usize,
        /// The ONNX Runtime library (default: ORT_DYLIB_PATH, then /usr/local/lib).
        #[arg(long)]
        ort_lib: Option<PathBuf>,
    },
    /// Renders N held-out synthetic frames with seed S, runs the model through ONNX Runtime
    /// and reports mask IoU per class, the tip error (mm) and the inference rate.
    SegmenterEval {
        #[arg(long)]
        model: PathBuf,
        #[arg(long, default_value_t = 100)]
        images: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long)]
        ort_lib: Option<PathBuf>,
        #[arg(long)]
        json: bool,
        /// Also write the report (markdown, sample overlays; the loss curve when the model's
        /// manifest FILE.json is beside it) into this directory.
        #[arg(long)]
        report: Option<PathBuf>,
    },
}

pub fn run(command: VisionCommand) -> Result<()> {
    match command {
        VisionCommand::SegmenterEval {
            model,
            images,
            seed,
            ort_lib,
            json,
            report,
        } => {
            let pb = bar(images as u64, "rendering held-out frames");
            let evaluation =
                train::evaluate(&model, ort_lib.as_deref(), images, seed, &|| pb.inc(1))?;
            pb.finish_and_clear();
            if let Some(dir) = report {
                let manifest_path = model.with_extension("json");
                let manifest = match manifest_path.exists() {
                    true => Some(
                        serde_json::from_str::<serde_json::Value>(&twin::error::read_text(
                            &manifest_path,
                        )?)
                        .map_err(|e| {
                            anyhow::anyhow!(
                                "{}:{}:{}: {e}",
                                manifest_path.display(),
                                e.line(),
                                e.column()
                            )
                        })?,
                    ),
                    false => None,
                };
                write_report(
                    &dir,
                    &model,
                    ort_lib.as_deref(),
                    &evaluation,
                    manifest.as_ref(),
                )?;
            }
            if json {
                println!("{}", serde_json::to_string(&evaluation)?);
            } else {
                print_evaluation(&evaluation);
            }
            Ok(())
        }
        VisionCommand::Segmenter {
            out,
            report,
            seed,
            frames,
            steps,
            config,
            eval_images,
            ort_lib,
        } => {
            let mut config: SegmenterConfig = match config {
                None => SegmenterConfig::default(),
                Some(p) => {
                    let text = twin::error::read_text(&p)?;
                    serde_json::from_str(&text).map_err(|e| {
                        anyhow::anyhow!("{}:{}:{}: {e}", p.display(), e.line(), e.column())
                    })?
                }
            };
            config.frames = frames.unwrap_or(config.frames);
            config.steps = steps.unwrap_or(config.steps);
            if config.frames == 0 || config.steps == 0 || config.batch == 0 {
                bail!("frames, steps and batch must be positive");
            }
            if config.crop_width % 8 != 0
                || config.crop_height % 8 != 0
                || config.crop_width > 320
                || config.crop_height > 240
            {
                bail!("the crop must be a multiple of 8 and at most 320×240");
            }
            // Fail before an hour of training, not after: the runtime must load.
            vision::segmenter::init_runtime(ort_lib.as_deref())?;
            let interrupt = interrupt_on_ctrl_c();
            let started = Instant::now();
            let pb = bar(config.frames as u64, "rendering training frames");
            let data =
                train::render_frames(config.frames, seed, &Randomisation::training(), &|| {
                    pb.inc(1)
                });
            pb.finish_and_clear();
            let render_s = started.elapsed().as_secs_f64();
            let pb = bar(config.steps as u64, "training the segmenter");
            let mut losses = Vec::new();
            let (net, steps_done) =
                train::train_segmenter(&data, &config, seed, &interrupt, &mut |p| {
                    pb.set_position(p.step as u64);
                    pb.set_message(format!("loss {:.3}", p.loss));
                    losses.push(p.loss);
                });
            pb.finish_and_clear();
            if steps_done < config.steps {
                bail!(
                    "interrupted after {steps_done} of {} steps: nothing written",
                    config.steps
                );
            }
            let train_s = started.elapsed().as_secs_f64() - render_s;
            drop(data);
            let metadata = [
                ("classes", "background,shaft,tip,target".to_string()),
                ("seed", seed.to_string()),
                ("config", serde_json::to_string(&config)?),
            ];
            let bytes = onnx::export_segnet(&net, &metadata);
            if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
            }
            twin::error::write_atomically(&out, &bytes)
                .with_context(|| format!("writing {}", out.display()))?;
            // The file against burn, on a held-out frame.
            let probe =
                &train::render_frames(1, seed ^ 0xC0FFEE, &Randomisation::evaluation(), &|| {})[0];
            let max_abs_diff = train::onnx_vs_burn(&net, &out, ort_lib.as_deref(), &probe.frame)?;
            let pb = bar(eval_images as u64, "rendering held-out frames");
            let evaluation =
                train::evaluate(&out, ort_lib.as_deref(), eval_images, 1, &|| pb.inc(1))?;
            pb.finish_and_clear();
            let manifest = json!({
                "model": out.file_name().map(|n| n.to_string_lossy().to_string()),
                "bytes": bytes.len(),
                "fnv1a": learning::checkpoint::fnv1a(&bytes),
                "created_utc": twin::clock::now_rfc3339_utc(),
                "command": command_line(),
                "seed": seed,
                "config": config,
                "render_seconds": render_s,
                "train_seconds": train_s,
                "final_loss": losses.last(),
                "losses": losses,
                "onnx_vs_burn_max_abs_diff": max_abs_diff,
                "evaluation": evaluation,
            });
            let manifest_path = out.with_extension("json");
            twin::error::write_text(&manifest_path, &serde_json::to_string_pretty(&manifest)?)?;
            write_report(
                &report,
                &out,
                ort_lib.as_deref(),
                &evaluation,
                Some(&manifest),
            )?;
            print_evaluation(&evaluation);
            println!("ONNX vs burn: max |Δlogit| = {max_abs_diff:.2e}");
            println!(
                "wrote {} ({} bytes), {} and {}",
                out.display(),
                bytes.len(),
                manifest_path.display(),
                report.display()
            );
            Ok(())
        }
    }
}

fn print_evaluation(e: &train::Evaluation) {
    println!("held-out frames: {} (seed {})", e.images, e.seed);
    for (class, iou) in &e.iou {
        println!("  IoU {class:<7} {iou:.3}");
    }
    println!(
        "  tip error {:.2} mm mean, {:.2} mm p95 ({} of {} frames with the tip visible)",
        e.tip_error_mm, e.tip_error_p95_mm, e.tip_found, e.tip_visible
    );
    println!("  {:.1} frames/s through ONNX Runtime at 320×240", e.fps);
}

/// The command line as a user would type it (`train …`, whatever the binary's path).
fn command_line() -> String {
    std::iter::once("train".to_string())
        .chain(std::env::args().skip(1))
        .collect::<Vec<_>>()
        .join(" ")
}

/// The report: an evaluation table, sample overlays and, when the model has our manifest
/// beside it, its training loss and the ONNX-vs-burn check.
fn write_report(
    dir: &Path,
    model: &Path,
    ort_lib: Option<&Path>,
    e: &train::Evaluation,
    manifest: Option<&serde_json::Value>,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    // Sample overlays: four held-out frames, the image beside the model's masks.
    let calibration = CameraCalibration::board_camera();
    let mut segmenter = Segmenter::open(model, ort_lib, calibration.width, calibration.height)?;
    let samples = train::render_frames(4, 0xA11CE, &Randomisation::evaluation(), &|| {});
    let (w, h) = (calibration.width, calibration.height);
    let mut sheet = vec![0u8; (2 * w) * (4 * h) * 3];
    for (k, s) in samples.iter().enumerate() {
        let seg: Segmentation = segmenter.segment(&s.frame)?;
        let mut shown = overlay(&s.frame.rgb, &seg, 0.55);
        if let Some(tip) = locate_tip(&seg, &s.frame, &calibration)
            && let Some((u, v, _)) = calibration.project(&tip.world)
        {
            mark(&mut shown, w, h, u, v, [255, 0, 255]);
        }
        if let Some((u, v, _)) = calibration.project(&s.tip_world) {
            mark(&mut shown, w, h, u, v, [255, 255, 255]);
        }
        for y in 0..h {
            let row = (k * h + y) * 2 * w * 3;
            sheet[row..row + w * 3].copy_from_slice(&s.frame.rgb[y * w * 3..(y + 1) * w * 3]);
            sheet[row + w * 3..row + 2 * w * 3].copy_from_slice(&shown[y * w * 3..(y + 1) * w * 3]);
        }
    }
    write_png(&dir.join("samples.png"), 2 * w, 4 * h, &sheet)?;
    let losses: Vec<f64> = manifest
        .and_then(|m| m["losses"].as_array())
        .map(|a| a.iter().filter_map(|v| v.as_f64()).collect())
        .unwrap_or_default();
    if !losses.is_empty() {
        crate::figures::plot_loss(&dir.join("loss.png"), &losses)?;
    }
    let mut md = String::new();
    md.push_str("# Segmenter: held-out evaluation\n\n");
    md.push_str(&format!(
        "Model `{}`. Report by `{}` on {}.\n",
        model.display(),
        command_line(),
        twin::clock::now_rfc3339_utc()
    ));
    if let Some(m) = manifest {
        md.push_str(&format!(
            "The model was trained by `{}` on {} ({} frames, {} steps, {:.0} s rendering and {:.0} s training on this machine).\n",
            m["command"].as_str().unwrap_or("?"),
            m["created_utc"].as_str().unwrap_or("?"),
            m["config"]["frames"],
            m["config"]["steps"],
            m["render_seconds"].as_f64().unwrap_or(f64::NAN),
            m["train_seconds"].as_f64().unwrap_or(f64::NAN),
        ));
    }
    md.push('\n');
    md.push_str(&format!(
        "{} held-out synthetic frames (seed {}, evaluation randomisation: appearance as in training, camera 0.5 mm / 0.05° off its calibration), run through ONNX Runtime.\n\n",
        e.images, e.seed
    ));
    md.push_str("| class | IoU | goal |\n|---|---|---|\n");
    for (class, iou) in &e.iou {
        let goal = if class == "tool" || class == "target" {
            "≥ 0.90"
        } else {
            ""
        };
        md.push_str(&format!("| {class} | {iou:.3} | {goal} |\n"));
    }
    md.push_str(&format!(
        "\nTip error (located tip vs forward kinematics): **{:.2} mm** mean, {:.2} mm 95th percentile, over the {} of {} frames with the tip region visible (goal ≤ 2 mm; the paper reports ±2.3 mm).\n\n",
        e.tip_error_mm, e.tip_error_p95_mm, e.tip_found, e.tip_visible
    ));
    md.push_str(&format!(
        "Inference: {:.1} frames/s at 320×240 through ONNX Runtime on this machine (2 intra-op threads; segmentation only, the frames are rendered beforehand).\n\n",
        e.fps
    ));
    if let Some(diff) = manifest.and_then(|m| m["onnx_vs_burn_max_abs_diff"].as_f64()) {
        md.push_str(&format!(
            "ONNX file vs burn on the same held-out frame: max |Δlogit| = {diff:.2e}.\n\n"
        ));
    }
    md.push_str("![samples](samples.png)\n\nLeft: the frame; right: the masks (shaft blue, tip yellow, targets green), the located tip (magenta) and the true tip (white).\n");
    if !losses.is_empty() {
        md.push_str("\n![loss](loss.png)\n");
    }
    twin::error::write_text(&dir.join("README.md"), &md)?;
    twin::error::write_text(
        &dir.join("evaluation.json"),
        &serde_json::to_string_pretty(e)?,
    )?;
    Ok(())
}

fn mark(rgb: &mut [u8], w: usize, h: usize, u: f64, v: f64, colour: [u8; 3]) {
    let (cx, cy) = (u as isize, v as isize);
    for d in -3isize..=3 {
        for (x, y) in [(cx + d, cy), (cx, cy + d)] {
            if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
                let i = 3 * (y as usize * w + x as usize);
                rgb[i..i + 3].copy_from_slice(&colour);
            }
        }
    }
}
