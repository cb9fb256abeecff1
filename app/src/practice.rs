//! Practice, the engine: trials over the rig's measured samples, with the attempted target
//! recognised on the fly (free order, as in the paper), the live `D_w` and eq. (6) score, path
//! length and contacts, and the trial's end (reached and held, or timed out: a failure, N_f).
//!
//! Plain Rust, fed one rig sample at a time; the Bevy plugin ([`crate::session`]) owns it,
//! records what it decides, and shows it.

use learning::scoring::{LiveScore, Scorer};
use serde::{Deserialize, Serialize};
use twin::board::{CONTROL_PERIOD, TargetId};
use twin::joints::JointVector;
use twin::kinematics::forward;

/// Path length is counted over tip positions this far apart.
pub const PATH_STEP_M: f64 = 0.001;

/// What counts as a reach, and the instructor's settings.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Rules {
    /// The tip must come within this distance of the target…
    pub reach_radius_m: f64,
    /// …and stay there this long.
    pub hold_s: f64,
    /// A trial not completed in this time is a failure.
    pub timeout_s: f64,
    /// Eq. (6) weights: `c5·D_w − c6·Time`.
    pub c5: f64,
    pub c6: f64,
}

impl Default for Rules {
    fn default() -> Self {
        Rules {
            reach_radius_m: 0.003,
            hold_s: 0.5,
            timeout_s: 30.0,
            c5: 100.0,
            c6: 2.0,
        }
    }
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Reached,
    /// Time ran out: counts in N_f.
    TimedOut,
    /// The trial could not go on (rig fault, link lost, emergency stop); kept and marked.
    Interrupted,
}

/// A finished trial, as recorded and shown.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TrialResult {
    pub index: usize,
    /// The target attempted (recognised), if any was approached.
    pub target: Option<String>,
    pub outcome: Outcome,
    pub time_s: f64,
    /// `D_w` of the attempt (None without a discriminator).
    pub d_w: Option<f64>,
    /// Eq. (6) with the session's c5, c6; time-only (`−c6·Time`) without a discriminator.
    pub score: f64,
    pub path_length_m: f64,
    pub contacts: u32,
    /// Why an interrupted trial stopped.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    /// What the trainee can act on: the motion metrics against the experts' range on the
    /// task, and where the most of D_w was lost (None without a discriminator or a target).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub debrief: Option<learning::debrief::TrialDebrief>,
}

#[cfg(test)]
impl TrialResult {
    /// A reached trial of the tests of gates, courses, the lab and the report: D_w 0.5, no
    /// debrief; a test changes the field it is about.
    pub(crate) fn reached_for_tests(target: &str, time_s: f64, score: f64) -> TrialResult {
        TrialResult {
            index: 0,
            target: Some(target.into()),
            outcome: Outcome::Reached,
            time_s,
            d_w: Some(0.5),
            score,
            path_length_m: 0.1,
            contacts: 0,
            note: None,
            debrief: None,
        }
    }
}

/// The trial in progress, as the live panels show it.
#[derive(Clone, Debug)]
pub struct Live {
    pub index: usize,
    pub elapsed_s: f64,
    pub attempted: Option<TargetId>,
    pub distance_m: Option<f64>,
    pub d_w: Option<f64>,
    pub score: Option<f64>,
    pub path_length_m: f64,
    pub contacts: u32,
}

struct Trial {
    index: usize,
    started_s: f64,
    last_tip: Option<nalgebra::Vector3<f64>>,
    /// The tip every 10 mm of travel or so (for the 3-D review), bounded.
    path: Vec<nalgebra::Vector3<f64>>,
    path_length_m: f64,
    contacts: u32,
    /// One live `D_w` per remaining target: which one the trial was for is known only at the
    /// end, and scoring all of them costs a few microseconds per tick.
    scores: Vec<LiveScore>,
    next_tick_s: f64,
    attempted: Option<TargetId>,
    within_since: Option<f64>,
}

/// One trial at `target` alone with the hand at `hand(t)` every `period_s`, until the engine
/// ends it (at the latest at its time-out): how recorded or synthetic hands (the experts'
/// demonstrations, graded synthetic trainees) are scored exactly as a trainee is.
pub fn single_trial(
    rules: &Rules,
    target: TargetId,
    scorer: &Scorer,
    period_s: f64,
    mut hand: impl FnMut(f64) -> JointVector,
) -> Option<TrialResult> {
    let mut practice = Practice::new(rules.clone(), vec![target], Some(scorer.clone()));
    // One period past the time-out is enough: the engine ends every trial by then.
    let steps = (rules.timeout_s / period_s).ceil() as usize + 2;
    (0..steps).find_map(|k| {
        let t = k as f64 * period_s;
        practice.on_sample(t, hand(t))
    })
}

/// A practice session's trials.
pub struct Practice {
    pub rules: Rules,
    /// Targets still to do; free order: any of them may be attempted next.
    remaining: Vec<TargetId>,
    /// In order: only the first remaining target counts.
    ordered: bool,
    scorer: Option<Scorer>,
    trial: Option<Trial>,
    pub results: Vec<TrialResult>,
    now_s: f64,
    /// The finished trial's tip path, kept for the review until the next trial has one.
    last_path: Vec<nalgebra::Vector3<f64>>,
    /// The experts' range of each motion metric, per task attempted so far.
    expert_ranges: std::collections::HashMap<TargetId, learning::debrief::ExpertRanges>,
}

impl Practice {
    pub fn new(rules: Rules, targets: Vec<TargetId>, scorer: Option<Scorer>) -> Self {
        Practice {
            rules,
            remaining: targets,
            ordered: false,
            scorer,
            trial: None,
            results: Vec::new(),
            now_s: 0.0,
            last_path: Vec::new(),
            expert_ranges: Default::default(),
        }
    }

    /// Targets in the given order instead of free order.
    pub fn in_order(mut self) -> Self {
        self.ordered = true;
        self
    }

    pub fn remaining(&self) -> &[TargetId] {
        &self.remaining
    }

    pub fn finished(&self) -> bool {
        self.remaining.is_empty() && self.trial.is_none()
    }

    pub fn has_discriminator(&self) -> bool {
        self.scorer.is_some()
    }

    /// N_f so far.
    pub fn failures(&self) -> usize {
        self.results
            .iter()
            .filter(|r| r.outcome != Outcome::Reached)
            .count()
    }

    fn start_trial(&mut self, t_s: f64) {
        self.trial = Some(Trial {
            index: self.results.len(),
            started_s: t_s,
            last_tip: None,
            path: Vec::new(),
            path_length_m: 0.0,
            contacts: 0,
            scores: self.remaining.iter().map(|&t| LiveScore::new(t)).collect(),
            next_tick_s: t_s,
            attempted: None,
            within_since: None,
        });
    }

    /// A tool–board contact began (from the physics).
    pub fn contact(&mut self) {
        if let Some(trial) = &mut self.trial {
            trial.contacts += 1;
        }
    }

    /// One measured sample at rig time `t_s`. Returns the trial it finished, if any.
    pub fn on_sample(&mut self, t_s: f64, q: JointVector) -> Option<TrialResult> {
        self.now_s = t_s;
        if self.remaining.is_empty() {
            return None;
        }
        if self.trial.is_none() {
            self.start_trial(t_s);
        }
        let rules = self.rules.clone();
        let trial = self.trial.as_mut().expect("started");
        let tip = forward(&q);
        trial.last_tip = Some(tip);
        // Path length over points 1 mm apart: the encoders' noise at 100 Hz would otherwise
        // add metres of "path" to a tool held still.
        match trial.path.last() {
            None => trial.path.push(tip),
            Some(p) if (p - tip).norm() > PATH_STEP_M => {
                trial.path_length_m += (p - tip).norm();
                if trial.path.len() < 20_000 {
                    trial.path.push(tip);
                }
            }
            _ => {}
        }
        // The live score runs on the 50 ms grid the discriminator was trained on.
        if let Some(scorer) = &self.scorer {
            while t_s + 1e-9 >= trial.next_tick_s {
                for s in &mut trial.scores {
                    s.push(scorer, q);
                }
                trial.next_tick_s += CONTROL_PERIOD;
            }
        }
        // Free order: the attempt is for the remaining target nearest the tip.
        let candidates = if self.ordered {
            &self.remaining[..1]
        } else {
            &self.remaining[..]
        };
        let (nearest, distance) = candidates
            .iter()
            .map(|&t| (t, (t.position() - tip).norm()))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .expect("targets remain");
        trial.attempted = Some(nearest);
        if distance <= rules.reach_radius_m {
            let since = *trial.within_since.get_or_insert(t_s);
            if t_s - since >= rules.hold_s {
                return Some(self.finish(Outcome::Reached, None));
            }
        } else {
            trial.within_since = None;
        }
        if t_s - trial.started_s >= rules.timeout_s {
            return Some(self.finish(Outcome::TimedOut, None));
        }
        None
    }

    /// Ends the trial in progress as interrupted (fault, lost link, emergency stop).
    pub fn interrupt(&mut self, why: &str) -> Option<TrialResult> {
        self.trial.as_ref()?;
        Some(self.finish(Outcome::Interrupted, Some(why.to_string())))
    }

    fn finish(&mut self, outcome: Outcome, note: Option<String>) -> TrialResult {
        let trial = self.trial.take().expect("a trial in progress");
        let time_s = self.now_s - trial.started_s;
        self.last_path = trial.path.clone();
        let attempted_score = trial
            .attempted
            .and_then(|t| trial.scores.iter().find(|s| s.target() == t));
        let d_w = attempted_score.and_then(LiveScore::d_w);
        // The debrief reads the same samples and step scores D_w averaged; the experts'
        // ranges for a task are measured once, at its first trial (a few milliseconds).
        let debrief = attempted_score.filter(|s| s.d_w().is_some()).map(|s| {
            let target = s.target();
            let experts = self
                .expert_ranges
                .entry(target)
                .or_insert_with(|| learning::debrief::ExpertRanges::measure(target, 6));
            learning::debrief::debrief_trial(s.positions(), target, s.step_scores(), experts)
        });
        let score = match d_w {
            Some(d) => learning::scoring::live_score(d, time_s, self.rules.c5, self.rules.c6),
            None => -self.rules.c6 * time_s,
        };
        if outcome == Outcome::Reached {
            let done = trial.attempted.expect("reached something");
            self.remaining.retain(|&t| t != done);
        }
        let result = TrialResult {
            index: trial.index,
            target: trial.attempted.map(|t| t.to_string()),
            outcome,
            time_s,
            d_w,
            score,
            path_length_m: trial.path_length_m,
            contacts: trial.contacts,
            note,
            debrief,
        };
        self.results.push(result.clone());
        result
    }

    /// The tip's path in the trial in progress (or the last one), for the 3-D view.
    pub fn trial_path(&self) -> &[nalgebra::Vector3<f64>] {
        self.trial
            .as_ref()
            .map(|t| t.path.as_slice())
            .unwrap_or(&[])
    }

    /// The trial in progress for the live panels.
    pub fn live(&self) -> Option<Live> {
        let trial = self.trial.as_ref()?;
        let d_w = trial
            .attempted
            .and_then(|t| trial.scores.iter().find(|s| s.target() == t))
            .and_then(LiveScore::d_w);
        let elapsed_s = self.now_s - trial.started_s;
        Some(Live {
            index: trial.index,
            elapsed_s,
            attempted: trial.attempted,
            distance_m: trial
                .attempted
                .zip(trial.last_tip)
                .map(|(t, tip)| (t.position() - tip).norm()),
            d_w,
            score: d_w
                .map(|d| learning::scoring::live_score(d, elapsed_s, self.rules.c5, self.rules.c6)),
            path_length_m: trial.path_length_m,
            contacts: trial.contacts,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use twin::board::HOME;
    use twin::kinematics::inverse;

    fn pose_at(t: TargetId) -> JointVector {
        inverse(&t.position(), 0.0).unwrap()
    }

    /// Moves from `from` to `to` in `steps` samples at 10 ms, then holds for `hold` samples.
    fn glide(
        p: &mut Practice,
        t0: &mut f64,
        from: JointVector,
        to: JointVector,
        steps: usize,
        hold: usize,
    ) -> Vec<TrialResult> {
        let mut out = Vec::new();
        for i in 0..=steps + hold {
            let f = (i.min(steps)) as f64 / steps as f64;
            let q: JointVector = std::array::from_fn(|j| from[j] + f * (to[j] - from[j]));
            *t0 += 0.01;
            out.extend(p.on_sample(*t0, q));
        }
        out
    }

    #[test]
    fn free_order_trials_end_when_a_target_is_reached_and_held() {
        let targets: Vec<TargetId> = [2, 5].map(|i| TargetId::new(i).unwrap()).to_vec();
        let mut p = Practice::new(Rules::default(), targets.clone(), None);
        let mut t = 0.0;
        // The trainee goes for T5 first (free order), then T2.
        let r1 = glide(&mut p, &mut t, HOME, pose_at(targets[1]), 150, 60);
        assert_eq!(r1.len(), 1);
        assert_eq!(r1[0].outcome, Outcome::Reached);
        assert_eq!(r1[0].target.as_deref(), Some("T5"));
        // Within 3 mm a little before the glide ends at 1.5 s, then held 0.5 s.
        assert!(
            r1[0].time_s > 1.9 && r1[0].time_s <= 2.0,
            "{}",
            r1[0].time_s
        );
        // Path: home to the target, about the straight-line distance.
        let straight = (targets[1].position() - forward(&HOME)).norm();
        assert!(r1[0].path_length_m >= straight * 0.99 && r1[0].path_length_m < straight * 1.3);
        // Without a discriminator the score is time only.
        assert!((r1[0].score - (-2.0 * r1[0].time_s)).abs() < 1e-9 && r1[0].d_w.is_none());
        assert_eq!(p.remaining(), &targets[..1]);
        let r2 = glide(
            &mut p,
            &mut t,
            pose_at(targets[1]),
            pose_at(targets[0]),
            150,
            60,
        );
        assert_eq!(r2[0].target.as_deref(), Some("T2"));
        assert!(p.finished());
        assert_eq!(p.failures(), 0);
    }

    #[test]
    fn passing_through_is_not_holding_and_time_runs_out() {
        let target = TargetId::new(0).unwrap();
        let rules = Rules {
            timeout_s: 3.0,
            ..Rules::default()
        };
        let mut p = Practice::new(rules, vec![target], None);
        let mut t = 0.0;
        // Reach the target and leave at once, twice, then wander: never held for 0.5 s.
        let mut results = glide(&mut p, &mut t, HOME, pose_at(target), 50, 10);
        results.extend(glide(&mut p, &mut t, pose_at(target), HOME, 50, 0));
        results.extend(glide(&mut p, &mut t, HOME, pose_at(target), 50, 10));
        results.extend(glide(&mut p, &mut t, pose_at(target), HOME, 50, 200));
        assert_eq!(results.len(), 1);
        assert_eq!(results[0].outcome, Outcome::TimedOut);
        assert!((results[0].time_s - 3.0).abs() < 0.011);
        assert_eq!(p.failures(), 1);
        // The target is still to do, and the samples after the time-out began a new trial.
        assert_eq!(p.remaining(), &[target]);
        p.on_sample(t + 0.01, HOME);
        assert_eq!(p.live().unwrap().index, 1);
        // An emergency stop mid-trial keeps it, marked.
        p.contact();
        let r = p.interrupt("emergency stop").unwrap();
        assert_eq!(r.outcome, Outcome::Interrupted);
        assert_eq!(r.contacts, 1);
        assert_eq!(r.note.as_deref(), Some("emergency stop"));
        assert_eq!(p.results.len(), 2);
    }

    #[test]
    fn a_tool_held_still_has_no_path_length_despite_encoder_noise() {
        let mut p = Practice::new(Rules::default(), vec![TargetId::new(3).unwrap()], None);
        let mut noise = twin::noise::NoiseSource::new(1);
        for i in 0..2000 {
            // About ±0.1 mm at the tip.
            let q: JointVector =
                std::array::from_fn(|j| HOME[j] + 3e-4 * noise.gaussian() * (j < 2) as u8 as f64);
            p.on_sample(i as f64 * 0.01, q);
        }
        assert!(
            p.live().unwrap().path_length_m < 0.002,
            "{}",
            p.live().unwrap().path_length_m
        );
    }
}
