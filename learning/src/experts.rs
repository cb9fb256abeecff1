//! Synthetic experts (learning.md "Baselines"). The paper's expert recordings are not
//! available, so these are **synthetic**: generated hand motions, plainly labelled, never
//! passed off as human data. Real recordings come from the rig (`rig record`).
//!
//! A demonstration is a reference hand path (a minimum-jerk reach after a reaction time, with
//! the style's curvature, overshoot and physiological tremor, and a relaxed-wrist roll
//! pattern) tracked through the servo model by a proportional "hand" that corrects towards it
//! every control period, so the recorded joints carry the rig's dynamics like a real recording.

use nalgebra::Vector3;
use twin::board::{CONTROL_PERIOD, EPISODE_STEPS, HOME, TargetId};
use twin::joints::JointVector;
use twin::kinematics::{forward, inverse};
use twin::noise::NoiseSource;

use crate::env::{EnvConfig, Episode, evaluate, velocity_to_action};

/// Demonstrations per expert and task (paper §IV-B).
pub const DEMOS_PER_EXPERT: usize = 5;

/// The two synthetic expert styles.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum ExpertStyle {
    /// Unhurried: a late start, a slow bowed reach that lands softly, the wrist turning the
    /// handle steadily with the reach and holding.
    Steady,
    /// Brisk: an early, fast reach that overshoots a little and corrects, the wrist rolling out
    /// and back during the move.
    Brisk,
}

impl ExpertStyle {
    pub const ALL: [ExpertStyle; 2] = [ExpertStyle::Steady, ExpertStyle::Brisk];

    /// The label every file and table carries.
    pub fn label(self) -> &'static str {
        match self {
            ExpertStyle::Steady => "synthetic-expert-steady",
            ExpertStyle::Brisk => "synthetic-expert-brisk",
        }
    }
}

/// Parameters of one demonstration, drawn per demo around the style's means.
#[derive(Clone, Debug)]
pub(crate) struct Gesture {
    pub(crate) reaction_s: f64,
    pub(crate) duration_s: f64,
    /// Sideways bow of the path at mid-reach, metres (signed).
    pub(crate) bow: f64,
    /// Overshoot past the target along the reach direction, fraction of the distance.
    pub(crate) overshoot: f64,
    /// Where the hand settles relative to the target centre (it never lands exactly).
    pub(crate) landing_offset: Vector3<f64>,
    pub(crate) tremor_amplitude: f64,
    pub(crate) tremor_hz: f64,
    pub(crate) tremor_phase: [f64; 3],
    pub(crate) roll_amplitude: f64,
    /// Proportional correction of the hand towards its intention per period (0..1].
    pub(crate) hand_gain: f64,
}

impl Gesture {
    pub(crate) fn draw(style: ExpertStyle, rng: &mut NoiseSource) -> Gesture {
        let mut n = |mean: f64, sd: f64| mean + sd * rng.gaussian();
        let (reaction, duration, bow, overshoot, landing, roll) = match style {
            ExpertStyle::Steady => (
                n(0.30, 0.04),
                n(1.15, 0.08),
                n(0.006, 0.002),
                0.0,
                1.1e-3,
                n(0.35, 0.04),
            ),
            ExpertStyle::Brisk => (
                n(0.20, 0.03),
                n(0.75, 0.06),
                n(-0.003, 0.002),
                n(0.06, 0.015),
                1.4e-3,
                n(0.55, 0.05),
            ),
        };
        let dir = n(0.0, std::f64::consts::PI);
        let landing_offset = Vector3::new(landing * dir.cos(), landing * dir.sin(), 0.0);
        Gesture {
            reaction_s: reaction.max(0.12),
            duration_s: duration.max(0.5),
            bow,
            overshoot: overshoot.max(0.0),
            landing_offset,
            tremor_amplitude: n(0.25e-3, 0.05e-3).abs(),
            tremor_hz: n(9.0, 1.0),
            tremor_phase: [n(0.0, 3.0), n(0.0, 3.0), n(0.0, 3.0)],
            roll_amplitude: roll,
            hand_gain: match style {
                ExpertStyle::Steady => 0.7,
                ExpertStyle::Brisk => 0.9,
            },
        }
    }
}

/// Minimum-jerk progress 0 → 1 over `s ∈ [0, 1]`.
pub(crate) fn min_jerk(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}

/// The hand's intended joints at time `t`.
pub(crate) fn intention(style: ExpertStyle, g: &Gesture, target: TargetId, t: f64) -> JointVector {
    let start = forward(&HOME);
    let goal = target.position() + g.landing_offset;
    let reach = goal - start;
    let across = Vector3::z().cross(&reach).normalize();
    let s = ((t - g.reaction_s) / g.duration_s).clamp(0.0, 1.0);
    // Overshoot: go past the goal by `overshoot` in the first 70 % and come back.
    let along = match style {
        ExpertStyle::Steady => min_jerk(s),
        ExpertStyle::Brisk => {
            if s < 0.7 {
                (1.0 + g.overshoot) * min_jerk(s / 0.7)
            } else {
                1.0 + g.overshoot - g.overshoot * min_jerk((s - 0.7) / 0.3)
            }
        }
    };
    let bow = g.bow * (std::f64::consts::PI * s).sin();
    let tremor = Vector3::from_fn(|i, _| {
        g.tremor_amplitude * (std::f64::consts::TAU * g.tremor_hz * t + g.tremor_phase[i]).sin()
    });
    let tip = start + reach * along + across * bow + tremor;
    let roll = match style {
        ExpertStyle::Steady => g.roll_amplitude * min_jerk(s),
        ExpertStyle::Brisk => g.roll_amplitude * (std::f64::consts::PI * s).sin(),
    };
    inverse(&tip, roll).expect("the reach stays below the fulcrum")
}

/// One synthetic demonstration, executed through the servo model.
#[derive(Clone, Debug)]
pub struct Demonstration {
    pub style: ExpertStyle,
    pub index: usize,
    pub episode: Episode,
}

/// Demonstration `index` of `style` on `config`'s task.
pub fn demonstrate(config: &EnvConfig, style: ExpertStyle, index: usize) -> Demonstration {
    let seed = (config.target.index() as u64) << 32
        | (matches!(style, ExpertStyle::Brisk) as u64) << 16
        | index as u64;
    let mut rng = NoiseSource::new(seed ^ 0xE4_9E27);
    let gesture = Gesture::draw(style, &mut rng);
    let target = config.target;
    let episode = evaluate(config, |obs, step| {
        let q: JointVector = std::array::from_fn(|j| obs[j] as f64);
        let next = intention(style, &gesture, target, (step + 1) as f64 * CONTROL_PERIOD);
        let u: JointVector =
            std::array::from_fn(|j| gesture.hand_gain * (next[j] - q[j]) / CONTROL_PERIOD);
        velocity_to_action(&u)
    });
    Demonstration {
        style,
        index,
        episode,
    }
}

/// Both experts' five demonstrations of the task.
pub fn demonstrations(config: &EnvConfig) -> Vec<Demonstration> {
    ExpertStyle::ALL
        .into_iter()
        .flat_map(|style| (0..DEMOS_PER_EXPERT).map(move |i| (style, i)))
        .map(|(style, i)| demonstrate(config, style, i))
        .collect()
}

/// Checks the demonstration rules: every sample in the workspace, the end within 1 cm.
pub fn check(demo: &Demonstration) -> Result<(), String> {
    for (i, q) in demo.episode.positions.iter().enumerate() {
        if !twin::kinematics::in_workspace(q) {
            return Err(format!("sample {i} leaves the workspace: {q:?}"));
        }
    }
    if demo.episode.positions.len() != EPISODE_STEPS + 1 || demo.episode.final_distance > 0.01 {
        return Err(format!(
            "ends {:.1} mm from the target",
            demo.episode.final_distance * 1e3
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    use twin::actuator::ActuatorModel;

    #[test]
    fn every_demo_stays_in_the_workspace_and_ends_within_a_centimetre() {
        let model = twin::true_model::default_true_model();
        for target in TargetId::all() {
            let config = EnvConfig::nominal(model.clone(), target);
            let demos = demonstrations(&config);
            assert_eq!(demos.len(), 10);
            for d in &demos {
                check(d)
                    .unwrap_or_else(|e| panic!("{target} {} #{}: {e}", d.style.label(), d.index));
            }
        }
    }

    #[test]
    fn the_two_styles_differ_and_each_demo_is_reproducible() {
        let config = EnvConfig::nominal(ActuatorModel::nominal(), TargetId::new(2).unwrap());
        let a = demonstrate(&config, ExpertStyle::Steady, 0);
        let again = demonstrate(&config, ExpertStyle::Steady, 0);
        assert_eq!(a.episode.positions, again.episode.positions);
        let b = demonstrate(&config, ExpertStyle::Brisk, 0);
        // Brisk starts sooner: after 0.25 s it has moved further.
        let moved = |d: &Demonstration| (forward(&d.episode.positions[6]) - forward(&HOME)).norm();
        assert!(moved(&b) > moved(&a), "{} {}", moved(&b), moved(&a));
        // The steady wrist ends turned; the brisk one comes back.
        let roll_end = |d: &Demonstration| d.episode.positions.last().unwrap()[3];
        assert!(
            roll_end(&a) > 0.2 && roll_end(&b).abs() < 0.1,
            "{} {}",
            roll_end(&a),
            roll_end(&b)
        );
    }
}
