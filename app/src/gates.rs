//! Proficiency gates, as commercial trainers have them: per task, a time and a score the
//! synthetic experts reach (their mean time + 2 SD, their mean eq. (6) score − 2 SD) and a
//! benchmark per motion metric (overshoot, corrective movements, idle time, path, tremor: the
//! experts' mean + 2 SD), every one to be met on two consecutive attempts, as a trainee of
//! MScore-style gating must pass each metric separately. The experts' held-out
//! demonstrations in the model bundle are run through the same practice engine and rules as a
//! trainee, so the gate is measured the way the trainee is; a trial that misses says which
//! part, and the review names what holds a trainee back.

use learning::bundle::Bundle;
use learning::debrief::Metric;
use learning::scoring::Scorer;
use twin::board::{CONTROL_PERIOD, TargetId};

use crate::practice::{Outcome, Rules, TrialResult, single_trial};

/// Consecutive attempts that must meet the gate.
pub const CONSECUTIVE: usize = 2;

#[derive(Clone, Debug, PartialEq)]
pub struct Gate {
    pub target: TargetId,
    pub max_time_s: f64,
    pub min_score: f64,
    /// Expert demonstrations it was derived from.
    pub experts: usize,
    /// The most of each gated motion metric the experts' trials reach.
    pub limits: Vec<(Metric, f64)>,
}

/// The motion metrics a gate holds a trainee to (the wrist's roll and the reaction are
/// left out: experts differ in both, and the time already counts the reaction).
pub const GATED: [Metric; 6] = [
    Metric::Overshoot,
    Metric::Submovements,
    Metric::Idle,
    Metric::PathRatio,
    Metric::Tremor,
    Metric::Contacts,
];

/// What a trial missed of its gate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Miss {
    NotReached,
    Time,
    Score,
    Metric(Metric),
}

impl Miss {
    pub fn words(self) -> String {
        match self {
            Miss::NotReached => "reaching the target".into(),
            Miss::Time => "time".into(),
            Miss::Score => "score".into(),
            Miss::Metric(m) => m.name().into(),
        }
    }
}

impl Gate {
    /// Every part of the gate `trial` missed (none: it met the gate). A trial without a
    /// debrief (no discriminator) is held to the time and the score alone.
    pub fn misses(&self, trial: &TrialResult) -> Vec<Miss> {
        if trial.outcome != Outcome::Reached {
            return vec![Miss::NotReached];
        }
        let mut out = Vec::new();
        if trial.time_s > self.max_time_s {
            out.push(Miss::Time);
        }
        if trial.score < self.min_score {
            out.push(Miss::Score);
        }
        if let Some(d) = &trial.debrief {
            for (metric, limit) in &self.limits {
                if metric.of(&d.metrics) > *limit {
                    out.push(Miss::Metric(*metric));
                }
            }
        }
        out
    }

    pub fn met_by(&self, trial: &TrialResult) -> bool {
        self.misses(trial).is_empty()
    }
}

/// The trainee's standing against one gate.
#[derive(Clone, Debug, PartialEq)]
pub struct GateProgress {
    pub gate: Gate,
    pub attempts: usize,
    /// Attempts meeting the gate in a row, up to the latest (capped at [`CONSECUTIVE`] once passed).
    pub streak: usize,
    /// Met on [`CONSECUTIVE`] consecutive attempts at some point.
    pub passed: bool,
    /// Not yet passed: the part of the gate the latest attempts missed most often (of the
    /// last five), and how many of them missed it.
    pub holding_back: Option<(Miss, usize)>,
}

/// A demonstration as the station would see it: its positions every control period, then the
/// hand held still at the last one, until the practice engine ends the trial.
fn expert_trial(
    positions: &[twin::joints::JointVector],
    target: TargetId,
    rules: &Rules,
    scorer: &Scorer,
) -> Option<TrialResult> {
    let last = *positions.last()?;
    single_trial(rules, target, scorer, CONTROL_PERIOD, |t| {
        let k = (t / CONTROL_PERIOD).round() as usize;
        *positions.get(k).unwrap_or(&last)
    })
}

/// The gate of every task the bundle has expert demonstrations for.
pub fn expert_gates(bundle: &Bundle, scorer: &Scorer, rules: &Rules) -> Vec<Gate> {
    let mut gates = Vec::new();
    for target in TargetId::all() {
        let Some(experts) = bundle
            .evaluation
            .get(&target.to_string())
            .and_then(|k| k.get("expert"))
        else {
            continue;
        };
        let trials: Vec<TrialResult> = experts
            .iter()
            .filter_map(|e| expert_trial(&e.positions, target, rules, scorer))
            .filter(|t| t.outcome == Outcome::Reached)
            .collect();
        if trials.is_empty() {
            continue;
        }
        let (t_mean, t_sd) =
            twin::stats::mean_std(&trials.iter().map(|t| t.time_s).collect::<Vec<_>>());
        let (s_mean, s_sd) =
            twin::stats::mean_std(&trials.iter().map(|t| t.score).collect::<Vec<_>>());
        let limits = GATED
            .iter()
            .map(|&metric| {
                let values: Vec<f64> = trials
                    .iter()
                    .filter_map(|t| t.debrief.as_ref().map(|d| metric.of(&d.metrics)))
                    .collect();
                let (mean, sd) = twin::stats::mean_std(&values);
                // At least the measure's own resolution above the experts' mean: five experts
                // who all overshot by nothing must not make a 0.1 mm overshoot a miss.
                (metric, mean + (2.0 * sd).max(metric.resolution()))
            })
            .collect();
        gates.push(Gate {
            target,
            max_time_s: t_mean + 2.0 * t_sd,
            min_score: s_mean - 2.0 * s_sd,
            experts: trials.len(),
            limits,
        });
    }
    gates
}

/// Progress on `gate` from the trainee's trials, oldest first (other targets' trials ignored).
pub fn progress(gate: &Gate, trials: &[TrialResult]) -> GateProgress {
    let attempts: Vec<&TrialResult> = trials
        .iter()
        .filter(|t| t.target.as_deref() == Some(gate.target.to_string().as_str()))
        .collect();
    let (mut streak, mut passed) = (0, false);
    for t in &attempts {
        streak = if gate.met_by(t) { streak + 1 } else { 0 };
        passed |= streak >= CONSECUTIVE;
    }
    let mut counts: std::collections::BTreeMap<Miss, usize> = Default::default();
    for t in attempts.iter().rev().take(5) {
        for m in gate.misses(t) {
            *counts.entry(m).or_default() += 1;
        }
    }
    // The most often missed; on a tie the one a trainee can act on: not reaching first, then
    // a motion measure (time and score follow from how the tip moved).
    let rank = |m: &Miss| match m {
        Miss::NotReached => 0,
        Miss::Metric(_) => 1,
        Miss::Time => 2,
        Miss::Score => 3,
    };
    let holding_back = (!passed)
        .then(|| {
            counts.into_iter().max_by(|a, b| {
                a.1.cmp(&b.1)
                    .then(rank(&b.0).cmp(&rank(&a.0)))
                    .then(b.0.cmp(&a.0))
            })
        })
        .flatten();
    GateProgress {
        gate: gate.clone(),
        attempts: attempts.len(),
        streak: streak.min(CONSECUTIVE),
        passed,
        holding_back,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trial(target: &str, outcome: Outcome, time_s: f64, score: f64) -> TrialResult {
        TrialResult {
            outcome,
            ..TrialResult::reached_for_tests(target, time_s, score)
        }
    }

    #[test]
    fn two_consecutive_attempts_pass_and_a_miss_resets_the_streak() {
        let gate = Gate {
            target: TargetId::new(3).unwrap(),
            max_time_s: 3.0,
            min_score: 40.0,
            experts: 5,
            limits: vec![(Metric::Overshoot, 3.0)],
        };
        let good = trial("T3", Outcome::Reached, 2.5, 45.0);
        let slow = trial("T3", Outcome::Reached, 3.5, 45.0);
        let other = trial("T4", Outcome::Reached, 1.0, 90.0);
        let p = progress(
            &gate,
            &[good.clone(), slow.clone(), good.clone(), other.clone()],
        );
        assert_eq!((p.attempts, p.streak, p.passed), (3, 1, false));
        let p = progress(
            &gate,
            &[good.clone(), slow, good.clone(), other, good.clone()],
        );
        assert_eq!((p.streak, p.passed), (2, true));
        assert!(!gate.met_by(&trial("T3", Outcome::TimedOut, 2.0, 50.0)));
        assert!(!gate.met_by(&trial("T3", Outcome::Reached, 2.0, 39.0)));
    }

    fn moved(overshoot_mm: f64, idle_s: f64) -> Option<learning::debrief::TrialDebrief> {
        Some(learning::debrief::TrialDebrief {
            step_scores: Vec::new(),
            metrics: learning::debrief::MotionMetrics {
                time_s: 2.0,
                reaction_s: 0.2,
                path_ratio: 1.1,
                overshoot_mm,
                submovements: 1,
                idle_s,
                tremor_mm: 0.2,
                roll_used_rad: 0.1,
                contacts: 0,
            },
            findings: Vec::new(),
            stretch: None,
            positions: Vec::new(),
        })
    }

    #[test]
    fn a_fast_trainee_who_overshoots_misses_the_gate_on_overshoot_alone() {
        let gate = Gate {
            target: TargetId::new(3).unwrap(),
            max_time_s: 3.0,
            min_score: 40.0,
            experts: 5,
            limits: vec![(Metric::Overshoot, 3.0), (Metric::Idle, 0.2)],
        };
        let fast = |overshoot, idle| TrialResult {
            debrief: moved(overshoot, idle),
            ..trial("T3", Outcome::Reached, 1.5, 70.0)
        };
        assert_eq!(
            gate.misses(&fast(12.0, 0.0)),
            vec![Miss::Metric(Metric::Overshoot)]
        );
        assert!(gate.met_by(&fast(1.0, 0.0)));
        // Five attempts: overshoot in four, idle in one: overshoot holds them back.
        let attempts = [
            fast(12.0, 0.0),
            fast(9.0, 0.5),
            fast(1.0, 0.0),
            fast(14.0, 0.0),
            fast(8.0, 0.0),
        ];
        let p = progress(&gate, &attempts);
        assert!(!p.passed);
        assert_eq!(p.holding_back, Some((Miss::Metric(Metric::Overshoot), 4)));
        assert_eq!(Miss::Metric(Metric::Overshoot).words(), "overshoot");
        // Passed: nothing is holding them back.
        let p = progress(&gate, &[fast(1.0, 0.0), fast(1.0, 0.0)]);
        assert_eq!((p.passed, p.holding_back), (true, None));
        // Without a debrief (no discriminator) only time and score count.
        assert!(gate.met_by(&trial("T3", Outcome::Reached, 1.5, 70.0)));
    }

    #[test]
    fn the_shipped_experts_define_a_gate_for_every_task_and_meet_it() {
        let bundle = crate::models::shipped_bundle();
        let scorer = Scorer::new(&bundle.discriminator);
        let rules = Rules::default();
        let gates = expert_gates(&bundle, &scorer, &rules);
        assert_eq!(gates.len(), 12);
        for g in &gates {
            eprintln!(
                "{}: time ≤ {:.2} s, score ≥ {:.1} ({} experts), {:?}",
                g.target, g.max_time_s, g.min_score, g.experts, g.limits
            );
            assert_eq!(g.limits.len(), GATED.len());
            assert!(
                g.max_time_s.is_finite() && g.max_time_s > rules.hold_s && g.max_time_s < 10.0,
                "{g:?}"
            );
            assert!(g.min_score.is_finite(), "{g:?}");
            // Most of the experts' own attempts meet it (mean ± 2 SD).
            let experts = &bundle.evaluation[&g.target.to_string()]["expert"];
            let met = experts
                .iter()
                .filter_map(|e| expert_trial(&e.positions, g.target, &rules, &scorer))
                .filter(|t| g.met_by(t))
                .count();
            assert!(met * 5 >= g.experts * 4, "{g:?}: {met} experts meet it");
        }
    }
}
