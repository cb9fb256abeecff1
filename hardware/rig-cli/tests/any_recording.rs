//! `rig calibrate` on recordings of every well-formed kind ends in a result or a clear
//! error, never a panic: random files with idle joints, constant joints, columns of exact
//! zeros, a subset of the joints, goal columns, 1 kHz to 50 ms sampling, short and long.

use std::process::Command;

use identify::recovery::Draw;

use twin::actuator::{ActuatorModel, Effect, MeasurementNoise};
use twin::joints::{Joint, N_JOINTS};
use twin::measurement::{Measurement, goal_rates};

const RIG: &str = env!("CARGO_BIN_EXE_rig");

/// How one joint behaves in a drawn recording.
#[derive(Clone, Copy, Debug)]
enum Behaviour {
    /// Driven by velocity commands (a sum of sines).
    Driven,
    /// Driven by goal positions (`p_J`).
    Goals,
    /// Commanded nothing, position of exact zeros.
    Zeros,
    /// Commanded nothing, a constant position with encoder noise.
    Still,
    /// A constant nonzero command: the joint runs one way the whole time.
    Constant,
    /// Not in the file at all.
    Absent,
}

fn recording(draw: &mut Draw) -> (Measurement, String) {
    let period = draw.pick(&[0.001, 0.002, 0.01, 0.02, 0.05]);
    let seconds = draw.pick(&[1.5, 5.0, 12.0]);
    let n = (seconds / period) as usize;
    let kinds: [Behaviour; N_JOINTS] = std::array::from_fn(|_| {
        draw.pick(&[
            Behaviour::Driven,
            Behaviour::Driven,
            Behaviour::Goals,
            Behaviour::Zeros,
            Behaviour::Still,
            Behaviour::Constant,
            Behaviour::Absent,
        ])
    });
    let mut truth = ActuatorModel::nominal();
    if draw.unit() < 0.5 {
        let j = draw.pick(&Joint::ALL);
        truth.joint_mut(j).set_effect(Effect::Coulomb {
            c: 0.5 * draw.unit(),
        });
    }
    let freq: [f64; N_JOINTS] = std::array::from_fn(|_| 0.2 + 2.0 * draw.unit());
    let amp: [f64; N_JOINTS] = std::array::from_fn(|j| {
        let scale = if j == Joint::Insertion.index() {
            0.02
        } else {
            0.3
        };
        scale * (0.2 + draw.unit())
    });
    let goal_at =
        |j: usize, i: usize| amp[j] * (std::f64::consts::TAU * freq[j] * i as f64 * period).sin();
    let goals: [Option<Vec<f64>>; N_JOINTS] = std::array::from_fn(|j| {
        matches!(kinds[j], Behaviour::Goals).then(|| (0..n).map(|i| goal_at(j, i)).collect())
    });
    let rates: [Option<Vec<f64>>; N_JOINTS] =
        std::array::from_fn(|j| goals[j].as_ref().map(|g| goal_rates(g, period)));
    let commands: Vec<[f64; N_JOINTS]> = (0..n)
        .map(|i| {
            std::array::from_fn(|j| match kinds[j] {
                Behaviour::Driven => {
                    let w = std::f64::consts::TAU * freq[j];
                    amp[j] * w * (w * i as f64 * period).cos()
                }
                Behaviour::Goals => rates[j].as_ref().unwrap()[i],
                Behaviour::Constant => 0.2 * amp[j],
                _ => 0.0,
            })
        })
        .collect();
    let noise = MeasurementNoise {
        std: [1e-4, 1e-4, 2e-5, 1e-4],
        seed: draw.next(),
    };
    let sim = Measurement::simulated(
        &truth,
        [0.0; N_JOINTS],
        commands.clone(),
        period,
        Some(&noise),
    );
    let positions = sim
        .positions
        .iter()
        .map(|q| {
            std::array::from_fn(|j| match kinds[j] {
                Behaviour::Zeros => 0.0,
                Behaviour::Still => 0.25 + q[j] - q[j].round(),
                _ => q[j],
            })
        })
        .collect();
    let mut m = Measurement::new(period, commands, positions);
    for j in 0..N_JOINTS {
        m.present[j] = !matches!(kinds[j], Behaviour::Absent);
        m.goals[j] = goals[j].clone();
    }
    if !m.present.iter().any(|&p| p) {
        m.present[0] = true;
    }
    (m, format!("{kinds:?} at {period} s for {seconds} s"))
}

#[test]
fn every_calibrate_command_ends_in_a_result_or_an_error_on_any_recording() {
    let dir = tempfile::tempdir().unwrap();
    let mut draw = Draw::new(0x5eed_34);
    for case in 0..6 {
        let (m, what) = recording(&mut draw);
        let path = dir.path().join(format!("case{case}.csv"));
        m.save(&path).unwrap();
        let data = path.to_str().unwrap();
        let out_model = dir.path().join(format!("case{case}.toml"));
        let out_model = out_model.to_str().unwrap();
        for args in [
            vec!["calibrate", "compare", "--data", data],
            vec!["calibrate", "diagnose", "--data", data, "--json"],
            vec![
                "calibrate",
                "fit",
                "--data",
                data,
                "--add",
                "coulomb:yaw",
                "--out",
                out_model,
            ],
            vec!["calibrate", "loop", "--data", data, "--max", "1"],
        ] {
            let out = Command::new(RIG).args(&args).output().unwrap();
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert!(
                !stderr.contains("panicked") && out.status.code().is_some_and(|c| c != 101),
                "case {case} ({what}): rig {args:?} crashed: {stderr}"
            );
            // An error is a sentence of its own, not an empty failure.
            assert!(
                out.status.success() || stderr.trim().len() > 10,
                "case {case} ({what}): rig {args:?} failed without saying why"
            );
        }
    }
}
