//! The report of a recording with a motor-side encoder: an error per side, and the
//! transmission's deflection against the force it carries, measured and modelled.

use identify::{Data, Split, standard_excitation};
use twin::actuator::{ActuatorModel, Effect, MeasurementNoise};
use twin::board::HOME;
use twin::joints::Joint;
use twin::measurement::Measurement;

#[test]
fn a_recording_with_a_motor_side_encoder_gets_its_deflection_plot() {
    let mut truth = ActuatorModel::nominal();
    truth.joint_mut(Joint::Yaw).set_effect(Effect::Elastic {
        f: 8.0,
        zeta: 0.2,
        rho: 0.5,
    });
    let noise = MeasurementNoise {
        std: [1e-4, 1e-4, 2e-5, 1e-4],
        seed: 9,
    };
    let m = Measurement::simulated_with_motor(
        &truth,
        HOME,
        standard_excitation(12.0, 0.01),
        0.01,
        Some(&noise),
    );
    let dir = tempfile::tempdir().unwrap();
    let sources = report::Sources {
        data: &[std::path::Path::new("both-sides.csv")],
        validate: None,
        model: None,
    };
    let split = Split::default_for(m.len());
    report::write(
        dir.path(),
        &sources,
        &Data::one_file(&m, &split),
        &ActuatorModel::nominal(),
    )
    .unwrap();
    let png = std::fs::read(dir.path().join("deflection.png")).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");
    let html = std::fs::read_to_string(dir.path().join("index.html")).unwrap();
    assert!(
        html.contains("The transmission, from both encoders"),
        "no deflection section"
    );
    assert!(html.contains("motor side RMSE"));
    assert!(
        !html.contains("no motor-side encoder"),
        "every joint has one here"
    );

    // Without the motor side: no such plot, and the table says why.
    let mut load_only = m.clone();
    load_only.motor = Default::default();
    let dir = tempfile::tempdir().unwrap();
    report::write(
        dir.path(),
        &sources,
        &Data::one_file(&load_only, &split),
        &ActuatorModel::nominal(),
    )
    .unwrap();
    assert!(!dir.path().join("deflection.png").exists());
    let html = std::fs::read_to_string(dir.path().join("index.html")).unwrap();
    assert!(html.contains("no motor-side encoder"));
}
