//! Trajectory correction (paper §III-E): the reward cannot see the roll (the handle), so a PPO
//! trajectory's roll is whatever its policy drifted to. A corrected trajectory keeps PPO's
//! pitch, yaw and insertion exactly and takes the roll from an expert demonstration of the same
//! task, aligned in time (sample `i` of the result is at `i · period` in both).
//!
//! On the rig the same thing happens live: the PPO trajectory is replayed with the roll joint
//! free (`rig replay --free roll`) while an expert turns only the handle, and the recorded roll
//! is what this function receives as `expert`.

use twin::joints::Joint;
use twin::trajectory::Trajectory;

const ROLL: usize = 3;
const _: () = assert!(Joint::Roll as usize == ROLL);

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CorrectionError {
    #[error("the {0} trajectory is empty")]
    Empty(&'static str),
    #[error("the expert roll covers {expert:.3} s but the PPO trajectory lasts {ppo:.3} s")]
    TooShort { expert: f64, ppo: f64 },
}

/// PPO's trajectory with the expert's roll (positions, and commands where PPO has them).
pub fn correct(ppo: &Trajectory, expert: &Trajectory) -> Result<Trajectory, CorrectionError> {
    if ppo.is_empty() {
        return Err(CorrectionError::Empty("PPO"));
    }
    if expert.is_empty() {
        return Err(CorrectionError::Empty("expert"));
    }
    // A tolerance of half a sample: recordings end on the sample grid of their own clock.
    if expert.duration() + 0.5 * expert.period < ppo.duration() {
        return Err(CorrectionError::TooShort {
            expert: expert.duration(),
            ppo: ppo.duration(),
        });
    }
    // On a shared sample grid the expert's samples are taken as they are; otherwise the roll is
    // interpolated at PPO's sample times.
    let same_grid = (ppo.period - expert.period).abs() < 1e-12;
    let roll_at = |i: usize| {
        if same_grid {
            expert.positions[i.min(expert.len() - 1)][ROLL]
        } else {
            expert.sample(i as f64 * ppo.period)[ROLL]
        }
    };
    let mut out = ppo.clone();
    for (i, q) in out.positions.iter_mut().enumerate() {
        q[ROLL] = roll_at(i);
    }
    for (i, u) in out.commands.iter_mut().enumerate() {
        u[ROLL] = (roll_at(i + 1) - roll_at(i)) / ppo.period;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{EnvConfig, evaluate};
    use crate::experts::{ExpertStyle, demonstrate};
    use twin::board::TargetId;

    #[test]
    fn correction_keeps_ppo_joints_bit_for_bit_and_takes_the_expert_roll() {
        let config = EnvConfig::nominal(
            twin::true_model::default_true_model(),
            TargetId::new(5).unwrap(),
        );
        // A stand-in for PPO whose roll wanders, as the reward-blind policy's does.
        let ppo =
            evaluate(&config, |_, t| [-0.6, 0.4, 0.1, (t as f64 * 0.4).sin()]).to_trajectory();
        let expert = demonstrate(&config, ExpertStyle::Steady, 2)
            .episode
            .to_trajectory();
        let corrected = correct(&ppo, &expert).unwrap();
        assert_eq!(corrected.len(), ppo.len());
        for (i, (c, p)) in corrected.positions.iter().zip(&ppo.positions).enumerate() {
            for j in 0..3 {
                assert_eq!(c[j].to_bits(), p[j].to_bits(), "sample {i} joint {j}");
            }
            assert_eq!(c[ROLL], expert.positions[i][ROLL], "sample {i}");
        }
        for (c, p) in corrected.commands.iter().zip(&ppo.commands) {
            assert_eq!(&c[..3], &p[..3]);
        }
        // The roll really changed: the stand-in and the expert differ.
        assert!(
            ppo.positions
                .iter()
                .zip(&corrected.positions)
                .any(|(a, b)| (a[ROLL] - b[ROLL]).abs() > 0.1)
        );
    }

    #[test]
    fn an_expert_recording_that_ends_early_is_refused() {
        let ppo = Trajectory::new(0.05, vec![[0.0, 0.0, 0.28, 0.0]; 41]);
        let expert = Trajectory::new(0.05, vec![[0.0, 0.0, 0.28, 0.3]; 20]);
        assert!(matches!(
            correct(&ppo, &expert),
            Err(CorrectionError::TooShort { .. })
        ));
        assert_eq!(
            correct(&ppo, &Trajectory::new(0.05, vec![])),
            Err(CorrectionError::Empty("expert"))
        );
    }
}
