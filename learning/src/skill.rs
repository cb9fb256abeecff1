//! The live score's discriminator, trained to mean *skill*.
//!
//! GAIL's own discriminator ([`crate::gail`]) learns to tell the demonstrations from the
//! generators; as a trainee's score it measured resemblance to one generator's style: an
//! expert whose wrist turned differently scored below a slow trainee who held it still. The
//! station's D_w is therefore a second discriminator of the same shape (Fig. 4), trained after
//! GAIL on what an instructor grades, top to bottom:
//!
//! 1. **Expert trials of more than one wrist**: both synthetic experts' gestures, each with the
//!    style's own roll, a still wrist and a wrist turning either way; label 1.
//! 2. **Graded degradations of the same gestures** ([`Degradation`]): later, slower,
//!    overshooting, landing off and correcting, shaking, alone or together, each with a
//!    severity in 0..1; label = the product of `1 − severity` over what was degraded. A
//!    soft label is the trick that makes D graded: with 0/1 labels every degradation would be
//!    pushed to the same 0 and the middle of the skill range would not rank.
//! 3. **What no trainee should be rewarded for**: PPO's uncorrected reaches (an arbitrary
//!    roll) and a hand left at home; label 0.
//!
//! Every reach is a whole *trial* as the station scores it, sampled at the control period
//! from the start until the tip has stayed within 3 mm of the target for 0.5 s (or 8 s): a
//! slow trainee's pairs after the 2 s episode (time feature 0) are in the training data too.
//! The loss is the binary cross-entropy with those soft labels, per pair, from the logits.
//! The trainees the validity check scores come from another motion model
//! (`station study validity`), never from these.

use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use burn::tensor::activation::log_sigmoid;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use twin::board::{CONTROL_PERIOD, HOME, TargetId};
use twin::joints::JointVector;
use twin::kinematics::{forward, inverse};
use twin::noise::NoiseSource;

use crate::env::{ACT_DIM, OBS_DIM, Pair};
use crate::experts::{ExpertStyle, Gesture, intention, min_jerk};
use crate::gail::{Discriminator, transitions_of};
use crate::nets::{DiscriminatorNet, matrix, training_device};
use burn::module::Param;
use burn::nn::Linear;

/// How much worse than the expert's gesture a reach is, per kind, each 0 (not) … 1 (badly).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Degradation {
    /// Reacts later: up to 0.9 s more before moving.
    pub late: f64,
    /// Moves slower: up to 3.5× the movement time.
    pub slow: f64,
    /// Overshoots: up to 35 % of the distance past the target and back.
    pub overshoot: f64,
    /// Lands off the target (up to 25 mm) and corrects after a pause.
    pub off_target: f64,
    /// Shakes: up to 2.5 mm of tremor at the tip.
    pub tremor: f64,
}

impl Degradation {
    pub const NONE: Degradation = Degradation {
        late: 0.0,
        slow: 0.0,
        overshoot: 0.0,
        off_target: 0.0,
        tremor: 0.0,
    };

    /// The training label: 1 for the expert's own gesture, falling with every degradation.
    pub fn quality(&self) -> f64 {
        [
            self.late,
            self.slow,
            self.overshoot,
            self.off_target,
            self.tremor,
        ]
        .iter()
        .map(|s| 1.0 - s.clamp(0.0, 1.0))
        .product()
    }

    /// One to five kinds at random (a novice is worse in every way at once), each of a
    /// random severity.
    pub fn draw(rng: &mut NoiseSource) -> Degradation {
        let mut d = Degradation::NONE;
        let kinds = 1 + (rng.next_u64() % 5) as usize;
        for _ in 0..kinds {
            let s = 0.1 + 0.9 * rng.uniform();
            match rng.next_u64() % 5 {
                0 => d.late = s,
                1 => d.slow = s,
                2 => d.overshoot = s,
                3 => d.off_target = s,
                _ => d.tremor = s,
            }
        }
        d
    }
}

/// What the wrist does during the reach.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Wrist {
    /// The expert style's own roll pattern.
    Style,
    /// Held still at the home roll.
    Still,
    /// Turning smoothly by this many radians through the reach.
    Turning(f64),
}

/// How long a trial may last here at most (a trainee who never holds still on the target).
pub const TRIAL_CAP_S: f64 = 8.0;
/// The station's default rule: within this distance…
const REACH_RADIUS_M: f64 = 0.003;
/// …for this long ends the trial.
const HOLD_S: f64 = 0.5;

/// A trial of `style`'s gesture `seed` on `target` at `pace` (its reaction and movement
/// times scaled by it: experts differ in tempo), degraded by `d`, with `wrist`: the joints at
/// every control period from the start to the end of the trial.
pub fn expert_trial(
    style: ExpertStyle,
    target: TargetId,
    seed: u64,
    pace: f64,
    d: &Degradation,
    wrist: Wrist,
) -> Vec<JointVector> {
    let mut rng = NoiseSource::new(seed ^ 0x5C111);
    let mut g = Gesture::draw(style, &mut rng);
    g.reaction_s *= pace;
    g.duration_s *= pace;
    g.reaction_s += 0.9 * d.late;
    g.duration_s *= 1.0 + 2.5 * d.slow;
    g.tremor_amplitude += 2.5e-3 * d.tremor;
    let start = forward(&HOME);
    let reach = target.position() - start;
    let angle = std::f64::consts::TAU * rng.uniform();
    let miss =
        Vector3::new(angle.cos(), angle.sin(), 0.3 * rng.gaussian()) * (0.025 * d.off_target);
    let arrive_s = g.reaction_s + g.duration_s;
    let pause_s = 0.15 + 0.5 * d.off_target;
    let correct_s = 0.3 + 0.9 * d.off_target;
    let hold_samples = (HOLD_S / CONTROL_PERIOD).round() as usize;
    let mut positions = Vec::new();
    let mut inside = 0usize;
    for k in 0.. {
        let t = k as f64 * CONTROL_PERIOD;
        let q = intention(style, &g, target, t);
        let s = ((t - g.reaction_s) / g.duration_s).clamp(0.0, 1.0);
        // Past the target along the reach and back, peaking at mid-reach's end.
        let overshoot = reach * (0.35 * d.overshoot) * (std::f64::consts::PI * s).sin().powi(2);
        // The first landing misses by `miss`; a corrective movement removes it after a pause.
        let off = miss * min_jerk(s) * (1.0 - min_jerk((t - arrive_s - pause_s) / correct_s));
        let roll = match wrist {
            Wrist::Style => q[3],
            Wrist::Still => HOME[3],
            Wrist::Turning(amount) => HOME[3] + amount * min_jerk(s),
        };
        let tip = forward(&q) + overshoot + off;
        let q = inverse(&tip, roll).unwrap_or(q);
        positions.push(q);
        inside = if (forward(&q) - target.position()).norm() <= REACH_RADIUS_M {
            inside + 1
        } else {
            0
        };
        if inside > hold_samples || t >= TRIAL_CAP_S {
            break;
        }
    }
    positions
}

/// One reach of the training set and its label.
#[derive(Clone, Debug)]
pub struct LabelledReach {
    pub target: TargetId,
    pub positions: Vec<JointVector>,
    /// 1 = an expert's, 0 = nothing to reward.
    pub quality: f64,
}

/// The training set's size.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SkillConfig {
    /// Gestures per expert style and task; each is a trial with the style's wrist, a still
    /// one and a turning one.
    pub gestures_per_style: usize,
    /// Degraded trials per task.
    pub degraded_per_task: usize,
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
}

impl Default for SkillConfig {
    fn default() -> Self {
        SkillConfig {
            // 8 left a turning-wrist expert below a skill-0.75 trainee on one task when
            // PPO's reaches (label 0) changed; 16 (with weight averaging) cleared every task.
            gestures_per_style: 16,
            degraded_per_task: 120,
            steps: 8000,
            batch: 512,
            lr: 1e-3,
        }
    }
}

/// Expert trials (four wrists each) and graded degradations on every target in `tasks`.
/// Gesture seeds start at 1000, away from the demonstrations' and the held-out experts'.
///
/// Trick: every trial, expert or degraded, draws its own tempo (0.65–1.15 of the style's) and
/// its own wrist (the style's pattern, still, or a turn of 0.15–0.8 rad either way). Experts
/// differ in both; a discriminator that saw one tempo and one wrist per style learned those,
/// and rated a quick expert with a turning wrist below a slow trainee.
pub fn training_reaches(tasks: &[TargetId], config: &SkillConfig, seed: u64) -> Vec<LabelledReach> {
    let mut rng = NoiseSource::new(seed ^ 0x5C11_5E7);
    let mut out = Vec::new();
    // A turn of 0.15–0.8 rad either way, through the reach.
    let turn = |rng: &mut NoiseSource| {
        let a = 0.15 + 0.65 * rng.uniform();
        Wrist::Turning(if rng.uniform() < 0.5 { a } else { -a })
    };
    let pace = |rng: &mut NoiseSource| 0.65 + 0.5 * rng.uniform();
    for &target in tasks {
        let mut gesture = 1000u64 + ((target.index() as u64) << 20);
        for style in ExpertStyle::ALL {
            for _ in 0..config.gestures_per_style {
                gesture += 1;
                let wrists = [Wrist::Style, Wrist::Still, turn(&mut rng), turn(&mut rng)];
                for wrist in wrists {
                    out.push(LabelledReach {
                        target,
                        positions: expert_trial(
                            style,
                            target,
                            gesture,
                            pace(&mut rng),
                            &Degradation::NONE,
                            wrist,
                        ),
                        quality: 1.0,
                    });
                }
            }
        }
        for k in 0..config.degraded_per_task {
            gesture += 1;
            let style = ExpertStyle::ALL[k % 2];
            let d = Degradation::draw(&mut rng);
            let wrist = match rng.next_u64() % 3 {
                0 => Wrist::Style,
                1 => Wrist::Still,
                _ => turn(&mut rng),
            };
            out.push(LabelledReach {
                target,
                positions: expert_trial(style, target, gesture, pace(&mut rng), &d, wrist),
                quality: d.quality(),
            });
        }
        // A hand left at home for a trial's length.
        out.push(LabelledReach {
            target,
            positions: vec![HOME; (3.0 / CONTROL_PERIOD) as usize],
            quality: 0.0,
        });
    }
    out
}

/// Trains the station's D_w on `reaches` plus `rewarded` (pairs labelled 1: GAIL's
/// demonstrations) and `unrewarded` (labelled 0: PPO's uncorrected reaches, the idle hand),
/// inputs normalised by the expert trials' observation statistics.
pub fn train_skill_discriminator(
    reaches: &[LabelledReach],
    rewarded: &[Pair],
    unrewarded: &[Pair],
    config: &SkillConfig,
    seed: u64,
) -> Discriminator {
    let mut labelled: Vec<(Pair, f32)> = Vec::new();
    let mut expert_pairs = Vec::new();
    for r in reaches {
        let pairs = transitions_of(&r.positions, r.target);
        if r.quality >= 1.0 {
            expert_pairs.extend(pairs.iter().copied());
        }
        labelled.extend(pairs.into_iter().map(|p| (p, r.quality as f32)));
    }
    labelled.extend(rewarded.iter().map(|&p| (p, 1.0)));
    labelled.extend(unrewarded.iter().map(|&p| (p, 0.0)));
    let mut d = Discriminator::for_demonstrations(seed, &expert_pairs);
    if labelled.is_empty() {
        return d;
    }
    let device = training_device();
    let mut optimizer: ModuleOptimizer = AdamConfig::new().init();
    let mut rng = NoiseSource::new(seed ^ 0x5C_0B5);
    // Trick: weight averaging (SWA). Adam's last iterate at a constant learning rate wanders
    // from step to step, and with it the order of trials whose scores lie close together
    // (the validity gate moved by a few hundredths between trainings). The net kept is the
    // uniform average of the iterates taken every `AVERAGE_EVERY` steps over the last
    // quarter of the training.
    let average_from = config.steps - config.steps / 4;
    let mut average: Option<(DiscriminatorNet, usize)> = None;
    for step in 0..config.steps {
        let batch: Vec<&(Pair, f32)> = (0..config.batch)
            .map(|_| &labelled[(rng.next_u64() % labelled.len() as u64) as usize])
            .collect();
        let pairs: Vec<Pair> = batch.iter().map(|(p, _)| *p).collect();
        let labels: Vec<f32> = batch.iter().map(|(_, y)| *y).collect();
        let x = matrix(&d.inputs(&pairs), OBS_DIM + ACT_DIM, &device);
        let y = Tensor::<1>::from_floats(labels.as_slice(), &device);
        let z = d.net.logits(x);
        // Soft-label cross-entropy from the logits: −[y log σ(z) + (1 − y) log σ(−z)].
        let loss = (log_sigmoid(z.clone()) * y.clone() + log_sigmoid(z.neg()) * (y.neg() + 1.0))
            .mean()
            .neg();
        let grads = GradientsParams::from_grads(loss.backward(), &d.net);
        d.net = optimizer.step(config.lr, d.net.clone(), grads);
        if step + 1 >= average_from && (step + 1 - average_from) % AVERAGE_EVERY == 0 {
            average = Some(match average.take() {
                None => (d.net.clone(), 1),
                Some((mean, taken)) => (running_mean(mean, &d.net, taken), taken + 1),
            });
        }
    }
    if let Some((mean, _)) = average {
        d.net = mean;
    }
    d
}

/// Steps between the iterates weight averaging takes.
const AVERAGE_EVERY: usize = 20;

/// The mean of `taken` nets (`mean`) and one more, layer by layer.
fn running_mean(mean: DiscriminatorNet, next: &DiscriminatorNet, taken: usize) -> DiscriminatorNet {
    let weight = 1.0 / (taken + 1) as f64;
    let blend = |m: Linear, n: &Linear| -> Linear {
        let step2 = |m: Tensor<2>, n: Tensor<2>| (m.clone() + (n - m).mul_scalar(weight)).detach();
        let step1 = |m: Tensor<1>, n: Tensor<1>| (m.clone() + (n - m).mul_scalar(weight)).detach();
        let bias = match (&m.bias, &n.bias) {
            (Some(mb), Some(nb)) => Some(Param::from_tensor(step1(mb.val(), nb.val()))),
            _ => None,
        };
        Linear {
            weight: Param::from_tensor(step2(m.weight.val(), n.weight.val())),
            bias,
            ..m
        }
    };
    DiscriminatorNet {
        first: blend(mean.first, &next.first),
        second: blend(mean.second, &next.second),
        out: blend(mean.out, &next.out),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Weight averaging keeps the uniform mean of the nets it was given, layer by layer.
    #[test]
    fn the_running_mean_of_three_nets_is_their_average() {
        let device = training_device();
        let net =
            |seed| DiscriminatorNet::new(OBS_DIM + ACT_DIM, &mut NoiseSource::new(seed), &device);
        let (a, b, c) = (net(1), net(2), net(3));
        let mean = running_mean(running_mean(a.clone(), &b, 1), &c, 2);
        let flat = |l: &Linear| crate::nets::to_vec(l.weight.val());
        let (fa, fb, fc, fm) = (
            flat(&a.second),
            flat(&b.second),
            flat(&c.second),
            flat(&mean.second),
        );
        assert!(fa != fb, "the nets differ");
        for i in 0..fm.len() {
            let expected = (fa[i] + fb[i] + fc[i]) / 3.0;
            assert!(
                (fm[i] - expected).abs() < 1e-6,
                "{i}: {} vs {expected}",
                fm[i]
            );
        }
        let bias = |l: &Linear| crate::nets::to_vec(l.bias.as_ref().unwrap().val());
        assert_eq!(bias(&mean.out).len(), 1);
    }

    fn tip_path(q: &[JointVector]) -> Vec<Vector3<f64>> {
        q.iter().map(forward).collect()
    }

    #[test]
    fn an_expert_trial_ends_holding_on_the_target_and_each_degradation_does_what_it_says() {
        let target = TargetId::new(4).unwrap();
        let expert = expert_trial(
            ExpertStyle::Steady,
            target,
            7,
            1.0,
            &Degradation::NONE,
            Wrist::Style,
        );
        let end = *tip_path(&expert).last().unwrap();
        assert!((end - target.position()).norm() <= REACH_RADIUS_M);
        let secs = |q: &[JointVector]| q.len() as f64 * CONTROL_PERIOD;
        assert!(secs(&expert) < 3.0, "{}", secs(&expert));
        let slow = expert_trial(
            ExpertStyle::Steady,
            target,
            7,
            1.0,
            &Degradation {
                slow: 1.0,
                ..Degradation::NONE
            },
            Wrist::Style,
        );
        assert!(
            secs(&slow) > secs(&expert) + 1.5,
            "{} {}",
            secs(&slow),
            secs(&expert)
        );
        // Later: still at home for longer.
        let moved_by = |q: &[JointVector], t: f64| {
            (tip_path(q)[(t / CONTROL_PERIOD) as usize] - forward(&HOME)).norm()
        };
        let late = expert_trial(
            ExpertStyle::Steady,
            target,
            7,
            1.0,
            &Degradation {
                late: 1.0,
                ..Degradation::NONE
            },
            Wrist::Style,
        );
        assert!(moved_by(&expert, 0.8) > 0.01 && moved_by(&late, 0.8) < 0.003);
        // Off target: the first landing misses by centimetres.
        let off = expert_trial(
            ExpertStyle::Steady,
            target,
            7,
            1.0,
            &Degradation {
                off_target: 1.0,
                ..Degradation::NONE
            },
            Wrist::Style,
        );
        let at_arrival = |q: &[JointVector]| {
            let i = ((0.3 + 1.15 + 0.1) / CONTROL_PERIOD) as usize;
            (tip_path(q)[i.min(q.len() - 1)] - target.position()).norm()
        };
        assert!(at_arrival(&off) > 0.015, "{}", at_arrival(&off));
        // The wrist: still stays at home roll, turning ends turned.
        let still = expert_trial(
            ExpertStyle::Brisk,
            target,
            7,
            1.0,
            &Degradation::NONE,
            Wrist::Still,
        );
        assert!(still.iter().all(|q| (q[3] - HOME[3]).abs() < 1e-9));
        let turning = expert_trial(
            ExpertStyle::Brisk,
            target,
            7,
            1.0,
            &Degradation::NONE,
            Wrist::Turning(-0.5),
        );
        assert!((turning.last().unwrap()[3] - (HOME[3] - 0.5)).abs() < 1e-6);
    }

    #[test]
    fn the_label_falls_with_every_degradation() {
        assert_eq!(Degradation::NONE.quality(), 1.0);
        let one = Degradation {
            tremor: 0.5,
            ..Degradation::NONE
        };
        let two = Degradation {
            tremor: 0.5,
            late: 0.5,
            ..Degradation::NONE
        };
        assert!((one.quality() - 0.5).abs() < 1e-12);
        assert!((two.quality() - 0.25).abs() < 1e-12);
    }

    #[test]
    fn a_short_training_grades_held_out_reaches_in_the_order_of_their_degradation() {
        let target = TargetId::new(4).unwrap();
        let config = SkillConfig {
            gestures_per_style: 3,
            degraded_per_task: 40,
            steps: 800,
            batch: 256,
            lr: 1e-3,
        };
        let reaches = training_reaches(&[target], &config, 1);
        let d = train_skill_discriminator(&reaches, &[], &[], &config, 1);
        let score = |q: &[JointVector]| d.trajectory_score(&transitions_of(q, target));
        // Gestures the training never saw (seeds far from its 1000…).
        let of = |deg: Degradation, wrist: Wrist| {
            (0..4)
                .map(|k| {
                    score(&expert_trial(
                        ExpertStyle::ALL[k % 2],
                        target,
                        90 + k as u64,
                        1.0,
                        &deg,
                        wrist,
                    ))
                })
                .sum::<f64>()
                / 4.0
        };
        let expert = of(Degradation::NONE, Wrist::Turning(0.4));
        let mild = of(
            Degradation {
                tremor: 0.3,
                slow: 0.3,
                ..Degradation::NONE
            },
            Wrist::Still,
        );
        let severe = of(
            Degradation {
                tremor: 0.9,
                slow: 0.9,
                off_target: 0.9,
                ..Degradation::NONE
            },
            Wrist::Still,
        );
        let idle = score(&vec![HOME; 60]);
        eprintln!("expert {expert:.3}, mild {mild:.3}, severe {severe:.3}, idle {idle:.3}");
        assert!(
            expert > mild && mild > severe,
            "the grades are out of order"
        );
        // Both near 0; which of the two is lower means nothing.
        assert!(severe < 0.2 && idle < 0.2);
    }
}
