//! The standard excitation: the command sequence `rig calibrate record` sends to the rig.

use twin::joints::{JointVector, N_JOINTS};

/// Per joint: (position amplitude, angular frequency) of the standard excitation's two sines.
pub(crate) const WAVES: [[(f64, f64); 2]; N_JOINTS] = [
    [(0.12, 1.1), (0.03, 3.7)],
    [(0.10, 0.9), (0.03, 2.9)],
    [(0.02, 1.3), (0.006, 4.1)],
    [(0.6, 1.7), (0.08, 5.3)],
];

/// The workbench's standard excitation, as velocity commands: two sines per joint whose
/// positions stay centred on the start pose (so from home the tool stays well inside the
/// workspace cone), slow stretches and reversals for friction and backlash, and a square
/// wave whose steps wake the acceleration limit. Record it on the rig with `rig record`.
pub fn standard_excitation(seconds: f64, period: f64) -> Vec<JointVector> {
    const SQUARE: JointVector = [0.05, 0.05, 0.004, 0.2];
    let n = (seconds / period).round() as usize;
    (0..n)
        .map(|i| {
            let t = i as f64 * period;
            let square = if (t * 0.7).fract() < 0.5 { 1.0 } else { -1.0 };
            std::array::from_fn(|j| {
                WAVES[j]
                    .iter()
                    .map(|&(a, w)| a * w * (w * t).cos())
                    .sum::<f64>()
                    + SQUARE[j] * square
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use twin::actuator::ActuatorModel;
    use twin::joints::N_JOINTS;

    #[test]
    pub(crate) fn the_standard_excitation_stays_in_the_workspace() {
        let commands = standard_excitation(60.0, 0.01);
        let q = twin::actuator::simulate(
            &ActuatorModel::nominal(),
            twin::board::HOME,
            &commands,
            0.01,
            None,
        );
        assert!(q.iter().all(twin::kinematics::in_workspace));
        let limits = twin::joints::velocity_limits();
        assert!(
            commands
                .iter()
                .all(|u| (0..N_JOINTS).all(|j| u[j].abs() <= limits[j]))
        );
    }
}
