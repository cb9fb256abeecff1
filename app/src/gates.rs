//! Proficiency gates, as commercial trainers have them: per task, a time and a score the
//! synthetic experts reach (their mean time + 2 SD, their mean eq. (6) score − 2 SD), to be
//! met on two consecutive attempts. The experts' held-out demonstrations in the model bundle
//! are run through the same practice engine and rules as a trainee, so the gate is measured
//! the way the trainee is.

use learning::bundle::Bundle;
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
}

impl Gate {
    pub fn met_by(&self, trial: &TrialResult) -> bool {
        trial.outcome == Outcome::Reached
            && trial.time_s <= self.max_time_s
            && trial.score >= self.min_score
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
        gates.push(Gate {
            target,
            max_time_s: t_mean + 2.0 * t_sd,
            min_score: s_mean - 2.0 * s_sd,
            experts: trials.len(),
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
    GateProgress {
        gate: gate.clone(),
        attempts: attempts.len(),
        streak: streak.min(CONSECUTIVE),
        passed,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trial(target: &str, outcome: Outcome, time_s: f64, score: f64) -> TrialResult {
        TrialResult {
            index: 0,
            target: Some(target.into()),
            outcome,
            time_s,
            d_w: Some(0.5),
            score,
            path_length_m: 0.1,
            contacts: 0,
            note: None,
            debrief: None,
        }
    }

    #[test]
    fn two_consecutive_attempts_pass_and_a_miss_resets_the_streak() {
        let gate = Gate {
            target: TargetId::new(3).unwrap(),
            max_time_s: 3.0,
            min_score: 40.0,
            experts: 5,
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

    #[test]
    fn the_shipped_experts_define_a_gate_for_every_task_and_meet_it() {
        let bundle = crate::models::shipped_bundle();
        let scorer = Scorer::new(&bundle.discriminator);
        let rules = Rules::default();
        let gates = expert_gates(&bundle, &scorer, &rules);
        assert_eq!(gates.len(), 12);
        for g in &gates {
            eprintln!(
                "{}: time ≤ {:.2} s, score ≥ {:.1} ({} experts)",
                g.target, g.max_time_s, g.min_score, g.experts
            );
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
