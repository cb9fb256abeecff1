//! What a trainee can act on after a trial: the motion metrics that explain the score, each
//! against the range of the experts' own trials on the same task, and the stretch of the
//! motion that cost the most of `D_w`, named by what the tip did there.
//!
//! Everything here is measured from the joints at the control period (the same samples
//! `D_w` is computed from) through the rig's kinematics: the tip, its speed, its distance to
//! the target. Nothing changes the score: [`costliest_stretch`] only shows which steps of
//! `D_w`'s own average (the per-step scores, [`crate::scoring::Scorer::step_scores`]) fell
//! furthest below the experts' typical step.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use twin::board::{CONTROL_PERIOD, HOME, TargetId, touches_board};
use twin::joints::JointVector;
use twin::kinematics::forward;

use crate::experts::ExpertStyle;
use crate::skill::{Degradation, Wrist, expert_trial};

/// The tip has left home once it is this far from where it started.
const MOVED_M: f64 = 0.005;
/// Slower than this the tip is standing still.
const STILL_M_S: f64 = 0.012;
/// Within this of the target the tip is on it (the station's reach radius).
const ON_TARGET_M: f64 = 0.003;

/// One trial's motion, measured.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MotionMetrics {
    /// Start to the end of the trial.
    pub time_s: f64,
    /// Until the tip had left home.
    pub reaction_s: f64,
    /// The tip's path over the straight line from home to the target (1 is straight).
    pub path_ratio: f64,
    /// Furthest the tip went past the target along the reach, mm.
    pub overshoot_mm: f64,
    /// Separate movements (speed peaks with a dip between): 1 is one smooth reach.
    pub submovements: usize,
    /// Standing still after leaving home and before arriving for good, s.
    pub idle_s: f64,
    /// The tip's wobble about its smoothed path (high-frequency), RMS, mm.
    pub tremor_mm: f64,
    /// The wrist's roll, turned in all (either way), rad.
    pub roll_used_rad: f64,
    /// Times the tip came down onto the board ([`touches_board`]) between two samples.
    #[serde(default)]
    pub contacts: usize,
}

/// The tip at each sample.
fn tips(positions: &[JointVector]) -> Vec<Vector3<f64>> {
    positions.iter().map(forward).collect()
}

/// Speed at each sample (central differences; one-sided at the ends).
fn speeds(tip: &[Vector3<f64>], period: f64) -> Vec<f64> {
    let n = tip.len();
    (0..n)
        .map(|i| {
            let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
            if a == b {
                0.0
            } else {
                (tip[b] - tip[a]).norm() / ((b - a) as f64 * period)
            }
        })
        .collect()
}

/// The tip minus its 5-point quadratic (Savitzky–Golay) smoothing: zero for any motion that
/// is locally a parabola, so what remains is wobble, not the reach's own curvature.
fn wobble(tip: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
    const C: [f64; 5] = [-3.0, 12.0, 17.0, 12.0, -3.0];
    if tip.len() < 5 {
        return Vec::new();
    }
    (2..tip.len() - 2)
        .map(|i| {
            let smooth = (0..5).fold(Vector3::zeros(), |acc, k| acc + tip[i + k - 2] * C[k]) / 35.0;
            tip[i] - smooth
        })
        .collect()
}

/// The first sample the tip is this far from its start (the trial's last if never).
fn onset(tip: &[Vector3<f64>]) -> usize {
    tip.iter()
        .position(|p| (p - tip[0]).norm() > MOVED_M)
        .unwrap_or(tip.len().saturating_sub(1))
}

/// The first sample from which the tip stays on the target to the end (the last sample if
/// it never settles).
fn arrival(tip: &[Vector3<f64>], goal: &Vector3<f64>) -> usize {
    let mut k = tip.len();
    while k > 0 && (tip[k - 1] - goal).norm() <= ON_TARGET_M {
        k -= 1;
    }
    k.min(tip.len().saturating_sub(1))
}

/// The metrics of a trial sampled every `period` (the control period for the station).
pub fn metrics(positions: &[JointVector], target: TargetId, period: f64) -> MotionMetrics {
    let tip = tips(positions);
    let n = tip.len();
    if n < 2 {
        return MotionMetrics {
            time_s: 0.0,
            reaction_s: 0.0,
            path_ratio: 1.0,
            overshoot_mm: 0.0,
            submovements: 0,
            idle_s: 0.0,
            tremor_mm: 0.0,
            roll_used_rad: 0.0,
            contacts: 0,
        };
    }
    let goal = target.position();
    let start = tip[0];
    let reach = goal - start;
    let direction = reach.normalize();
    let path: f64 = tip.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    let overshoot = tip
        .iter()
        .map(|p| (p - start).dot(&direction) - reach.norm())
        .fold(0.0f64, f64::max);
    let speed = speeds(&tip, period);
    // Speed peaks: a local maximum above 15 % of the fastest, counted when the speed dipped
    // below 60 % of the smaller of it and the previous peak in between.
    let fastest = speed.iter().copied().fold(0.0f64, f64::max);
    let mut peaks: Vec<f64> = Vec::new();
    let mut dip = f64::INFINITY;
    for i in 1..n.saturating_sub(1) {
        dip = dip.min(speed[i]);
        if speed[i] >= speed[i - 1] && speed[i] > speed[i + 1] && speed[i] > 0.15 * fastest {
            match peaks.last_mut() {
                Some(last) if dip >= 0.6 * last.min(speed[i]) => *last = last.max(speed[i]),
                _ => peaks.push(speed[i]),
            }
            dip = speed[i];
        }
    }
    let (moved, arrived) = (onset(&tip), arrival(&tip, &goal));
    let idle = (moved..arrived.max(moved))
        .filter(|&i| speed[i] < STILL_M_S)
        .count() as f64
        * period;
    let w = wobble(&tip);
    let tremor = if w.is_empty() {
        0.0
    } else {
        (w.iter().map(|v| v.norm_squared()).sum::<f64>() / w.len() as f64).sqrt()
    };
    let roll: f64 = positions
        .windows(2)
        .map(|p| (p[1][3] - p[0][3]).abs())
        .sum();
    // A touch that began before the first sample is not this trial's.
    let contacts = tip
        .windows(2)
        .filter(|w| !touches_board(&w[0]) && touches_board(&w[1]))
        .count();
    MotionMetrics {
        time_s: (n - 1) as f64 * period,
        reaction_s: moved as f64 * period,
        path_ratio: path / reach.norm().max(1e-9),
        overshoot_mm: 1000.0 * overshoot,
        submovements: peaks.len(),
        idle_s: idle,
        tremor_mm: 1000.0 * tremor,
        roll_used_rad: roll,
        contacts,
    }
}

/// Which measure a finding is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Metric {
    Time,
    Reaction,
    PathRatio,
    Overshoot,
    Submovements,
    Idle,
    Tremor,
    RollUsed,
    Contacts,
}

impl Metric {
    pub const ALL: [Metric; 9] = [
        Metric::Time,
        Metric::Reaction,
        Metric::PathRatio,
        Metric::Overshoot,
        Metric::Submovements,
        Metric::Idle,
        Metric::Tremor,
        Metric::RollUsed,
        Metric::Contacts,
    ];

    pub fn of(self, m: &MotionMetrics) -> f64 {
        match self {
            Metric::Time => m.time_s,
            Metric::Reaction => m.reaction_s,
            Metric::PathRatio => m.path_ratio,
            Metric::Overshoot => m.overshoot_mm,
            Metric::Submovements => m.submovements as f64,
            Metric::Idle => m.idle_s,
            Metric::Tremor => m.tremor_mm,
            Metric::RollUsed => m.roll_used_rad,
            Metric::Contacts => m.contacts as f64,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Metric::Time => "time",
            Metric::Reaction => "reaction",
            Metric::PathRatio => "path",
            Metric::Overshoot => "overshoot",
            Metric::Submovements => "movements",
            Metric::Idle => "idle",
            Metric::Tremor => "tremor",
            Metric::RollUsed => "wrist roll",
            Metric::Contacts => "contacts",
        }
    }

    /// The value in the words a debrief uses.
    pub fn show(self, v: f64) -> String {
        format!("{}{}", self.number(v), self.unit())
    }

    /// The experts' range, the unit once: "1.0–2.1 s".
    pub fn show_range(self, lo: f64, hi: f64) -> String {
        format!("{}–{}{}", self.number(lo), self.number(hi), self.unit())
    }

    fn number(self, v: f64) -> String {
        match self {
            Metric::Time | Metric::Reaction | Metric::Idle | Metric::Overshoot | Metric::Tremor => {
                format!("{v:.1}")
            }
            Metric::PathRatio | Metric::RollUsed => format!("{v:.2}"),
            Metric::Submovements | Metric::Contacts => format!("{v:.0}"),
        }
    }

    fn unit(self) -> &'static str {
        match self {
            Metric::Time | Metric::Reaction | Metric::Idle => " s",
            Metric::PathRatio => "× the straight line",
            Metric::Overshoot | Metric::Tremor => " mm",
            Metric::Submovements | Metric::Contacts => "",
            Metric::RollUsed => " rad",
        }
    }

    /// What being above the experts means, in a trainee's words.
    fn above(self) -> &'static str {
        match self {
            Metric::Time => "slower than the experts",
            Metric::Reaction => "started moving later than the experts",
            Metric::PathRatio => "the tip took a longer way than the experts'",
            Metric::Overshoot => "went further past the target than the experts",
            Metric::Submovements => "more separate corrective movements than the experts",
            Metric::Idle => "stood still on the way longer than the experts",
            Metric::Tremor => "the tip shook more than the experts'",
            Metric::RollUsed => "turned the wrist more than the experts",
            Metric::Contacts => "touched the board more often than the experts",
        }
    }
}

/// The experts' range of each metric on one task: the lowest and highest over their own
/// trials (two styles, several tempi and wrists, no degradation).
#[derive(Clone, Debug, PartialEq)]
pub struct ExpertRanges {
    pub target: TargetId,
    pub trials: usize,
    /// (low, high) per metric, in [`Metric::ALL`]'s order.
    pub ranges: Vec<(f64, f64)>,
}

impl ExpertRanges {
    /// Over `gestures` gestures per style, each at three tempi and with three wrists.
    pub fn measure(target: TargetId, gestures: usize) -> ExpertRanges {
        let mut all: Vec<MotionMetrics> = Vec::new();
        for style in [ExpertStyle::Steady, ExpertStyle::Brisk] {
            for g in 0..gestures as u64 {
                for (k, pace) in [0.7, 0.9, 1.1].into_iter().enumerate() {
                    let wrist = match (g as usize + k) % 3 {
                        0 => Wrist::Style,
                        1 => Wrist::Still,
                        _ => Wrist::Turning(if g % 2 == 0 { 0.5 } else { -0.5 }),
                    };
                    let q = expert_trial(style, target, 5000 + g, pace, &Degradation::NONE, wrist);
                    all.push(metrics(&q, target, CONTROL_PERIOD));
                }
            }
        }
        let ranges = Metric::ALL
            .iter()
            .map(|m| {
                all.iter()
                    .map(|x| m.of(x))
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                        (lo.min(v), hi.max(v))
                    })
            })
            .collect();
        ExpertRanges {
            target,
            trials: all.len(),
            ranges,
        }
    }

    pub fn range(&self, metric: Metric) -> (f64, f64) {
        let i = Metric::ALL
            .iter()
            .position(|m| *m == metric)
            .expect("every metric");
        self.ranges[i]
    }
}

/// One metric of one trial against the experts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Finding {
    pub metric: Metric,
    pub value: f64,
    pub experts: (f64, f64),
    /// Above the experts' range, on the side that is worse (beyond a small margin for the
    /// measurement itself).
    pub outside: bool,
    /// The line the debrief shows.
    pub words: String,
}

/// How far past the experts' range a value must be to count as outside it: a tenth of the
/// range's own width, and at least the measurement's resolution.
fn margin(metric: Metric, lo: f64, hi: f64) -> f64 {
    (0.1 * (hi - lo)).max(metric.resolution())
}

impl Metric {
    /// The smallest difference this measure can tell from the samples at the control period.
    pub fn resolution(self) -> f64 {
        match self {
            Metric::Time | Metric::Reaction | Metric::Idle => CONTROL_PERIOD,
            Metric::PathRatio => 0.02,
            Metric::Overshoot => 1.0,
            Metric::Submovements | Metric::Contacts => 0.5,
            Metric::Tremor => 0.1,
            Metric::RollUsed => 0.05,
        }
    }
}

/// Every metric of `m` against `experts`, those outside their range first.
pub fn findings(m: &MotionMetrics, experts: &ExpertRanges) -> Vec<Finding> {
    let mut out: Vec<Finding> = Metric::ALL
        .iter()
        .map(|&metric| {
            let value = metric.of(m);
            let (lo, hi) = experts.range(metric);
            let slack = margin(metric, lo, hi);
            // Only the worse side counts: straighter, steadier or quicker than every expert
            // is nothing to correct.
            let above = value > hi + slack;
            let range = format!("experts {}", metric.show_range(lo, hi));
            let words = if above {
                format!(
                    "{}: {} ({range}): {}",
                    metric.name(),
                    metric.show(value),
                    metric.above()
                )
            } else {
                format!("{}: {} ({range})", metric.name(), metric.show(value))
            };
            Finding {
                metric,
                value,
                experts: (lo, hi),
                outside: above,
                words,
            }
        })
        .collect();
    out.sort_by_key(|f| !f.outside);
    out
}

/// What the tip did in a stretch of the motion.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Symptom {
    /// Still at home.
    LateStart,
    /// Stopped on the way, away from the target.
    Hesitation,
    /// Past the target and back.
    Overshoot,
    /// Near the target but off it, then correcting.
    OffTarget,
    /// Shaking about the path.
    Tremor,
    /// Moving away from the target.
    AwayFromTarget,
    /// Moving towards the target, slowly.
    SlowApproach,
    /// Holding on the target.
    OnTarget,
}

impl Symptom {
    pub fn words(self) -> &'static str {
        match self {
            Symptom::LateStart => "a late start",
            Symptom::Hesitation => "hesitation on the way",
            Symptom::Overshoot => "overshooting the target",
            Symptom::OffTarget => "landing off the target and correcting",
            Symptom::Tremor => "a shaking tip",
            Symptom::AwayFromTarget => "moving away from the target",
            Symptom::SlowApproach => "a slow approach",
            Symptom::OnTarget => "holding on the target",
        }
    }
}

/// The stretch of a trial that cost the most.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Stretch {
    pub start_s: f64,
    pub end_s: f64,
    /// `D_w` points lost there against the experts' typical step (its share of the mean).
    pub lost: f64,
    pub symptom: Symptom,
    /// "0.8–1.4 s: hesitation on the way".
    pub words: String,
}

/// The contiguous steps whose scores fall furthest below `reference` in total (the largest
/// sum of `reference − score`), as (first step, last step, that sum); `None` when no step
/// is below it.
pub fn worst_run(scores: &[f64], reference: f64) -> Option<(usize, usize, f64)> {
    let mut best: Option<(usize, usize, f64)> = None;
    let (mut sum, mut from) = (0.0, 0);
    for (i, s) in scores.iter().enumerate() {
        if sum <= 0.0 {
            sum = 0.0;
            from = i;
        }
        sum += reference - s;
        if sum > 0.0 && best.is_none_or(|(_, _, b)| sum > b) {
            best = Some((from, i, sum));
        }
    }
    best
}

/// What the tip did over samples `from..=to` (a stretch of steps: step `i` runs from sample
/// `i` to `i + 1`), and the samples within it where it did so (first, last).
pub fn symptom(
    positions: &[JointVector],
    target: TargetId,
    from: usize,
    to: usize,
    period: f64,
) -> (Symptom, usize, usize) {
    let tip = tips(positions);
    let n = tip.len();
    let to = to.min(n - 1);
    let from = from.min(to);
    let goal = target.position();
    let direction = (goal - forward(&HOME)).normalize();
    let speed = speeds(&tip, period);
    let distance = |i: usize| (tip[i] - goal).norm();
    let span = from..=to;
    let extent = |samples: &[usize]| {
        (
            samples.first().copied().unwrap_or(from),
            samples.last().copied().unwrap_or(to),
        )
    };
    let moved = onset(&tip);
    // A good part of the stretch (0.4 of it, or half a second) before the tip left home.
    let waiting: Vec<usize> = span.clone().filter(|&i| i < moved).collect();
    if waiting.len() * 5 >= span.clone().count() * 2 || waiting.len() as f64 * period >= 0.5 {
        let (a, b) = extent(&waiting);
        return (Symptom::LateStart, a, b);
    }
    // What is left to go, split along the reach and across it: short of the target along
    // its line is on the way; beside it is off the target.
    let split = |i: usize| {
        let e = goal - tip[i];
        let along = e.dot(&direction);
        (along, (e - direction * along).norm())
    };
    // Past the target along the reach, by more than it is beside it.
    let past: Vec<usize> = span
        .clone()
        .filter(|&i| {
            let (along, across) = split(i);
            -along > 0.003 && -along > across
        })
        .collect();
    if !past.is_empty() {
        let (a, b) = extent(&past);
        return (Symptom::Overshoot, a, b);
    }
    let still: Vec<usize> = span
        .clone()
        .filter(|&i| i >= moved && speed[i] < STILL_M_S && distance(i) > 0.006)
        .collect();
    if still.len() as f64 * period >= 0.2 {
        let short = still
            .iter()
            .filter(|&&i| {
                let (along, across) = split(i);
                along > across
            })
            .count();
        let (a, b) = extent(&still);
        let what = if short * 2 > still.len() {
            Symptom::Hesitation
        } else {
            Symptom::OffTarget
        };
        return (what, a, b);
    }
    let off: Vec<usize> = span
        .clone()
        .filter(|&i| distance(i) > 0.004 && distance(i) < 0.03 && speed[i] < 0.05)
        .collect();
    if off.len() * 2 > span.clone().count() {
        let (a, b) = extent(&off);
        return (Symptom::OffTarget, a, b);
    }
    let w = wobble(&tip);
    let wobble_at = |i: usize| (i >= 2 && i - 2 < w.len()).then(|| w[i - 2].norm());
    let here: Vec<f64> = span.clone().filter_map(wobble_at).collect();
    if !here.is_empty() {
        let rms = (here.iter().map(|v| v * v).sum::<f64>() / here.len() as f64).sqrt();
        if rms > 0.0008 {
            let shaking: Vec<usize> = span
                .clone()
                .filter(|&i| wobble_at(i).is_some_and(|v| v > 0.0008))
                .collect();
            let (a, b) = extent(&shaking);
            return (Symptom::Tremor, a, b);
        }
    }
    if span.clone().all(|i| distance(i) <= ON_TARGET_M + 0.001) {
        return (Symptom::OnTarget, from, to);
    }
    if distance(to) > distance(from) + 0.002 {
        return (Symptom::AwayFromTarget, from, to);
    }
    (Symptom::SlowApproach, from, to)
}

/// The stretch that cost the most of `D_w`: the run of steps whose scores fall furthest, in
/// total, below the trial's own typical (median) step, named by what the tip did there and
/// narrowed to the samples where it did so. `None` when no step is below the median (a
/// trial too short to have one).
///
/// Why the trial's own median and not the experts' typical step: the discriminator reads the
/// time as well as the motion, so once a trial runs late every later step scores below an
/// expert's, and a stretch measured against the experts ran from the fault to the end of
/// nearly every faulty trial (`learning/tests/debrief.rs` measured both).
pub fn costliest_stretch(
    positions: &[JointVector],
    target: TargetId,
    step_scores: &[f64],
) -> Option<Stretch> {
    let mut sorted = step_scores.to_vec();
    sorted.sort_by(f64::total_cmp);
    let median = *sorted.get(sorted.len() / 2)?;
    let (first, last, sum) = worst_run(step_scores, median)?;
    // Step i covers samples i..=i+1.
    let (symptom, a, b) = symptom(positions, target, first, last + 1, CONTROL_PERIOD);
    let (start_s, end_s) = (
        a as f64 * CONTROL_PERIOD,
        b.max(a + 1) as f64 * CONTROL_PERIOD,
    );
    Some(Stretch {
        start_s,
        end_s,
        lost: sum / step_scores.len() as f64,
        symptom,
        words: format!("{start_s:.1}–{end_s:.1} s: {}", symptom.words()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_worst_run_is_the_largest_total_below_the_reference() {
        let s = [0.9, 0.9, 0.2, 0.3, 0.95, 0.1, 0.9];
        // Against 0.8: losses 0.6, 0.5, then a gain of 0.15, then 0.7: 0.6+0.5−0.15+0.7 = 1.65.
        let (a, b, sum) = worst_run(&s, 0.8).unwrap();
        assert_eq!((a, b), (2, 5));
        assert!((sum - 1.65).abs() < 1e-12);
        assert_eq!(worst_run(&[0.9, 0.95], 0.8), None);
        assert_eq!(worst_run(&[], 0.8), None);
    }

    #[test]
    fn an_experts_trial_is_inside_the_experts_range_on_every_metric() {
        let target = TargetId::new(5).unwrap();
        let ranges = ExpertRanges::measure(target, 6);
        // Another expert gesture (a seed the ranges did not see).
        let q = expert_trial(
            ExpertStyle::Steady,
            target,
            77,
            0.9,
            &Degradation::NONE,
            Wrist::Style,
        );
        let found = findings(&metrics(&q, target, CONTROL_PERIOD), &ranges);
        let outside: Vec<&str> = found
            .iter()
            .filter(|f| f.outside)
            .map(|f| f.words.as_str())
            .collect();
        assert!(outside.is_empty(), "{outside:?}");
        assert_eq!(found.len(), Metric::ALL.len());
    }

    #[test]
    fn each_touch_of_the_board_counts_once_and_the_experts_touch_it_less() {
        let target = TargetId::new(6).unwrap();
        let ranges = ExpertRanges::measure(target, 6);
        let q = expert_trial(
            ExpertStyle::Brisk,
            target,
            78,
            1.0,
            &Degradation::NONE,
            Wrist::Style,
        );
        let clean = metrics(&q, target, CONTROL_PERIOD);
        // The same reach pressed 2 mm into the board in four stretches of three samples each,
        // the last one on the last samples (still touching when the trial ended: one touch).
        // The experts graze the board now and then (their tip dips up to 1 mm below the
        // targets), so four more touches than an expert's are needed to stand out.
        let n = q.len();
        let pressed_at = |k: usize| {
            [n / 5, 2 * n / 5, 3 * n / 5]
                .iter()
                .any(|&a| (a..a + 3).contains(&k))
                || k + 3 >= n
        };
        let pressed: Vec<JointVector> = q
            .iter()
            .enumerate()
            .map(|(k, q)| {
                if pressed_at(k) {
                    let tip = forward(q);
                    let low =
                        nalgebra::Vector3::new(tip.x, tip.y, twin::board::TARGET_PLANE_Z - 0.002);
                    twin::kinematics::inverse(&low, q[3]).unwrap()
                } else {
                    *q
                }
            })
            .collect();
        let touched = metrics(&pressed, target, CONTROL_PERIOD);
        // Counted exactly on a path made for it: 3 mm above the board, down 2 mm below it in
        // three runs of samples; a run on the first sample began before the trial.
        let low = [0usize, 1, 7, 8, 9, 15, 22, 23];
        let made: Vec<JointVector> = (0..30)
            .map(|k| {
                let along = forward(&HOME).lerp(&target.position(), k as f64 / 29.0);
                let z = twin::board::TARGET_PLANE_Z + if low.contains(&k) { -0.002 } else { 0.003 };
                twin::kinematics::inverse(&nalgebra::Vector3::new(along.x, along.y, z), 0.0)
                    .unwrap()
            })
            .collect();
        assert_eq!(metrics(&made, target, CONTROL_PERIOD).contacts, 3);
        // A stretch that joins a touch the expert made anyway adds none.
        assert!(
            (clean.contacts + 1..=clean.contacts + 4).contains(&touched.contacts),
            "{} then {}",
            clean.contacts,
            touched.contacts
        );
        assert!(touched.contacts >= 4, "{}", touched.contacts);
        assert!(ranges.range(Metric::Contacts).1 < 4.0 - 0.5, "{ranges:?}");
        let found = findings(&touched, &ranges);
        let contacts = found.iter().find(|f| f.metric == Metric::Contacts).unwrap();
        assert!(contacts.outside, "{}", contacts.words);
        assert!(
            contacts.words.contains("touched the board"),
            "{}",
            contacts.words
        );
    }

    #[test]
    fn each_degradation_shows_on_its_own_metric() {
        let target = TargetId::new(3).unwrap();
        let ranges = ExpertRanges::measure(target, 6);
        let cases = [
            (
                Degradation {
                    late: 0.9,
                    ..Degradation::NONE
                },
                Metric::Reaction,
            ),
            (
                Degradation {
                    overshoot: 0.9,
                    ..Degradation::NONE
                },
                Metric::Overshoot,
            ),
            (
                Degradation {
                    tremor: 0.9,
                    ..Degradation::NONE
                },
                Metric::Tremor,
            ),
            (
                Degradation {
                    slow: 0.9,
                    ..Degradation::NONE
                },
                Metric::Time,
            ),
        ];
        for (d, metric) in cases {
            let q = expert_trial(ExpertStyle::Brisk, target, 91, 0.9, &d, Wrist::Style);
            let found = findings(&metrics(&q, target, CONTROL_PERIOD), &ranges);
            let f = found.iter().find(|f| f.metric == metric).unwrap();
            assert!(f.outside, "{d:?}: {}", f.words);
        }
    }
}

/// A finished trial's debrief.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrialDebrief {
    /// The discriminator's score of each control step: what the 3-D path is coloured by;
    /// their mean, summed in order, is the trial's D_w.
    pub step_scores: Vec<f64>,
    pub metrics: MotionMetrics,
    /// Every metric against the experts, those outside their range first.
    pub findings: Vec<Finding>,
    /// Where the most of `D_w` was lost (None: a trial too short to say).
    pub stretch: Option<Stretch>,
    /// The joints at each control step, the step scores' inputs: step `k` moves from
    /// `positions[k]` to `positions[k + 1]` (what the 3-D path is drawn from; empty in trials
    /// recorded before it was kept).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub positions: Vec<JointVector>,
}

/// The debrief of a trial: its joints at the control period and its step scores (the ones its
/// `D_w` averaged), against the experts' ranges on its task.
pub fn debrief_trial(
    positions: &[JointVector],
    target: TargetId,
    step_scores: &[f64],
    experts: &ExpertRanges,
) -> TrialDebrief {
    let metrics = metrics(positions, target, CONTROL_PERIOD);
    TrialDebrief {
        step_scores: step_scores.to_vec(),
        metrics,
        findings: findings(&metrics, experts),
        stretch: costliest_stretch(positions, target, step_scores),
        positions: positions.to_vec(),
    }
}
