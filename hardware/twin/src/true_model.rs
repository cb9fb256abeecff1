//! The simulated rig's true dynamics and encoder noise: what `rig sim-device`, the station's
//! simulated rig and the tests run when no model file is given. The nominal model lacks some
//! of these effects on purpose, so that the calibration workbench has something real to find.

use crate::actuator::{ActuatorModel, Effect, MeasurementNoise};
use crate::joints::Joint;

/// The simulated rig's dynamics unless told otherwise: the nominal model plus effects the
/// nominal model lacks, so that the calibration workbench has something real to find. The
/// same model is shipped as `assets/models/sim-rig-true.toml`.
pub fn default_true_model() -> ActuatorModel {
    let mut m = ActuatorModel::nominal();
    let pitch = m.joint_mut(Joint::Pitch);
    pitch.set_effect(Effect::Gravity { g: 0.8, p: 0.0 });
    pitch.set_effect(Effect::Delay { d: 0.012 });
    m.joint_mut(Joint::Yaw)
        .set_effect(Effect::Coulomb { c: 0.35 });
    m.joint_mut(Joint::Insertion)
        .set_effect(Effect::Backlash { b: 0.0006 });
    let roll = m.joint_mut(Joint::Roll);
    roll.tau = 0.026;
    roll.set_effect(Effect::Quantization { r: 0.0015 });
    m
}

/// Encoder noise of the simulated rig: 0.1 mrad on the angles, 20 µm on insertion.
pub fn default_noise(seed: u64) -> MeasurementNoise {
    MeasurementNoise {
        std: [1e-4, 1e-4, 2e-5, 1e-4],
        seed,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model_file::parse_model;

    #[test]
    fn the_shipped_true_model_is_the_built_in_one() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../assets/models/sim-rig-true.toml"
        );
        let text = std::fs::read_to_string(path).expect("assets/models/sim-rig-true.toml");
        assert_eq!(
            parse_model(&text, std::path::Path::new(path)).unwrap(),
            default_true_model()
        );
        // It must hide something from the nominal model, or the workbench has nothing to find.
        assert_ne!(default_true_model(), ActuatorModel::nominal());
    }
}
