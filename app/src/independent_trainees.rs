//! A second, independent trainee generator for the validity check (`station study validity`): nothing here is
//! shared with the experts the discriminator learned from or with the degradations it was
//! trained on. The experts move by one minimum-jerk reach with sinusoidal tremor; these
//! trainees move by **submovements with bell-shaped (Gaussian) speed profiles**: a primary
//! movement that lands off the target by a skill-dependent error, then corrective
//! submovements after pauses, each removing most of what is left; their tremor is
//! **band-limited noise** (a resonant second-order filter around 9 Hz driven by white
//! noise), not a sine; their wrist is held still or turns with a logistic profile.
//!
//! Skill `s` (0 novice … 1 expert-like) sets reaction time, movement times, landing error,
//! pauses and tremor, each worse in proportion to `1 − s`. A *time-matched* family keeps
//! every time fixed and varies only the landing error and the tremor: a score that merely
//! timed the trainee could not rank it.

use learning::scoring::Scorer;
use nalgebra::Vector3;
use serde::Serialize;
use twin::board::{HOME, TargetId};
use twin::kinematics::{forward, inverse};
use twin::noise::NoiseSource;

use crate::practice::{Rules, TrialResult, single_trial};
use crate::synthetic_trainees::spearman;

/// Sample period of the simulated hand (the rig's telemetry rate).
const PERIOD_S: f64 = 0.01;

/// The skill levels every task is tried at.
pub const LEVELS: [f64; 5] = [0.0, 0.25, 0.5, 0.75, 1.0];
/// Trials per level, task and wrist.
pub const SEEDS: u64 = 2;

/// What the wrist does.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WristStyle {
    Still,
    Turning,
}

/// Standard normal CDF (Abramowitz–Stegun 7.1.26 through erf), for the bell-shaped profile.
fn normal_cdf(x: f64) -> f64 {
    let z = x.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.327_591_1 * z);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let erf = 1.0 - poly * (-z * z).exp();
    if x >= 0.0 {
        0.5 * (1.0 + erf)
    } else {
        0.5 * (1.0 - erf)
    }
}

/// Progress 0 → 1 of a submovement of `duration` starting at `start`: a Gaussian speed
/// profile (σ = duration/6), rescaled to reach exactly 0 and 1 at its ends.
fn bell(t: f64, start: f64, duration: f64) -> f64 {
    let x = ((t - start) / duration).clamp(0.0, 1.0);
    let (lo, hi) = (normal_cdf(-3.0), normal_cdf(3.0));
    (normal_cdf(6.0 * x - 3.0) - lo) / (hi - lo)
}

/// One submovement: from where the previous ended, by `displacement`.
struct Submovement {
    start_s: f64,
    duration_s: f64,
    displacement: Vector3<f64>,
}

/// A trainee's plan for one target, and its tremor.
pub struct Attempt {
    origin: Vector3<f64>,
    moves: Vec<Submovement>,
    roll_turn: f64,
    roll_start_s: f64,
    roll_duration_s: f64,
    tremor: Vec<Vector3<f64>>,
}

impl Attempt {
    /// Skill `skill` on `target`; `time_matched` fixes every time at skill 0.5's.
    pub fn new(
        skill: f64,
        target: TargetId,
        wrist: WristStyle,
        time_matched: bool,
        rng: &mut NoiseSource,
    ) -> Attempt {
        let c = 1.0 - skill.clamp(0.0, 1.0);
        let timing = if time_matched { 0.5 } else { c };
        let origin = forward(&HOME);
        let goal = target.position();
        let reaction = 0.18 + 0.7 * timing + 0.03 * rng.gaussian().abs();
        let primary_s = 0.55 + 1.8 * timing;
        let pause_s = 0.1 + 0.4 * timing;
        let correction_s = 0.25 + 0.6 * timing;
        // The first landing: off by 1 mm for the best, 20 mm more for a novice.
        let angle = std::f64::consts::TAU * rng.uniform();
        let error = 0.001 + 0.020 * c * (0.6 + 0.4 * rng.uniform());
        let aim = goal + Vector3::new(angle.cos(), angle.sin(), 0.2 * rng.gaussian()) * error;
        let mut moves = vec![Submovement {
            start_s: reaction,
            duration_s: primary_s,
            displacement: aim - origin,
        }];
        // Corrections remove 85 % of what is left until within 1.2 mm of the centre.
        let mut at = aim;
        let mut t = reaction + primary_s;
        for _ in 0..5 {
            let left = goal - at;
            if left.norm() <= 0.0012 {
                break;
            }
            let step = if left.norm() < 0.004 {
                left * 0.9
            } else {
                left * 0.85
            };
            t += pause_s;
            moves.push(Submovement {
                start_s: t,
                duration_s: correction_s,
                displacement: step,
            });
            at += step;
            t += correction_s;
        }
        let roll_turn = match wrist {
            WristStyle::Still => 0.0,
            WristStyle::Turning => {
                let a = 0.3 + 0.3 * rng.uniform();
                if rng.uniform() < 0.5 { a } else { -a }
            }
        };
        // Band-limited tremor: x'' = −2ζω x' − ω² x + noise, at the hand's period, scaled to
        // an RMS of 0.15 mm (expert) to 1.6 mm (novice).
        let rms = 0.000_15 + 0.001_45 * c;
        let omega = std::f64::consts::TAU * (8.0 + 3.0 * rng.uniform());
        let zeta = 0.15;
        let n = (40.0 / PERIOD_S) as usize;
        let mut axes = [
            Vec::with_capacity(n),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
        ];
        for axis in &mut axes {
            let (mut x, mut v) = (0.0f64, 0.0f64);
            for _ in 0..n {
                let a =
                    -2.0 * zeta * omega * v - omega * omega * x + omega * omega * rng.gaussian();
                v += a * PERIOD_S;
                x += v * PERIOD_S;
                axis.push(x);
            }
            let measured = (axis.iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt();
            let scale = if measured > 0.0 { rms / measured } else { 0.0 };
            axis.iter_mut().for_each(|x| *x *= scale);
        }
        let tremor = (0..n)
            .map(|i| Vector3::new(axes[0][i], axes[1][i], 0.3 * axes[2][i]))
            .collect();
        Attempt {
            origin,
            moves,
            roll_turn,
            roll_start_s: reaction,
            roll_duration_s: primary_s,
            tremor,
        }
    }

    /// The tip at time `t` and the wrist's roll.
    pub fn at(&self, t: f64) -> (Vector3<f64>, f64) {
        let mut tip = self.origin;
        for m in &self.moves {
            tip += m.displacement * bell(t, m.start_s, m.duration_s);
        }
        let i = ((t / PERIOD_S) as usize).min(self.tremor.len() - 1);
        // The tremor grows in as the hand leaves rest.
        let engaged = ((t - self.roll_start_s) / 0.2).clamp(0.0, 1.0);
        tip += self.tremor[i] * engaged;
        let x =
            (t - self.roll_start_s - 0.5 * self.roll_duration_s) / (0.15 * self.roll_duration_s);
        let roll = HOME[3] + self.roll_turn / (1.0 + (-x).exp());
        (tip, roll)
    }
}

/// One scored trial of the independent generator.
#[derive(Clone, Debug, Serialize)]
pub struct IndependentTrial {
    pub task: String,
    pub skill: f64,
    pub wrist: WristStyle,
    pub time_matched: bool,
    pub d_w: f64,
    pub score: f64,
    pub time_s: f64,
    pub reached: bool,
}

/// ρ for D_w and for the eq. (6) score against skill.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Rho {
    pub d_w: f64,
    pub score: f64,
    pub trials: usize,
}

fn rho_of(trials: &[&IndependentTrial]) -> Rho {
    let skill: Vec<f64> = trials.iter().map(|t| t.skill).collect();
    let d_w: Vec<f64> = trials.iter().map(|t| t.d_w).collect();
    let score: Vec<f64> = trials.iter().map(|t| t.score).collect();
    Rho {
        d_w: spearman(&skill, &d_w),
        score: spearman(&skill, &score),
        trials: trials.len(),
    }
}

/// The whole check on the independent generator.
#[derive(Clone, Debug, Serialize)]
pub struct IndependentValidity {
    pub per_task: Vec<(String, Rho)>,
    pub overall: Rho,
    pub still_wrist: Rho,
    pub turning_wrist: Rho,
    /// With every time fixed (only landing error and tremor vary): ρ of D_w alone.
    pub time_matched: Rho,
    /// The lowest D_w of an expert-like trial (skill 1), per wrist, against the highest of
    /// any intermediate trial (0 < skill < 1), on the same task; the worst task's margin.
    pub expert_margin: f64,
    pub expert_margin_task: String,
    pub trials: Vec<IndependentTrial>,
}

fn trial(
    rules: &Rules,
    scorer: &Scorer,
    target: TargetId,
    skill: f64,
    wrist: WristStyle,
    time_matched: bool,
    seed: u64,
) -> IndependentTrial {
    let mut rng = NoiseSource::new(seed);
    let attempt = Attempt::new(skill, target, wrist, time_matched, &mut rng);
    let hand = |t: f64| {
        let (tip, roll) = attempt.at(t);
        inverse(&tip, roll).expect("the hand stays below the fulcrum")
    };
    let r: Option<TrialResult> = single_trial(rules, target, scorer, PERIOD_S, hand);
    let r = r.expect("every trial ends, by the time-out at the latest");
    IndependentTrial {
        task: target.to_string(),
        skill,
        wrist,
        time_matched,
        d_w: r.d_w.unwrap_or(0.0),
        score: r.score,
        time_s: r.time_s,
        reached: r.outcome == crate::practice::Outcome::Reached,
    }
}

/// Every task at every level with both wrists, and the time-matched family.
pub fn validity(rules: &Rules, scorer: &Scorer) -> IndependentValidity {
    let mut trials = Vec::new();
    for target in TargetId::all() {
        for (li, &skill) in LEVELS.iter().enumerate() {
            for (wi, wrist) in [WristStyle::Still, WristStyle::Turning]
                .into_iter()
                .enumerate()
            {
                for k in 0..SEEDS {
                    let seed = 0x1D_E9
                        ^ ((target.index() as u64) << 24)
                        ^ ((li as u64) << 16)
                        ^ ((wi as u64) << 8)
                        ^ k;
                    trials.push(trial(rules, scorer, target, skill, wrist, false, seed));
                    trials.push(trial(
                        rules,
                        scorer,
                        target,
                        skill,
                        wrist,
                        true,
                        seed ^ 0x7E,
                    ));
                }
            }
        }
    }
    let graded: Vec<&IndependentTrial> = trials.iter().filter(|t| !t.time_matched).collect();
    let per_task = TargetId::all()
        .map(|target| {
            let task = target.to_string();
            let of: Vec<&IndependentTrial> =
                graded.iter().copied().filter(|t| t.task == task).collect();
            (task, rho_of(&of))
        })
        .collect();
    let wrist = |w: WristStyle| {
        rho_of(
            &graded
                .iter()
                .copied()
                .filter(|t| t.wrist == w)
                .collect::<Vec<_>>(),
        )
    };
    let (mut margin, mut margin_task) = (f64::INFINITY, String::new());
    for target in TargetId::all() {
        let task = target.to_string();
        let on: Vec<&IndependentTrial> =
            graded.iter().copied().filter(|t| t.task == task).collect();
        let expert_low = on
            .iter()
            .filter(|t| t.skill >= 1.0)
            .map(|t| t.d_w)
            .fold(f64::INFINITY, f64::min);
        let middle_high = on
            .iter()
            .filter(|t| t.skill > 0.0 && t.skill < 1.0)
            .map(|t| t.d_w)
            .fold(f64::NEG_INFINITY, f64::max);
        if expert_low - middle_high < margin {
            margin = expert_low - middle_high;
            margin_task = task;
        }
    }
    IndependentValidity {
        per_task,
        overall: rho_of(&graded),
        still_wrist: wrist(WristStyle::Still),
        turning_wrist: wrist(WristStyle::Turning),
        time_matched: rho_of(&trials.iter().filter(|t| t.time_matched).collect::<Vec<_>>()),
        expert_margin: margin,
        expert_margin_task: margin_task,
        trials,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bell_profile_starts_and_ends_at_rest_and_is_not_minimum_jerk() {
        assert_eq!(bell(0.0, 0.0, 1.0), 0.0);
        assert!((bell(1.0, 0.0, 1.0) - 1.0).abs() < 1e-12);
        assert!((bell(0.5, 0.0, 1.0) - 0.5).abs() < 1e-9);
        // Minimum jerk at a quarter of the way is 0.1035; the Gaussian profile is slower there.
        let q = bell(0.25, 0.0, 1.0);
        assert!(q < 0.08, "{q}");
    }

    #[test]
    fn a_novice_lands_off_and_corrects_and_shakes_more_than_an_expert() {
        let target = TargetId::new(4).unwrap();
        let mut rng = NoiseSource::new(3);
        let novice = Attempt::new(0.0, target, WristStyle::Still, false, &mut rng);
        let expert = Attempt::new(1.0, target, WristStyle::Turning, false, &mut rng);
        assert!(
            novice.moves.len() >= 3,
            "corrections: {}",
            novice.moves.len()
        );
        assert_eq!(expert.moves.len(), 1, "the expert lands within 1.2 mm");
        let rms = |a: &Attempt| {
            (a.tremor.iter().map(|v| v.norm_squared()).sum::<f64>() / a.tremor.len() as f64).sqrt()
        };
        assert!(rms(&novice) > 5.0 * rms(&expert));
        // The turning wrist ends turned; the still one never moves.
        assert!(expert.at(10.0).1.abs() > 0.29);
        assert_eq!(novice.at(10.0).1, HOME[3]);
        // Both end near the target.
        for a in [&novice, &expert] {
            assert!((a.at(20.0).0 - target.position()).norm() < 0.006);
        }
    }

    /// The validity gate, on the shipped bundle: ρ ≥ 0.9 for D_w and the eq. (6) score on every
    /// task, overall and per wrist; experts of both wrists above every intermediate trainee.
    #[test]
    fn the_shipped_discriminator_ranks_trainees_it_never_saw_by_skill() {
        let scorer = crate::models::shipped_scorer();
        let v = validity(&Rules::default(), &scorer);
        for (task, r) in &v.per_task {
            eprintln!("{task}: rho D_w {:.3}, score {:.3}", r.d_w, r.score);
        }
        eprintln!(
            "all {:.3}/{:.3}; still {:.3}/{:.3}; turning {:.3}/{:.3}; time-matched D_w {:.3}; expert margin {:+.3} ({})",
            v.overall.d_w,
            v.overall.score,
            v.still_wrist.d_w,
            v.still_wrist.score,
            v.turning_wrist.d_w,
            v.turning_wrist.score,
            v.time_matched.d_w,
            v.expert_margin,
            v.expert_margin_task
        );
        for (task, r) in &v.per_task {
            assert!(r.d_w >= 0.9 && r.score >= 0.9, "{task}: {r:?}");
        }
        for r in [v.overall, v.still_wrist, v.turning_wrist] {
            assert!(r.d_w >= 0.9 && r.score >= 0.9, "{r:?}");
        }
        assert!(
            v.expert_margin > 0.0,
            "an intermediate trainee above an expert on {}",
            v.expert_margin_task
        );
    }
}
