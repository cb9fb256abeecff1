//! Kinematics of the remote-centre-of-motion rig (§1): the fulcrum is the origin, z is up.

use nalgebra::{Matrix3x4, Vector3};

use crate::joints::{Joint, JointVector};

/// Half-angle of the workspace cone around -z.
pub const CONE_HALF_ANGLE: f64 = 30.0 * std::f64::consts::PI / 180.0;

/// Unit shaft direction `s = Ry(yaw) · Rx(pitch) · (0, 0, -1)`.
pub fn shaft_direction(pitch: f64, yaw: f64) -> Vector3<f64> {
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    Vector3::new(-sy * cp, sp, -cy * cp)
}

/// Tool-tip position `p = insertion · s`.
pub fn forward(q: &JointVector) -> Vector3<f64> {
    q[Joint::Insertion.index()] * shaft_direction(q[Joint::Pitch.index()], q[Joint::Yaw.index()])
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IkError {
    #[error("the tip cannot be at the fulcrum")]
    AtFulcrum,
    #[error("the tip must lie below the fulcrum (z < 0), got z = {0:.4} m")]
    AboveFulcrum(f64),
}

/// Joints that put the tip at `tip`; roll does not move the tip, so it is passed through.
pub fn inverse(tip: &Vector3<f64>, roll: f64) -> Result<JointVector, IkError> {
    let insertion = tip.norm();
    if insertion < 1e-9 {
        return Err(IkError::AtFulcrum);
    }
    if tip.z >= 0.0 {
        return Err(IkError::AboveFulcrum(tip.z));
    }
    let s = tip / insertion;
    // s = (-sin(yaw) cos(pitch), sin(pitch), -cos(yaw) cos(pitch)), cos(pitch) > 0 below the fulcrum.
    let pitch = s.y.clamp(-1.0, 1.0).asin();
    let yaw = (-s.x).atan2(-s.z);
    Ok([pitch, yaw, insertion, roll])
}

/// Angle between the shaft and -z. `cos(angle) = cos(pitch) · cos(yaw)`.
pub fn cone_angle(pitch: f64, yaw: f64) -> f64 {
    (pitch.cos() * yaw.cos()).clamp(-1.0, 1.0).acos()
}

/// Whether the joints are inside their ranges and the shaft inside the workspace cone.
pub fn in_workspace(q: &JointVector) -> bool {
    let in_ranges = Joint::ALL.into_iter().all(|j| {
        let (lo, hi) = j.range();
        (lo..=hi).contains(&q[j.index()])
    });
    in_ranges && cone_angle(q[0], q[1]) <= CONE_HALF_ANGLE + 1e-12
}

/// Jacobian `∂p/∂q` of the tip position (3 × 4; the roll column is zero).
pub fn jacobian(q: &JointVector) -> Matrix3x4<f64> {
    let [pitch, yaw, insertion, _] = *q;
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    let d_pitch = Vector3::new(sy * sp, cp, cy * sp) * insertion;
    let d_yaw = Vector3::new(-cy * cp, 0.0, sy * cp) * insertion;
    let d_insertion = shaft_direction(pitch, yaw);
    Matrix3x4::from_columns(&[d_pitch, d_yaw, d_insertion, Vector3::zeros()])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn home_pose_tip_is_straight_down() {
        let p = forward(&[0.0, 0.0, 0.28, 0.0]);
        assert!((p - Vector3::new(0.0, 0.0, -0.28)).norm() < 1e-15);
    }

    #[test]
    fn pitch_rotates_about_x_and_yaw_about_y() {
        // Rx(+pitch) turns -z towards +y; Ry(+yaw) turns -z towards -x.
        let p = forward(&[0.1, 0.0, 1.0, 0.0]);
        assert!((p - Vector3::new(0.0, 0.1f64.sin(), -0.1f64.cos())).norm() < 1e-15);
        let p = forward(&[0.0, 0.1, 1.0, 0.0]);
        assert!((p - Vector3::new(-0.1f64.sin(), 0.0, -0.1f64.cos())).norm() < 1e-15);
    }

    #[test]
    fn inverse_round_trips_over_the_workspace() {
        for i in 0..21 {
            for k in 0..21 {
                let q = [
                    -0.5 + 0.05 * i as f64,
                    -0.5 + 0.05 * k as f64,
                    0.2 + 0.01 * k as f64,
                    0.3,
                ];
                let back = inverse(&forward(&q), 0.3).unwrap();
                for j in 0..4 {
                    assert!((back[j] - q[j]).abs() < 1e-12, "{q:?} -> {back:?}");
                }
            }
        }
        assert_eq!(inverse(&Vector3::zeros(), 0.0), Err(IkError::AtFulcrum));
        assert!(matches!(
            inverse(&Vector3::new(0.0, 0.0, 0.1), 0.0),
            Err(IkError::AboveFulcrum(_))
        ));
    }

    #[test]
    fn cone_limits_combined_tilt() {
        // Each joint alone at its range limit (0.52 rad = 29.8°) is inside the 30° cone,
        // both together tilt the shaft by acos(cos²0.52) = 41.1° and leave it.
        assert!(in_workspace(&[0.52, 0.0, 0.28, 0.0]));
        assert!(in_workspace(&[0.0, -0.52, 0.28, 0.0]));
        assert!(!in_workspace(&[0.52, 0.52, 0.28, 0.0]));
        assert!((cone_angle(0.52, 0.52).to_degrees() - 41.14).abs() < 0.01);
        assert!(!in_workspace(&[0.0, 0.0, 0.45, 0.0]));
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let q = [0.2, -0.15, 0.3, 1.0];
        let jac = jacobian(&q);
        let h = 1e-6;
        for j in 0..4 {
            let mut qp = q;
            let mut qm = q;
            qp[j] += h;
            qm[j] -= h;
            let fd = (forward(&qp) - forward(&qm)) / (2.0 * h);
            assert!((fd - jac.column(j)).norm() < 1e-8, "column {j}");
        }
    }
}
