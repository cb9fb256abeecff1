//! What the headless station tests share.

use twin::joints::JointVector;
use twin::kinematics::inverse;

/// A saturating joint-space P-controller that takes the tip to `tip`, the roll left alone.
pub fn steer(q: JointVector, tip: &nalgebra::Vector3<f64>) -> JointVector {
    let goal = inverse(tip, q[3]).unwrap();
    let limits = [0.4, 0.4, 0.05, 1.0];
    std::array::from_fn(|j| {
        if j == 3 {
            0.0
        } else {
            (4.0 * (goal[j] - q[j])).clamp(-limits[j], limits[j])
        }
    })
}
