//! `train segmenter` and `train segmenter-eval` as scripts use them.

mod common;

use std::path::PathBuf;

use common::{json, train};

fn shipped_model() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets/models/segmenter.onnx")
}

#[test]
fn the_shipped_segmenter_meets_its_goals_on_fresh_held_out_frames() {
    let model = shipped_model();
    let out = train(&[
        "segmenter-eval",
        "--model",
        model.to_str().unwrap(),
        "--images",
        "60",
        "--seed",
        "7",
        "--json",
    ]);
    let v = json(&out);
    let iou = |c: &str| {
        v["iou"][c]
            .as_f64()
            .unwrap_or_else(|| panic!("iou.{c} in {v}"))
    };
    assert!(iou("tool") >= 0.90, "tool IoU {}", iou("tool"));
    assert!(iou("target") >= 0.90, "target IoU {}", iou("target"));
    let tip = v["tip_error_mm"].as_f64().expect("tip_error_mm");
    assert!(tip <= 2.0, "tip error {tip:.2} mm");
    assert!(
        v["tip_found"].as_u64().unwrap() * 10 >= v["tip_visible"].as_u64().unwrap() * 9,
        "{v}"
    );
    assert!(v["fps"].as_f64().unwrap() > 0.0);
}

#[test]
fn a_short_training_run_writes_a_model_that_agrees_with_burn_and_a_report() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("seg.onnx");
    let report = dir.path().join("report");
    let out = train(&[
        "segmenter",
        "--out",
        model.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
        "--frames",
        "12",
        "--steps",
        "6",
        "--eval-images",
        "3",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(model.with_extension("json")).unwrap())
            .unwrap();
    let diff = manifest["onnx_vs_burn_max_abs_diff"].as_f64().unwrap();
    assert!(diff < 1e-4, "ONNX vs burn {diff}");
    assert_eq!(
        manifest["bytes"].as_u64().unwrap(),
        std::fs::metadata(&model).unwrap().len()
    );
    assert_eq!(manifest["losses"].as_array().unwrap().len(), 6);
    for f in ["README.md", "samples.png", "loss.png", "evaluation.json"] {
        assert!(report.join(f).is_file(), "{f} missing");
    }
    let v = json(&train(&[
        "segmenter-eval",
        "--model",
        model.to_str().unwrap(),
        "--images",
        "2",
        "--seed",
        "3",
        "--json",
    ]));
    for class in ["tool", "target"] {
        let iou = v["iou"][class].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&iou));
    }
    assert!(v.get("tip_error_mm").is_some() && v["fps"].as_f64().unwrap() > 0.0);
}

#[test]
fn bad_model_files_and_a_missing_runtime_give_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(shipped_model()).unwrap();
    let truncated = dir.path().join("truncated.onnx");
    std::fs::write(&truncated, &bytes[..bytes.len() / 3]).unwrap();
    let out = train(&[
        "segmenter-eval",
        "--model",
        truncated.to_str().unwrap(),
        "--images",
        "1",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("truncated.onnx") && err.contains("not a valid ONNX model"),
        "{err}"
    );

    let missing = dir.path().join("nowhere/libonnxruntime.so");
    let out = train(&[
        "segmenter-eval",
        "--model",
        shipped_model().to_str().unwrap(),
        "--images",
        "1",
        "--ort-lib",
        missing.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("nowhere/libonnxruntime.so") && err.contains("packaging/setup.sh"),
        "{err}"
    );
}
