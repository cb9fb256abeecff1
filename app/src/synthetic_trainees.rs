//! Synthetic trainees of graded skill, for checking that the station's score ranks skill
//! (a check no peer publishes). A trainee of skill `s` (0 novice … 1 expert-like) reacts
//! late, aims off and corrects, moves slowly and shakes, each in proportion to `1 − s`; the
//! motion goes through the same practice engine, rules and discriminator as a real trainee.

use learning::scoring::Scorer;
use nalgebra::Vector3;
use twin::board::{HOME, TargetId};
use twin::kinematics::{forward, inverse};
use twin::noise::NoiseSource;

use crate::practice::{Rules, TrialResult, single_trial};

/// Sample period of the simulated hand (the rig's telemetry rate).
const PERIOD_S: f64 = 0.01;

/// Minimum-jerk blend from 0 to 1.
fn min_jerk(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)
}

/// One trainee's attempt at `target`: the tip at each sample time.
pub fn attempt(
    skill: f64,
    target: TargetId,
    rng: &mut NoiseSource,
) -> impl FnMut(f64) -> Vector3<f64> {
    let clumsiness = 1.0 - skill.clamp(0.0, 1.0);
    let start = forward(&HOME);
    let goal = target.position();
    let reaction_s = 0.15 + 0.6 * clumsiness;
    let first_s = 0.6 + 2.0 * clumsiness;
    let correction_s = 0.25 + 1.2 * clumsiness;
    let angle = std::f64::consts::TAU * rng.uniform();
    let miss = 0.025 * clumsiness * (0.5 + 0.5 * rng.uniform());
    let aim = goal + Vector3::new(miss * angle.cos(), miss * angle.sin(), 0.004 * clumsiness);
    let tremor_m = 0.0035 * clumsiness;
    let (f1, f2) = (6.0 + 4.0 * rng.uniform(), 9.0 + 3.0 * rng.uniform());
    let (p1, p2) = (
        std::f64::consts::TAU * rng.uniform(),
        std::f64::consts::TAU * rng.uniform(),
    );
    move |t: f64| {
        let moving = t - reaction_s;
        let base = if moving < first_s {
            start + (aim - start) * min_jerk(moving / first_s)
        } else {
            aim + (goal - aim) * min_jerk((moving - first_s) / correction_s)
        };
        let shake = Vector3::new(
            (std::f64::consts::TAU * f1 * t + p1).sin(),
            (std::f64::consts::TAU * f2 * t + p2).sin(),
            0.0,
        );
        base + shake * tremor_m
    }
}

/// The station's trial results for a trainee of `skill` doing every target once.
pub fn session(skill: f64, rules: &Rules, scorer: &Scorer, seed: u64) -> Vec<TrialResult> {
    let mut rng = NoiseSource::new(seed);
    let mut results = Vec::new();
    for target in TargetId::all() {
        let mut tip = attempt(skill, target, &mut rng);
        let hand = |t| inverse(&tip(t), 0.0).expect("the hand stays below the fulcrum");
        results.extend(single_trial(rules, target, scorer, PERIOD_S, hand));
    }
    results
}

/// Spearman's rank correlation (ties get their mean rank).
pub fn spearman(xs: &[f64], ys: &[f64]) -> f64 {
    fn ranks(v: &[f64]) -> Vec<f64> {
        let mut idx: Vec<usize> = (0..v.len()).collect();
        idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
        let mut r = vec![0.0; v.len()];
        let mut i = 0;
        while i < idx.len() {
            let mut j = i;
            while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
                j += 1;
            }
            for &k in &idx[i..=j] {
                r[k] = (i + j) as f64 / 2.0 + 1.0;
            }
            i = j + 1;
        }
        r
    }
    let (rx, ry) = (ranks(xs), ranks(ys));
    let n = xs.len() as f64;
    let (mx, my) = (rx.iter().sum::<f64>() / n, ry.iter().sum::<f64>() / n);
    let cov: f64 = rx.iter().zip(&ry).map(|(a, b)| (a - mx) * (b - my)).sum();
    let vx: f64 = rx.iter().map(|a| (a - mx).powi(2)).sum();
    let vy: f64 = ry.iter().map(|b| (b - my).powi(2)).sum();
    cov / (vx * vy).sqrt()
}

/// One synthetic trainee's outcome.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct SkillRow {
    pub skill: f64,
    /// Mean eq. (6) score over the twelve trials.
    pub mean_score: f64,
    /// Mean discriminator rating D_w alone.
    pub mean_d_w: f64,
    pub mean_time_s: f64,
}

/// Skill levels from novice to expert-like, each trainee's means, and Spearman's ρ between
/// skill and score (and between skill and D_w alone, the discriminator's own judgement).
pub fn validity(rules: &Rules, scorer: &Scorer, trainees: usize) -> (Vec<SkillRow>, f64, f64) {
    let rows: Vec<SkillRow> = (0..trainees)
        .map(|k| {
            let skill = k as f64 / (trainees - 1).max(1) as f64;
            let results = session(skill, rules, scorer, 1000 + k as u64);
            let n = results.len().max(1) as f64;
            SkillRow {
                skill,
                mean_score: results.iter().map(|r| r.score).sum::<f64>() / n,
                mean_d_w: results.iter().filter_map(|r| r.d_w).sum::<f64>() / n,
                mean_time_s: results.iter().map(|r| r.time_s).sum::<f64>() / n,
            }
        })
        .collect();
    let skill: Vec<f64> = rows.iter().map(|r| r.skill).collect();
    let score: Vec<f64> = rows.iter().map(|r| r.mean_score).collect();
    let d_w: Vec<f64> = rows.iter().map(|r| r.mean_d_w).collect();
    (rows, spearman(&skill, &score), spearman(&skill, &d_w))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spearman_of_known_orders() {
        assert_eq!(
            spearman(&[1.0, 2.0, 3.0, 4.0], &[10.0, 20.0, 30.0, 40.0]),
            1.0
        );
        assert_eq!(spearman(&[1.0, 2.0, 3.0, 4.0], &[4.0, 3.0, 2.0, 1.0]), -1.0);
        // One swap among five: 1 − 6·2/(5·24) = 0.9.
        assert!(
            (spearman(&[1.0, 2.0, 3.0, 4.0, 5.0], &[1.0, 2.0, 3.0, 5.0, 4.0]) - 0.9).abs() < 1e-12
        );
    }

    #[test]
    fn the_score_ranks_synthetic_trainees_by_skill() {
        let scorer = crate::models::shipped_scorer();
        let (rows, rho, rho_d_w) = validity(&Rules::default(), &scorer, 10);
        for r in &rows {
            eprintln!(
                "skill {:.2}: score {:.1}, D_w {:.3}, time {:.2} s",
                r.skill, r.mean_score, r.mean_d_w, r.mean_time_s
            );
        }
        eprintln!("Spearman ρ: score {rho:.3}, D_w alone {rho_d_w:.3}");
        assert!(rho >= 0.9, "ρ = {rho:.3}");
    }
}
