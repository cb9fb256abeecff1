//! The synthetic camera: a ray caster over [`super::scene`] with per-pixel labels, a depth
//! image, and domain randomisation (lighting, colours, texture, noise, blur, pose error) so
//! that a segmenter trained on its frames does not depend on one look of the scene.

use std::sync::{Arc, Mutex};

use nalgebra::Vector3;

use super::calibration::CameraCalibration;
use super::scene::{self, Surface, ToolPose};
use super::{CameraError, CameraSource, Frame};
use twin::board::{HOME, TARGET_PLANE_Z};
use twin::joints::JointVector;
use twin::kinematics::{forward, in_workspace, inverse};
use twin::noise::NoiseSource;

/// Per-pixel classes of the labels (and of the segmenter's output).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Class {
    Background = 0,
    /// The instrument's shaft.
    Shaft = 1,
    /// The last [`scene::TIP_LENGTH`] of the instrument (the jaw).
    Tip = 2,
    Target = 3,
}

impl Class {
    pub const COUNT: usize = 4;
    pub const ALL: [Class; 4] = [Class::Background, Class::Shaft, Class::Tip, Class::Target];

    pub fn from_index(i: usize) -> Option<Class> {
        Class::ALL.get(i).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            Class::Background => "background",
            Class::Shaft => "shaft",
            Class::Tip => "tip",
            Class::Target => "target",
        }
    }
}

/// How much each rendered frame differs from the nominal scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Randomisation {
    /// Lighting, colours, board texture, exposure and white balance.
    pub appearance: bool,
    /// Standard deviation of the camera's true position about its calibration (m, per axis).
    pub pose_position_m: f64,
    /// Standard deviation of the camera's true orientation about its calibration (rad, per axis).
    pub pose_angle_rad: f64,
    /// Largest pixel noise standard deviation (fraction of full scale); each frame draws one.
    pub max_noise: f64,
    /// Largest Gaussian blur sigma in pixels; each frame draws one.
    pub max_blur_px: f64,
    /// Depth sensor noise standard deviation (m).
    pub depth_noise_m: f64,
}

impl Randomisation {
    /// The nominal scene, nothing drawn.
    pub fn none() -> Self {
        Randomisation {
            appearance: false,
            pose_position_m: 0.0,
            pose_angle_rad: 0.0,
            max_noise: 0.0,
            max_blur_px: 0.0,
            depth_noise_m: 0.0,
        }
    }

    /// What the segmenter is trained on: every effect, and a camera up to about 1° and 1 cm
    /// off its calibration, so that a camera knocked slightly does not break the masks.
    pub fn training() -> Self {
        Randomisation {
            appearance: true,
            pose_position_m: 0.004,
            pose_angle_rad: 0.8f64.to_radians(),
            max_noise: 6.0 / 255.0,
            max_blur_px: 0.8,
            depth_noise_m: 0.0008,
        }
    }

    /// Held-out evaluation: the same appearance effects, and a calibrated camera whose true
    /// pose differs from its calibration by a typical checkerboard residual (0.5 mm, 0.05°).
    pub fn evaluation() -> Self {
        Randomisation {
            pose_position_m: 0.0005,
            pose_angle_rad: 0.05f64.to_radians(),
            ..Self::training()
        }
    }
}

/// A rendered frame with its ground truth.
#[derive(Clone, Debug)]
pub struct LabelledFrame {
    pub frame: Frame,
    /// Per pixel, a [`Class`] as `u8`.
    pub classes: Vec<u8>,
    /// Per pixel: 0 nothing, 1 the tool, `2 + k` target `k`.
    pub instances: Vec<u8>,
    /// The tool tip in the world (forward kinematics of the rendered joints).
    pub tip_world: Vector3<f64>,
    pub joints: JointVector,
}

/// The look of one frame.
struct Appearance {
    light: Vector3<f64>,
    ambient: f64,
    diffuse: f64,
    shadow: f64,
    board: [f64; 3],
    texture_amplitude: f64,
    texture_frequency: [f64; 2],
    texture_phase: [f64; 2],
    target: [f64; 3],
    shaft: [f64; 3],
    tip: [f64; 3],
    background: [f64; 3],
    gain: [f64; 3],
    noise: f64,
    blur_px: f64,
}

pub struct SyntheticCamera {
    /// The calibration the vision code is given; frames are rendered from the true pose,
    /// which [`Randomisation`] may move away from it.
    pub calibration: CameraCalibration,
    pub randomisation: Randomisation,
    /// Four colour samples a pixel (anti-aliased, as training frames are); off, a frame costs
    /// about a fifth (the station's live view).
    pub supersample: bool,
    rng: NoiseSource,
}

impl SyntheticCamera {
    pub fn new(calibration: CameraCalibration, randomisation: Randomisation, seed: u64) -> Self {
        SyntheticCamera {
            calibration,
            randomisation,
            supersample: true,
            rng: NoiseSource::new(seed),
        }
    }

    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.rng.uniform()
    }

    fn jitter(&mut self, base: [f64; 3], spread: f64) -> [f64; 3] {
        let common = self.uniform(-spread, spread);
        base.map(|c| (c + common + self.uniform(-spread, spread) * 0.5).clamp(0.0, 1.0))
    }

    fn appearance(&mut self) -> Appearance {
        let r = self.randomisation.clone();
        let optical_axis = Vector3::from(self.calibration.rotation_matrix().column(2));
        // Light from above, behind the camera (a laparoscope carries its own light).
        let nominal_light = (Vector3::z() * 1.2 - optical_axis).normalize();
        let mut a = Appearance {
            light: nominal_light,
            ambient: 0.35,
            diffuse: 0.65,
            shadow: 0.5,
            board: [0.36, 0.46, 0.38],
            texture_amplitude: 0.04,
            texture_frequency: [40.0, 55.0],
            texture_phase: [0.0, 0.0],
            target: [0.85, 0.16, 0.12],
            shaft: [0.12, 0.12, 0.14],
            tip: [0.75, 0.75, 0.78],
            background: [0.10, 0.10, 0.12],
            gain: [1.0; 3],
            noise: r.max_noise * self.rng.uniform(),
            blur_px: r.max_blur_px * self.rng.uniform(),
        };
        if r.appearance {
            let tilt = Vector3::new(
                self.uniform(-0.6, 0.6),
                self.uniform(-0.6, 0.6),
                self.uniform(-0.2, 0.3),
            );
            a.light = (nominal_light + tilt).normalize();
            a.ambient = self.uniform(0.2, 0.5);
            a.diffuse = self.uniform(0.45, 0.9);
            a.shadow = self.uniform(0.2, 0.8);
            a.board = self.jitter(a.board, 0.12);
            a.texture_amplitude = self.uniform(0.0, 0.12);
            a.texture_frequency = [self.uniform(10.0, 120.0), self.uniform(10.0, 120.0)];
            a.texture_phase = [self.uniform(0.0, 6.3), self.uniform(0.0, 6.3)];
            a.target = self.jitter(a.target, 0.12);
            a.shaft = self.jitter(a.shaft, 0.08);
            a.tip = self.jitter(a.tip, 0.12);
            a.background = self.jitter(a.background, 0.08);
            let exposure = self.uniform(0.75, 1.25);
            a.gain = [0; 3].map(|_| exposure * self.uniform(0.92, 1.08));
        }
        a
    }

    /// Renders the scene with the tool at `q`.
    pub fn render(&mut self, q: &JointVector) -> LabelledFrame {
        let truth = {
            let r = self.randomisation.clone();
            let mut draw = |s: f64| {
                Vector3::new(
                    self.rng.gaussian(),
                    self.rng.gaussian(),
                    self.rng.gaussian(),
                ) * s
            };
            let dt = draw(r.pose_position_m);
            let dr = draw(r.pose_angle_rad);
            self.calibration.perturbed(dt, dr)
        };
        let look = self.appearance();
        let tool = ToolPose::from_joints(q);
        let (w, h) = (truth.width, truth.height);
        let eye = truth.eye();
        let mut colour = vec![[0f64; 3]; w * h];
        let mut classes = vec![0u8; w * h];
        let mut instances = vec![0u8; w * h];
        let mut depth = vec![f32::NAN; w * h];
        let optical_axis = Vector3::from(truth.rotation_matrix().column(2));
        const SUBSAMPLES: [(f64, f64); 4] =
            [(0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                // Labels and depth from the pixel centre, colour from four samples (anti-aliased
                // edges, as a real sensor integrates over the pixel).
                let centre = scene::cast(
                    &eye,
                    &truth.ray(x as f64 + 0.5, y as f64 + 0.5),
                    Some(&tool),
                );
                let (class, instance) = match centre.surface {
                    Surface::Background | Surface::Board => (Class::Background, 0),
                    Surface::Target(t) => (Class::Target, 2 + t.index() as u8),
                    Surface::Shaft => (Class::Shaft, 1),
                    Surface::Tip => (Class::Tip, 1),
                };
                classes[i] = class as u8;
                instances[i] = instance;
                if centre.surface != Surface::Background {
                    depth[i] = ((centre.point - eye).dot(&optical_axis)) as f32;
                }
                let mut sum = [0.0; 3];
                if !self.supersample {
                    let dir = truth.ray(x as f64 + 0.5, y as f64 + 0.5);
                    colour[i] = shade(&centre, &dir, &tool, &look);
                    continue;
                }
                for (sx, sy) in SUBSAMPLES {
                    let dir = truth.ray(x as f64 + sx, y as f64 + sy);
                    let hit = scene::cast(&eye, &dir, Some(&tool));
                    let c = shade(&hit, &dir, &tool, &look);
                    for k in 0..3 {
                        sum[k] += c[k] / SUBSAMPLES.len() as f64;
                    }
                }
                colour[i] = sum;
            }
        }
        if look.blur_px > 0.05 {
            blur(&mut colour, w, h, look.blur_px);
        }
        let mut rgb = Vec::with_capacity(w * h * 3);
        for c in &colour {
            for k in 0..3 {
                let v = c[k] * look.gain[k] + look.noise * self.rng.gaussian();
                rgb.push((v.clamp(0.0, 1.0) * 255.0).round() as u8);
            }
        }
        let depth_noise = self.randomisation.depth_noise_m;
        if depth_noise > 0.0 {
            for d in depth.iter_mut().filter(|d| d.is_finite()) {
                *d += (depth_noise * self.rng.gaussian()) as f32;
            }
        }
        LabelledFrame {
            frame: Frame {
                width: w,
                height: h,
                rgb,
                depth_m: Some(depth),
            },
            classes,
            instances,
            tip_world: forward(q),
            joints: *q,
        }
    }
}

fn shade(hit: &scene::Hit, dir: &Vector3<f64>, tool: &ToolPose, look: &Appearance) -> [f64; 3] {
    let (albedo, specular) = match hit.surface {
        Surface::Background => return look.background,
        Surface::Board => {
            let p = hit.point;
            let t = (look.texture_frequency[0] * p.x + look.texture_phase[0]).sin()
                * (look.texture_frequency[1] * p.y + look.texture_phase[1]).sin();
            (
                look.board.map(|c| c * (1.0 + look.texture_amplitude * t)),
                0.0,
            )
        }
        Surface::Target(_) => (look.target, 0.1),
        Surface::Shaft => (look.shaft, 0.35),
        Surface::Tip => (look.tip, 0.6),
    };
    let n = hit.normal;
    let mut lit = n.dot(&look.light).max(0.0);
    if matches!(hit.surface, Surface::Board | Surface::Target(_))
        && scene::cast_tool(&(hit.point + n * 1e-6), &look.light, tool).is_some()
    {
        lit *= 1.0 - look.shadow;
    }
    let half = (look.light - dir).normalize();
    let highlight = specular * n.dot(&half).max(0.0).powi(24);
    albedo.map(|c| c * (look.ambient + look.diffuse * lit) + highlight)
}

/// Separable Gaussian blur in place.
fn blur(img: &mut [[f64; 3]], w: usize, h: usize, sigma: f64) {
    let radius = (2.0 * sigma).ceil() as isize;
    let kernel: Vec<f64> = (-radius..=radius)
        .map(|k| (-(k * k) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let total: f64 = kernel.iter().sum();
    let kernel: Vec<f64> = kernel.iter().map(|k| k / total).collect();
    let mut tmp = vec![[0.0; 3]; w * h];
    for pass in 0..2 {
        let (src, dst): (&[[f64; 3]], &mut [[f64; 3]]) = if pass == 0 {
            (img, &mut tmp)
        } else {
            (&tmp, img)
        };
        let src = src.to_vec();
        for y in 0..h {
            for x in 0..w {
                let mut acc = [0.0; 3];
                for (ki, k) in kernel.iter().enumerate() {
                    let o = ki as isize - radius;
                    let (sx, sy) = if pass == 0 {
                        ((x as isize + o).clamp(0, w as isize - 1) as usize, y)
                    } else {
                        (x, (y as isize + o).clamp(0, h as isize - 1) as usize)
                    };
                    let s = src[sy * w + sx];
                    for c in 0..3 {
                        acc[c] += k * s[c];
                    }
                }
                dst[y * w + x] = acc;
            }
        }
    }
}

/// A random pose of the kind the reaching tasks produce: the tip over the board, half the
/// time near a target, the roll anywhere.
pub fn random_tool_pose(rng: &mut NoiseSource) -> JointVector {
    loop {
        let near_target = rng.uniform() < 0.5;
        let tip = if near_target {
            let t = twin::board::TargetId::new((rng.uniform() * 12.0) as usize % 12)
                .unwrap()
                .position();
            Vector3::new(
                t.x + 0.02 * rng.gaussian(),
                t.y + 0.02 * rng.gaussian(),
                TARGET_PLANE_Z + 0.001 + 0.02 * rng.uniform(),
            )
        } else {
            let r = 0.18 * rng.uniform().sqrt();
            let a = std::f64::consts::TAU * rng.uniform();
            Vector3::new(
                r * a.cos(),
                r * a.sin(),
                TARGET_PLANE_Z + 0.001 + 0.09 * rng.uniform(),
            )
        };
        let roll = std::f64::consts::PI * (2.0 * rng.uniform() - 1.0);
        if let Ok(q) = inverse(&tip, roll)
            && in_workspace(&q)
        {
            return q;
        }
    }
}

/// Where the synthetic camera source reads the tool's pose: the station writes the rig's
/// measured joints into it.
#[derive(Clone)]
pub struct PoseFeed(Arc<Mutex<JointVector>>);

impl Default for PoseFeed {
    fn default() -> Self {
        PoseFeed(Arc::new(Mutex::new(HOME)))
    }
}

impl PoseFeed {
    pub fn set(&self, q: JointVector) {
        *self.0.lock().unwrap_or_else(|p| p.into_inner()) = q;
    }

    pub fn get(&self) -> JointVector {
        *self.0.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The synthetic camera as a [`CameraSource`], rendering whatever pose the feed holds.
pub struct SyntheticCameraSource {
    pub camera: SyntheticCamera,
    pub feed: PoseFeed,
}

impl CameraSource for SyntheticCameraSource {
    fn describe(&self) -> String {
        format!(
            "synthetic board camera ({}×{})",
            self.camera.calibration.width, self.camera.calibration.height
        )
    }

    fn grab(&mut self) -> Result<Frame, CameraError> {
        let q = self.feed.get();
        Ok(self.camera.render(&q).frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::TOOL_RADIUS;

    #[test]
    fn labels_match_the_geometry() {
        let cal = CameraCalibration::board_camera();
        let mut cam = SyntheticCamera::new(cal.clone(), Randomisation::none(), 1);
        let frame = cam.render(&HOME);
        let count = |c: Class| frame.classes.iter().filter(|&&k| k == c as u8).count();
        assert!(count(Class::Tip) > 20, "tip pixels {}", count(Class::Tip));
        assert!(count(Class::Shaft) > 200);
        // Every target is visible: each has its own instance id.
        for k in 0..12u8 {
            assert!(
                frame.instances.iter().any(|&i| i == 2 + k),
                "target {k} missing"
            );
        }
        // The tip's pixel centre projects onto tip labels, and its depth is the surface's.
        let (u, v, d) = cal
            .project(&(frame.tip_world + Vector3::z() * 0.004))
            .unwrap();
        let i = v as usize * cal.width + u as usize;
        assert_eq!(frame.classes[i], Class::Tip as u8);
        let measured = frame.frame.depth_m.as_ref().unwrap()[i] as f64;
        assert!(
            (measured - d).abs() < 2.0 * TOOL_RADIUS,
            "{measured} vs {d}"
        );
    }

    #[test]
    fn randomisation_changes_the_look_not_the_labels_layout() {
        let cal = CameraCalibration::board_camera();
        let q = HOME;
        let a = SyntheticCamera::new(cal.clone(), Randomisation::none(), 1).render(&q);
        let b = SyntheticCamera::new(cal.clone(), Randomisation::evaluation(), 2).render(&q);
        let differing = a
            .frame
            .rgb
            .iter()
            .zip(&b.frame.rgb)
            .filter(|(x, y)| x.abs_diff(**y) > 10)
            .count();
        assert!(differing > a.frame.rgb.len() / 10, "{differing}");
        let same = a
            .classes
            .iter()
            .zip(&b.classes)
            .filter(|(x, y)| x == y)
            .count();
        assert!(same as f64 > 0.98 * a.classes.len() as f64);
    }

    #[test]
    fn random_poses_are_in_the_workspace_over_the_board() {
        let mut rng = NoiseSource::new(3);
        for _ in 0..200 {
            let q = random_tool_pose(&mut rng);
            assert!(in_workspace(&q));
            assert!(forward(&q).z > TARGET_PLANE_Z);
        }
    }
}
