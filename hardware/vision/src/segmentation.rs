//! What the segmenter's output means: a class per pixel ([`Segmentation`]), targets told
//! apart by connected components, the tool tip's 3-D position from the masks, the depth image
//! and the calibration ([`locate_tip`]), and which target the trainee heads for ([`Heading`]).
//! The network is trained by `learning` (a compact U-Net, exported to ONNX); it runs through
//! ONNX Runtime in [`crate::segmenter`] (feature `segmenter`).

use crate::scene::{TIP_LENGTH, TOOL_RADIUS};
use crate::{CameraCalibration, Class, Frame};
use nalgebra::Vector3;
use twin::board::{TARGET_PLANE_Z, TargetId};

/// Interleaved RGB bytes → planar f32 in [0, 1] (the layout both burn and ONNX take).
pub fn planar(rgb: &[u8], width: usize, height: usize) -> Vec<f32> {
    let n = width * height;
    let mut out = vec![0f32; 3 * n];
    for i in 0..n {
        for c in 0..3 {
            out[c * n + i] = rgb[3 * i + c] as f32 / 255.0;
        }
    }
    out
}

/// A class for every pixel of a `width × height` image.
#[derive(Clone, Debug, PartialEq)]
pub struct Segmentation {
    pub width: usize,
    pub height: usize,
    pub classes: Vec<u8>,
}

impl Segmentation {
    /// Arg-max over `[1, 4, H, W]` logits.
    pub fn from_logits(logits: &[f32], width: usize, height: usize) -> Self {
        let n = width * height;
        assert_eq!(
            logits.len(),
            Class::COUNT * n,
            "logits for {width}×{height}"
        );
        let classes = (0..n)
            .map(|i| {
                let mut best = 0;
                for c in 1..Class::COUNT {
                    if logits[c * n + i] > logits[best * n + i] {
                        best = c;
                    }
                }
                best as u8
            })
            .collect();
        Segmentation {
            width,
            height,
            classes,
        }
    }

    pub fn is(&self, i: usize, class: Class) -> bool {
        self.classes[i] == class as u8
    }

    /// 4-connected components of the pixels `keep` accepts, largest first, each a list of
    /// pixel indices.
    pub fn components(&self, keep: impl Fn(u8) -> bool) -> Vec<Vec<usize>> {
        let (w, h) = (self.width, self.height);
        let mut seen = vec![false; w * h];
        let mut out = Vec::new();
        for start in 0..w * h {
            if seen[start] || !keep(self.classes[start]) {
                continue;
            }
            seen[start] = true;
            let mut stack = vec![start];
            let mut component = Vec::new();
            while let Some(i) = stack.pop() {
                component.push(i);
                let (x, y) = (i % w, i / w);
                let mut visit = |j: usize| {
                    if !seen[j] && keep(self.classes[j]) {
                        seen[j] = true;
                        stack.push(j);
                    }
                };
                if x > 0 {
                    visit(i - 1);
                }
                if x + 1 < w {
                    visit(i + 1);
                }
                if y > 0 {
                    visit(i - w);
                }
                if y + 1 < h {
                    visit(i + w);
                }
            }
            out.push(component);
        }
        out.sort_by_key(|c| std::cmp::Reverse(c.len()));
        out
    }

    /// The tool: the largest component of shaft and tip pixels, as (all its pixels, its tip
    /// pixels). Tip-coloured specks elsewhere (a highlight on a target) are not the tool.
    pub fn tool(&self) -> Option<(Vec<usize>, Vec<usize>)> {
        let tool = self
            .components(|c| c == Class::Tip as u8 || c == Class::Shaft as u8)
            .into_iter()
            .next()?;
        let tip = tool
            .iter()
            .copied()
            .filter(|&i| self.is(i, Class::Tip))
            .collect();
        Some((tool, tip))
    }

    /// The target masks, each matched to the board target whose centre projects nearest its
    /// centroid (within 30 px); components too small to be a target are dropped.
    pub fn targets(&self, calibration: &CameraCalibration) -> Vec<(TargetId, Vec<usize>)> {
        let mut out: Vec<(TargetId, Vec<usize>)> = Vec::new();
        for component in self.components(|c| c == Class::Target as u8) {
            if component.len() < 12 {
                continue;
            }
            let (cx, cy) = centroid(&component, self.width);
            let nearest = TargetId::all()
                .filter_map(|t| {
                    let (u, v, _) = calibration.project(&t.position())?;
                    Some((t, (u - cx).hypot(v - cy)))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((t, d)) = nearest
                && d < 30.0
            {
                match out.iter_mut().find(|(id, _)| *id == t) {
                    Some((_, pixels)) => pixels.extend(component),
                    None => out.push((t, component)),
                }
            }
        }
        out
    }
}

/// Centroid of pixel indices, in continuous pixel coordinates (centres at +0.5).
pub fn centroid(pixels: &[usize], width: usize) -> (f64, f64) {
    let n = pixels.len().max(1) as f64;
    let (sx, sy) = pixels.iter().fold((0.0, 0.0), |(sx, sy), &i| {
        (sx + (i % width) as f64, sy + (i / width) as f64)
    });
    (sx / n + 0.5, sy / n + 0.5)
}

/// How a tip position was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TipMethod {
    /// Depth image: the tip region's surface points, moved onto the shaft axis.
    Depth,
    /// Colour only: the tip region's ray met with the board plane (right when the tip is at
    /// a target, which is where the sim-to-real error is read).
    BoardPlane,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TipEstimate {
    pub world: Vector3<f64>,
    /// Where the tip region's centroid is in the image.
    pub pixel: (f64, f64),
    pub method: TipMethod,
}

/// The smallest tip region believed (pixels); fewer is noise or an occluded tip.
pub const MIN_TIP_PIXELS: usize = 4;

/// The tool tip in the world frame from the segmentation, the frame's depth (if any) and
/// the calibration. The shaft passes through the fulcrum (the world origin), which fixes the
/// direction in which the tip end lies beyond the tip region's centre.
pub fn locate_tip(
    seg: &Segmentation,
    frame: &Frame,
    calibration: &CameraCalibration,
) -> Option<TipEstimate> {
    let (_, tip) = seg.tool()?;
    if tip.len() < MIN_TIP_PIXELS {
        return None;
    }
    let pixel = centroid(&tip, seg.width);
    // Scale pixel positions if the frame was segmented at another size than calibrated.
    let (sx, sy) = (
        calibration.width as f64 / seg.width as f64,
        calibration.height as f64 / seg.height as f64,
    );
    let depth_at = |i: usize| -> Option<f64> {
        let depth = frame.depth_m.as_ref()?;
        let (x, y) = ((i % seg.width) as f64 + 0.5, (i / seg.width) as f64 + 0.5);
        let (fx, fy) = (
            (x * frame.width as f64 / seg.width as f64) as usize,
            (y * frame.height as f64 / seg.height as f64) as usize,
        );
        let d =
            *depth.get(fy.min(frame.height - 1) * frame.width + fx.min(frame.width - 1))? as f64;
        d.is_finite().then_some(d)
    };
    let mut depths: Vec<(usize, f64)> = tip
        .iter()
        .filter_map(|&i| Some((i, depth_at(i)?)))
        .collect();
    if depths.len() >= MIN_TIP_PIXELS {
        // Pixels mislabelled around the rim see the board behind the tool, farther away; a
        // small tip seen from afar can have more of those than of its own. So keep the near
        // cluster: from just before the 20th percentile to the depth the tip region can span.
        depths.sort_by(|a, b| a.1.total_cmp(&b.1));
        let near = depths[depths.len() / 5].1;
        let points: Vec<Vector3<f64>> = depths
            .iter()
            .filter(|(_, d)| *d > near - 2.0 * TOOL_RADIUS && *d < near + TIP_LENGTH)
            .map(|&(i, d)| {
                let (x, y) = ((i % seg.width) as f64 + 0.5, (i / seg.width) as f64 + 0.5);
                calibration.back_project(x * sx, y * sy, d)
            })
            .collect();
        let surface = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
        // The shaft runs from the fulcrum (the origin), so its axis is close to `surface`'s
        // direction. The visible half of a cylinder, sampled evenly across the image, lies on
        // average r·π/4 from the axis towards the camera, square to the axis.
        let axis = surface.normalize();
        let to_camera = calibration.eye() - surface;
        let towards_camera = (to_camera - to_camera.dot(&axis) * axis).normalize();
        let axis_point = surface - towards_camera * (TOOL_RADIUS * std::f64::consts::FRAC_PI_4);
        // The region is the last TIP_LENGTH of the shaft: its centre is half that from the end.
        let down_shaft = axis_point.normalize();
        let end = down_shaft * (axis_point.norm() + TIP_LENGTH / 2.0);
        return Some(TipEstimate {
            world: end,
            pixel,
            method: TipMethod::Depth,
        });
    }
    let on_board = calibration.on_plane(
        pixel.0 * sx,
        pixel.1 * sy,
        TARGET_PLANE_Z + TIP_LENGTH / 2.0,
    )?;
    Some(TipEstimate {
        world: on_board,
        pixel,
        method: TipMethod::BoardPlane,
    })
}

/// Per-target image distance (pixels) from the tip region to each visible target mask.
pub fn mask_distances(seg: &Segmentation, calibration: &CameraCalibration) -> Vec<(TargetId, f64)> {
    let Some((tool, tip)) = seg.tool() else {
        return Vec::new();
    };
    let w = seg.width;
    // The whole tool stands in for its tip when the tip region itself is hidden.
    let tip_pixels = if tip.is_empty() { tool } else { tip };
    seg.targets(calibration)
        .into_iter()
        .map(|(t, pixels)| {
            let d2 = tip_pixels
                .iter()
                .flat_map(|&a| pixels.iter().map(move |&b| (a, b)))
                .map(|(a, b)| {
                    let (dx, dy) = (
                        (a % w) as f64 - (b % w) as f64,
                        (a / w) as f64 - (b / w) as f64,
                    );
                    dx * dx + dy * dy
                })
                .fold(f64::INFINITY, f64::min);
            (t, d2.sqrt())
        })
        .collect()
}

/// Which target the trainee is heading for: each target's distance is followed over time and
/// extrapolated `horizon_s` ahead; the target nearest after that wins, provided the tool is
/// closing on it (faster than `min_approach`) or already within `near` of it. A tool at rest
/// between targets heads for none. Fed with mask distances (vision, pixels) or with the
/// forward-kinematics tip's distances (motion, metres), so the two can be shown side by side.
#[derive(Clone, Debug)]
pub struct Heading {
    pub horizon_s: f64,
    /// Distance units a second.
    pub min_approach: f64,
    pub near: f64,
    history: Vec<(f64, Vec<(TargetId, f64)>)>,
}

impl Heading {
    pub fn new(horizon_s: f64, min_approach: f64, near: f64) -> Self {
        Heading {
            horizon_s,
            min_approach,
            near,
            history: Vec::new(),
        }
    }

    /// For world distances (m): closing at 2 cm/s, or within 1 cm.
    pub fn for_motion(horizon_s: f64) -> Self {
        Self::new(horizon_s, 0.02, 0.01)
    }

    /// For image distances (px): closing at 15 px/s, or touching the target's mask.
    pub fn for_masks(horizon_s: f64) -> Self {
        Self::new(horizon_s, 15.0, 1.5)
    }

    /// Records distances at time `t_s` (keeps the last `horizon_s` of history).
    pub fn push(&mut self, t_s: f64, distances: Vec<(TargetId, f64)>) {
        self.history.push((t_s, distances));
        let keep_from = t_s - self.horizon_s;
        self.history.retain(|(t, _)| *t >= keep_from);
    }

    /// The target predicted nearest after the horizon, with that predicted distance.
    pub fn current(&self) -> Option<(TargetId, f64)> {
        let (t_now, now) = self.history.last()?;
        let (t_old, old) = self.history.first()?;
        let dt = t_now - t_old;
        now.iter()
            .filter_map(|&(target, d)| {
                let rate = match old.iter().find(|(t, _)| *t == target) {
                    Some((_, d_old)) if dt > 1e-6 => (d - d_old) / dt,
                    _ => 0.0,
                };
                let closing = -rate >= self.min_approach;
                (closing || d <= self.near)
                    .then_some((target, (d + rate * self.horizon_s).max(0.0)))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
    }
}

/// World distances from a tip position to every target (the motion-based heading's input).
pub fn world_distances(tip: &Vector3<f64>) -> Vec<(TargetId, f64)> {
    TargetId::all()
        .map(|t| (t, (t.position() - tip).norm()))
        .collect()
}

/// Intersection and union counts per class over many frames, and the IoU they give.
#[derive(Clone, Debug, Default)]
pub struct IouCounts {
    /// Indexed like [`IOU_CLASSES`].
    pub intersection: [u64; 4],
    pub union: [u64; 4],
}

/// The classes IoU is reported for: `tool` is shaft and tip together.
pub const IOU_CLASSES: [&str; 4] = ["tool", "shaft", "tip", "target"];

impl IouCounts {
    pub fn add(&mut self, predicted: &[u8], truth: &[u8]) {
        let members = |k: usize, c: u8| match k {
            0 => c == Class::Shaft as u8 || c == Class::Tip as u8,
            1 => c == Class::Shaft as u8,
            2 => c == Class::Tip as u8,
            _ => c == Class::Target as u8,
        };
        for (&p, &t) in predicted.iter().zip(truth) {
            for k in 0..4 {
                let (a, b) = (members(k, p), members(k, t));
                self.intersection[k] += (a && b) as u64;
                self.union[k] += (a || b) as u64;
            }
        }
    }

    pub fn iou(&self, k: usize) -> f64 {
        if self.union[k] == 0 {
            1.0
        } else {
            self.intersection[k] as f64 / self.union[k] as f64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Randomisation, SyntheticCamera};
    use twin::board::HOME;

    fn truth_segmentation(frame: &crate::LabelledFrame) -> Segmentation {
        Segmentation {
            width: frame.frame.width,
            height: frame.frame.height,
            classes: frame.classes.clone(),
        }
    }

    #[test]
    fn the_tip_from_true_masks_and_depth_is_within_a_millimetre() {
        let cal = CameraCalibration::board_camera();
        let mut cam = SyntheticCamera::new(cal.clone(), Randomisation::none(), 1);
        let mut rng = twin::noise::NoiseSource::new(4);
        let mut errors = Vec::new();
        for _ in 0..20 {
            let q = crate::random_tool_pose(&mut rng);
            let frame = cam.render(&q);
            if let Some(tip) = locate_tip(&truth_segmentation(&frame), &frame.frame, &cal) {
                assert_eq!(tip.method, TipMethod::Depth);
                errors.push((tip.world - frame.tip_world).norm());
            }
        }
        assert!(
            errors.len() >= 15,
            "tip seen in {} of 20 frames",
            errors.len()
        );
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        assert!(mean < 0.001, "mean error {:.2} mm", mean * 1e3);
        let _ = HOME;
    }

    #[test]
    fn targets_are_told_apart_and_the_heading_follows_the_motion() {
        let cal = CameraCalibration::board_camera();
        let mut cam = SyntheticCamera::new(cal.clone(), Randomisation::none(), 1);
        let frame = cam.render(&HOME);
        let seg = truth_segmentation(&frame);
        let found: Vec<TargetId> = seg.targets(&cal).into_iter().map(|(t, _)| t).collect();
        assert_eq!(found.len(), 12, "{found:?}");
        // Moving from home towards T2: the heading says T2 before the tip is closest to it.
        let goal = TargetId::new(2).unwrap().position();
        let start = twin::kinematics::forward(&HOME);
        let mut heading = Heading::for_motion(0.5);
        heading.push(0.0, world_distances(&start));
        heading.push(0.2, world_distances(&start));
        assert_eq!(heading.current(), None, "at rest between targets: none");
        for k in 0..6 {
            let p = start + (goal - start) * (k as f64 * 0.05);
            heading.push(0.3 + k as f64 * 0.05, world_distances(&p));
        }
        assert_eq!(heading.current().unwrap().0, TargetId::new(2).unwrap());
    }
}

/// Colours of the overlay: shaft blue, tip yellow, targets green.
pub const OVERLAY_COLOURS: [[u8; 3]; 4] = [[0, 0, 0], [40, 110, 255], [255, 220, 0], [0, 255, 60]];

/// `rgb` with the masks blended in (`alpha` of the mask colour), for the station's camera
/// panel and the report's samples.
pub fn overlay(rgb: &[u8], seg: &Segmentation, alpha: f32) -> Vec<u8> {
    let mut out = rgb.to_vec();
    for (i, &c) in seg.classes.iter().enumerate() {
        if c == Class::Background as u8 {
            continue;
        }
        let colour = OVERLAY_COLOURS[c as usize];
        for k in 0..3 {
            let v = &mut out[3 * i + k];
            *v = ((1.0 - alpha) * *v as f32 + alpha * colour[k] as f32).round() as u8;
        }
    }
    out
}
