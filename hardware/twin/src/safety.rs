//! The safety limiter of §6, one piece of code used by the host (before sending) and by the
//! device (before its servo acts), so that both sides enforce the same limits.

use crate::joints::{Joint, JointVector, N_JOINTS, velocity_limits};
use crate::kinematics::CONE_HALF_ANGLE;

/// How far ahead the limiter predicts the pose when checking range and cone: long enough to
/// cover the servo's lag (tau ≤ 40 ms) so that it stops before, not after, the boundary.
pub const DEFAULT_LOOKAHEAD: f64 = 0.050;

/// Which limits changed a command.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ClampReport {
    /// Per joint: |u| exceeded the velocity limit (or was not a number).
    pub velocity: [bool; N_JOINTS],
    /// Per joint: the command would have left the joint range.
    pub range: [bool; N_JOINTS],
    /// The command would have left the 30° workspace cone.
    pub cone: bool,
}

impl ClampReport {
    pub fn any(&self) -> bool {
        self.cone || self.velocity.iter().any(|&b| b) || self.range.iter().any(|&b| b)
    }

    /// Bit mask as sent in telemetry: bits 0–3 velocity, 4–7 range, 8 cone.
    pub fn bits(&self) -> u16 {
        let mut m = 0u16;
        for j in 0..N_JOINTS {
            m |= (self.velocity[j] as u16) << j;
            m |= (self.range[j] as u16) << (4 + j);
        }
        m | ((self.cone as u16) << 8)
    }

    pub fn from_bits(m: u16) -> Self {
        ClampReport {
            velocity: std::array::from_fn(|j| m & (1 << j) != 0),
            range: std::array::from_fn(|j| m & (1 << (4 + j)) != 0),
            cone: m & (1 << 8) != 0,
        }
    }

    pub fn merge(&mut self, other: &ClampReport) {
        for j in 0..N_JOINTS {
            self.velocity[j] |= other.velocity[j];
            self.range[j] |= other.range[j];
        }
        self.cone |= other.cone;
    }

    /// In words, for logs and the UI: "yaw velocity, cone".
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        for j in Joint::ALL {
            if self.velocity[j.index()] {
                parts.push(format!("{j} velocity"));
            }
            if self.range[j.index()] {
                parts.push(format!("{j} range"));
            }
        }
        if self.cone {
            parts.push("workspace cone".into());
        }
        parts.join(", ")
    }
}

/// Clamps the velocity command `u` at pose `q` so that it respects the velocity limits and,
/// predicted `lookahead` seconds ahead, the joint ranges and the workspace cone. Motion back
/// towards the allowed region is always let through.
/// Clamps `u` to the velocity limits alone; a value that is not a number becomes 0.
pub fn clamp_velocity(u: &JointVector) -> (JointVector, ClampReport) {
    let mut report = ClampReport::default();
    let limits = velocity_limits();
    let mut out = *u;
    for j in 0..N_JOINTS {
        if !out[j].is_finite() {
            out[j] = 0.0;
            report.velocity[j] = true;
        } else if out[j].abs() > limits[j] {
            out[j] = out[j].clamp(-limits[j], limits[j]);
            report.velocity[j] = true;
        }
    }
    (out, report)
}

pub fn clamp_command(
    q: &JointVector,
    u: &JointVector,
    lookahead: f64,
) -> (JointVector, ClampReport) {
    let (mut out, mut report) = clamp_velocity(u);
    for j in 0..N_JOINTS {
        let (lo, hi) = Joint::ALL[j].range();
        let next = q[j] + out[j] * lookahead;
        if out[j] > 0.0 && next > hi {
            out[j] = ((hi - q[j]) / lookahead).max(0.0);
            report.range[j] = true;
        } else if out[j] < 0.0 && next < lo {
            out[j] = ((lo - q[j]) / lookahead).min(0.0);
            report.range[j] = true;
        }
    }
    // Cone: g(pitch, yaw) = cos(pitch)·cos(yaw) must stay ≥ cos(30°). Remove the part of the
    // (pitch, yaw) velocity along -∇g that would carry g below the bound.
    let g_min = CONE_HALF_ANGLE.cos();
    let (p, y) = (q[0], q[1]);
    let g_next = (p + out[0] * lookahead).cos() * (y + out[1] * lookahead).cos();
    if g_next < g_min {
        let grad = [-p.sin() * y.cos(), -p.cos() * y.sin()];
        let norm = (grad[0] * grad[0] + grad[1] * grad[1]).sqrt();
        if norm > 1e-12 {
            let n = [grad[0] / norm, grad[1] / norm];
            let along = out[0] * n[0] + out[1] * n[1];
            let g = p.cos() * y.cos();
            let allowed = ((g_min - g) / (lookahead * norm)).min(0.0);
            if along < allowed {
                out[0] += (allowed - along) * n[0];
                out[1] += (allowed - along) * n[1];
                report.cone = true;
            }
        } else {
            out[0] = 0.0;
            out[1] = 0.0;
            report.cone = true;
        }
    }
    (out, report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::cone_angle;

    #[test]
    fn velocity_limits_clamp_and_report() {
        let (u, r) = clamp_command(&[0.0, 0.0, 0.28, 0.0], &[2.0, -0.1, -1.0, f64::NAN], 0.05);
        assert_eq!(u, [0.8, -0.1, -0.08, 0.0]);
        assert_eq!(r.velocity, [true, false, true, true]);
        assert!(!r.cone);
        assert_eq!(ClampReport::from_bits(r.bits()), r);
        let (u, r) = clamp_command(&[0.0, 0.0, 0.28, 0.0], &[0.1, 0.1, 0.01, 1.0], 0.05);
        assert_eq!(u, [0.1, 0.1, 0.01, 1.0]);
        assert!(!r.any());
    }

    #[test]
    fn range_stops_at_the_limit_but_lets_motion_back() {
        let q = [0.0, 0.0, 0.399, 0.0];
        let (u, r) = clamp_command(&q, &[0.0, 0.0, 0.08, 0.0], 0.05);
        assert!((u[2] - 0.001 / 0.05).abs() < 1e-12 && r.range[2]);
        let (u, r) = clamp_command(&[0.0, 0.0, 0.41, 0.0], &[0.0, 0.0, -0.05, 0.0], 0.05);
        assert_eq!(u[2], -0.05);
        assert!(!r.any());
    }

    #[test]
    fn a_tip_driven_along_the_cone_never_leaves_it() {
        // Push outwards diagonally for 5 s at 1 ms steps with the command integrated exactly.
        let mut q = [0.3, 0.3, 0.28, 0.0];
        let mut clamped = false;
        for _ in 0..5000 {
            let (u, r) = clamp_command(&q, &[0.8, 0.5, 0.0, 0.0], 0.05);
            clamped |= r.cone;
            for j in 0..4 {
                q[j] += 0.001 * u[j];
            }
            assert!(cone_angle(q[0], q[1]) <= CONE_HALF_ANGLE + 1e-4, "{q:?}");
        }
        assert!(clamped);
        // Moving back inwards is not touched.
        let (u, r) = clamp_command(&q, &[-0.5, -0.5, 0.0, 0.0], 0.05);
        assert_eq!(u, [-0.5, -0.5, 0.0, 0.0]);
        assert!(!r.cone);
    }
}
