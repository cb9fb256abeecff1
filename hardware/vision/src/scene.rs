//! The geometry the synthetic camera renders: the board, the twelve targets and the tool.
//! Sizes are those of our station's board and instrument; positions come from the spec
//! (targets, §2) and the joints (tool, §1).

use nalgebra::Vector3;

use twin::board::{TARGET_PLANE_Z, TargetId};
use twin::joints::{Joint, JointVector};
use twin::kinematics::{forward, shaft_direction};

/// Target discs: 30 mm across, 2 mm thick, top face in the target plane.
pub const TARGET_RADIUS: f64 = 0.015;
pub const TARGET_THICKNESS: f64 = 0.002;
pub const BOARD_TOP_Z: f64 = TARGET_PLANE_Z - TARGET_THICKNESS;
/// The board is a 50 cm square around the fulcrum's axis.
pub const BOARD_HALF_SIDE: f64 = 0.25;
/// The instrument: a 10 mm shaft whose last 12 mm is the (metal) jaw, the "tip region".
pub const TOOL_RADIUS: f64 = 0.005;
pub const TIP_LENGTH: f64 = 0.012;
/// Shaft length drawn from the tip (well past the fulcrum, out of view).
pub const TOOL_LENGTH: f64 = 0.50;

/// What a ray hit first.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Surface {
    Background,
    Board,
    Target(TargetId),
    Shaft,
    Tip,
}

#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub t: f64,
    pub point: Vector3<f64>,
    pub normal: Vector3<f64>,
    pub surface: Surface,
    /// Position along the tool axis from the tip (m), for tool hits; the roll marking uses it.
    pub axial: f64,
}

/// The tool placed by the joints.
#[derive(Clone, Copy, Debug)]
pub struct ToolPose {
    pub tip: Vector3<f64>,
    /// Unit vector from the tip up the shaft (towards the fulcrum).
    pub up_shaft: Vector3<f64>,
    pub roll: f64,
}

impl ToolPose {
    pub fn from_joints(q: &JointVector) -> Self {
        ToolPose {
            tip: forward(q),
            up_shaft: -shaft_direction(q[Joint::Pitch.index()], q[Joint::Yaw.index()]),
            roll: q[Joint::Roll.index()],
        }
    }
}

/// Ray against a finite cylinder from `base` along unit `axis` for `length`, with end caps.
/// Returns (t, normal, axial position).
fn hit_cylinder(
    origin: &Vector3<f64>,
    dir: &Vector3<f64>,
    base: &Vector3<f64>,
    axis: &Vector3<f64>,
    length: f64,
    radius: f64,
) -> Option<(f64, Vector3<f64>, f64)> {
    let w = origin - base;
    let (wa, da) = (w.dot(axis), dir.dot(axis));
    let w_perp = w - wa * axis;
    let d_perp = dir - da * axis;
    let a = d_perp.norm_squared();
    let b = 2.0 * w_perp.dot(&d_perp);
    let c = w_perp.norm_squared() - radius * radius;
    let mut best: Option<(f64, Vector3<f64>, f64)> = None;
    let mut consider = |t: f64, n: Vector3<f64>, s: f64| {
        if t > 1e-9 && best.is_none_or(|(bt, _, _)| t < bt) {
            best = Some((t, n, s));
        }
    };
    if a > 1e-18 {
        let disc = b * b - 4.0 * a * c;
        if disc >= 0.0 {
            let sq = disc.sqrt();
            for t in [(-b - sq) / (2.0 * a), (-b + sq) / (2.0 * a)] {
                let s = wa + t * da;
                if (0.0..=length).contains(&s) {
                    let n = (w_perp + t * d_perp) / radius;
                    consider(t, n, s);
                }
            }
        }
    }
    if da.abs() > 1e-12 {
        for (s, n) in [(0.0, -axis), (length, *axis)] {
            let t = (s - wa) / da;
            let radial = (w + t * dir) - s * axis;
            if radial.norm_squared() <= radius * radius {
                consider(t, n, s);
            }
        }
    }
    best
}

/// The first surface along the ray.
pub fn cast(origin: &Vector3<f64>, dir: &Vector3<f64>, tool: Option<&ToolPose>) -> Hit {
    let mut best = Hit {
        t: f64::INFINITY,
        point: origin + dir,
        normal: -dir,
        surface: Surface::Background,
        axial: 0.0,
    };
    if dir.z.abs() > 1e-12 {
        let t = (BOARD_TOP_Z - origin.z) / dir.z;
        let p = origin + t * dir;
        if t > 0.0 && p.x.abs() <= BOARD_HALF_SIDE && p.y.abs() <= BOARD_HALF_SIDE {
            best = Hit {
                t,
                point: p,
                normal: Vector3::z(),
                surface: Surface::Board,
                axial: 0.0,
            };
        }
    }
    // Only targets under the ray's crossing of the target layer can be hit: a cheap 2-D test
    // before the cylinder test (the renderer casts five rays a pixel).
    let layer = (dir.z.abs() > 1e-12).then(|| {
        let t = (TARGET_PLANE_Z - origin.z) / dir.z;
        origin + t * dir
    });
    for target in TargetId::all() {
        let c = target.position();
        if let Some(p) = layer
            && (p.x - c.x).powi(2) + (p.y - c.y).powi(2) > (TARGET_RADIUS + 0.01).powi(2)
        {
            continue;
        }
        let base = Vector3::new(c.x, c.y, BOARD_TOP_Z);
        if let Some((t, n, _)) = hit_cylinder(
            origin,
            dir,
            &base,
            &Vector3::z(),
            TARGET_THICKNESS,
            TARGET_RADIUS,
        ) && t < best.t
        {
            best = Hit {
                t,
                point: origin + t * dir,
                normal: n,
                surface: Surface::Target(target),
                axial: 0.0,
            };
        }
    }
    if let Some(tool) = tool
        && let Some(hit) = cast_tool(origin, dir, tool)
        && hit.t < best.t
    {
        best = hit;
    }
    best
}

/// The ray against the tool alone (also the shadow test).
pub fn cast_tool(origin: &Vector3<f64>, dir: &Vector3<f64>, tool: &ToolPose) -> Option<Hit> {
    hit_cylinder(
        origin,
        dir,
        &tool.tip,
        &tool.up_shaft,
        TOOL_LENGTH,
        TOOL_RADIUS,
    )
    .map(|(t, n, s)| Hit {
        t,
        point: origin + t * dir,
        normal: n,
        surface: if s < TIP_LENGTH {
            Surface::Tip
        } else {
            Surface::Shaft
        },
        axial: s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ray_down_the_axis_hits_the_tip_cap_then_the_board() {
        let tool = ToolPose::from_joints(&twin::board::HOME);
        let origin = Vector3::new(0.0, 0.0, -0.1);
        let hit = cast(&origin, &-Vector3::z(), Some(&tool));
        // Inside the shaft the first face out is the tip cap at z = -0.28.
        assert_eq!(hit.surface, Surface::Tip);
        assert!((hit.point.z + 0.28).abs() < 1e-9);
        let hit = cast(&Vector3::new(0.02, 0.0, -0.1), &-Vector3::z(), Some(&tool));
        assert_eq!(hit.surface, Surface::Board);
        assert!((hit.point.z - BOARD_TOP_Z).abs() < 1e-12);
        let t0 = TargetId::new(0).unwrap().position();
        let hit = cast(&Vector3::new(t0.x, t0.y, -0.1), &-Vector3::z(), Some(&tool));
        assert_eq!(hit.surface, Surface::Target(TargetId::new(0).unwrap()));
        assert!((hit.point.z - TARGET_PLANE_Z).abs() < 1e-12);
    }

    #[test]
    fn a_sideways_ray_meets_the_shaft_surface() {
        let tool = ToolPose::from_joints(&twin::board::HOME);
        let hit = cast_tool(&Vector3::new(-0.1, 0.0, -0.2), &Vector3::x(), &tool).unwrap();
        assert_eq!(hit.surface, Surface::Shaft);
        assert!((hit.point.x + TOOL_RADIUS).abs() < 1e-12);
        let hit = cast_tool(&Vector3::new(-0.1, 0.0, -0.275), &Vector3::x(), &tool).unwrap();
        assert_eq!(hit.surface, Surface::Tip);
    }
}
