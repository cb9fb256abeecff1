//! The pinhole camera model and its pose in the world frame (z up, fulcrum at the origin).
//!
//! Pixel coordinates are continuous: pixel `(i, j)` covers `[i, i+1) × [j, j+1)`, so its
//! centre is `(i + 0.5, j + 0.5)`. The camera frame is x right, y down, z forward (optical
//! axis), the usual computer-vision convention.

use std::path::Path;

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use serde::{Deserialize, Serialize};

use twin::board::TARGET_PLANE_Z;
use twin::error::{FileError, read_text};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraCalibration {
    pub width: usize,
    pub height: usize,
    /// Focal lengths in pixels.
    pub fx: f64,
    pub fy: f64,
    /// Principal point in pixels.
    pub cx: f64,
    pub cy: f64,
    /// Optical centre in world coordinates, metres.
    pub position: [f64; 3],
    /// World-from-camera rotation, row-major: its columns are the camera's x, y, z axes in
    /// world coordinates.
    pub rotation: [[f64; 3]; 3],
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error(transparent)]
    File(#[from] FileError),
}

impl CameraCalibration {
    /// A camera at `eye` looking at `target`, image x roughly along world `right`, with the
    /// given horizontal field of view.
    pub fn look_at(
        eye: Vector3<f64>,
        target: Vector3<f64>,
        up: Vector3<f64>,
        horizontal_fov_rad: f64,
        width: usize,
        height: usize,
    ) -> Self {
        let z = (target - eye).normalize();
        let x = z.cross(&up).normalize();
        let y = z.cross(&x);
        let f = (width as f64 / 2.0) / (horizontal_fov_rad / 2.0).tan();
        let r = Matrix3::from_columns(&[x, y, z]);
        CameraCalibration {
            width,
            height,
            fx: f,
            fy: f,
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
            position: eye.into(),
            rotation: [
                [r[(0, 0)], r[(0, 1)], r[(0, 2)]],
                [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
                [r[(2, 0)], r[(2, 1)], r[(2, 2)]],
            ],
        }
    }

    /// The station's board camera: in front of the board (−y side), 25 cm above it, looking
    /// down at the middle of the target ring so that all twelve targets and the tool are in
    /// view at 320×240 (about 1.4 mm a pixel on the board).
    pub fn board_camera() -> Self {
        Self::look_at(
            Vector3::new(0.0, -0.22, -0.04),
            Vector3::new(0.0, -0.03, TARGET_PLANE_Z),
            Vector3::z(),
            66f64.to_radians(),
            320,
            240,
        )
    }

    pub fn rotation_matrix(&self) -> Matrix3<f64> {
        Matrix3::from_row_slice(&self.rotation.concat())
    }

    pub fn eye(&self) -> Vector3<f64> {
        Vector3::from(self.position)
    }

    /// This calibration with the pose moved by `translation` (world, m) and rotated by
    /// `axis_angle` (world, rad): the camera as it really sits when its calibration is off.
    pub fn perturbed(&self, translation: Vector3<f64>, axis_angle: Vector3<f64>) -> Self {
        let delta = match Unit::try_new(axis_angle, 1e-15) {
            Some(axis) => Rotation3::from_axis_angle(&axis, axis_angle.norm()).into_inner(),
            None => Matrix3::identity(),
        };
        let r = delta * self.rotation_matrix();
        let mut out = self.clone();
        out.position = (self.eye() + translation).into();
        out.rotation = [
            [r[(0, 0)], r[(0, 1)], r[(0, 2)]],
            [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
            [r[(2, 0)], r[(2, 1)], r[(2, 2)]],
        ];
        out
    }

    /// World point → (u, v, depth along the optical axis). `None` behind the camera.
    pub fn project(&self, world: &Vector3<f64>) -> Option<(f64, f64, f64)> {
        let c = self.rotation_matrix().transpose() * (world - self.eye());
        (c.z > 1e-9).then(|| {
            (
                self.fx * c.x / c.z + self.cx,
                self.fy * c.y / c.z + self.cy,
                c.z,
            )
        })
    }

    /// Unit ray direction (world) through the continuous pixel position `(u, v)`.
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        let c = Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0);
        (self.rotation_matrix() * c).normalize()
    }

    /// The world point at pixel `(u, v)` whose depth along the optical axis is `depth`.
    pub fn back_project(&self, u: f64, v: f64, depth: f64) -> Vector3<f64> {
        let c = Vector3::new(
            depth * (u - self.cx) / self.fx,
            depth * (v - self.cy) / self.fy,
            depth,
        );
        self.eye() + self.rotation_matrix() * c
    }

    /// Where the ray through `(u, v)` meets the horizontal plane `z = plane_z`.
    pub fn on_plane(&self, u: f64, v: f64, plane_z: f64) -> Option<Vector3<f64>> {
        let d = self.ray(u, v);
        let t = (plane_z - self.position[2]) / d.z;
        (d.z.abs() > 1e-9 && t > 0.0).then(|| self.eye() + t * d)
    }

    /// Reads a calibration TOML file; errors name the file, line, column and field.
    pub fn load(path: &Path) -> Result<Self, CalibrationError> {
        let text = read_text(path)?;
        let cal: CameraCalibration = toml::from_str(&text).map_err(|e| {
            let err = FileError::new(path, e.message().to_string());
            match e.span() {
                Some(span) => err.at_offset(&text, span.start),
                None => err,
            }
        })?;
        cal.check()
            .map_err(|(field, message)| FileError::new(path, message).field(field))?;
        Ok(cal)
    }

    fn check(&self) -> Result<(), (&'static str, String)> {
        if self.width == 0 || self.height == 0 {
            return Err(("width", "the image size must be positive".into()));
        }
        for (name, f) in [("fx", self.fx), ("fy", self.fy)] {
            if !(f.is_finite() && f > 0.0) {
                return Err((
                    if name == "fx" { "fx" } else { "fy" },
                    format!("focal length must be positive, got {f}"),
                ));
            }
        }
        let r = self.rotation_matrix();
        if ((r.transpose() * r) - Matrix3::identity()).abs().max() > 1e-6 {
            return Err(("rotation", "the rotation is not orthonormal".into()));
        }
        Ok(())
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a calibration always serialises")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_and_back_projection_agree() {
        let cal = CameraCalibration::board_camera();
        let p = Vector3::new(0.05, 0.08, -0.27);
        let (u, v, d) = cal.project(&p).unwrap();
        assert!((cal.back_project(u, v, d) - p).norm() < 1e-12);
        let on = cal.on_plane(u, v, p.z).unwrap();
        assert!((on - p).norm() < 1e-9);
    }

    #[test]
    fn board_camera_sees_every_target() {
        let cal = CameraCalibration::board_camera();
        for t in twin::board::TargetId::all() {
            let (u, v, _) = cal.project(&t.position()).unwrap();
            assert!(
                u > 10.0 && u < 310.0 && v > 10.0 && v < 230.0,
                "{t:?} at ({u:.0}, {v:.0})"
            );
        }
    }

    #[test]
    fn a_bad_calibration_file_names_the_place() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("camera.toml");
        let mut text = CameraCalibration::board_camera().to_toml();
        text = text.replace("fx = ", "fx = -");
        std::fs::write(&path, &text).unwrap();
        let err = CameraCalibration::load(&path).unwrap_err().to_string();
        assert!(err.contains("camera.toml") && err.contains("fx"), "{err}");
        std::fs::write(&path, "width = \"wide\"\n").unwrap();
        let err = CameraCalibration::load(&path).unwrap_err().to_string();
        assert!(err.contains("camera.toml:1:"), "{err}");
    }
}
