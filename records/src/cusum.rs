//! Learning curves by CUSUM, the way surgical education shows when a trainee has become
//! proficient at a task. Each attempt is a success or a failure (a failure: the attempt
//! missed a gated benchmark); the curve climbs by `1 − s` on a failure and falls by `s` on a
//! success, so a trainee failing at the acceptable rate `p0` drifts down and one at the
//! unacceptable rate `p1` drifts up. `s = Q/(P+Q)` with `P = ln(p1/p0)` and
//! `Q = ln((1−p0)/(1−p1))`, the weight at which the two rates' log-likelihoods balance.
//!
//! Proficiency is called when the curve has fallen `h` below its own highest point so far
//! (Page's form, as the learning-curve CUSUM uses it: failures while learning need not be paid
//! back before a later run of successes counts). Measured from the highest point, runs of
//! successes happen by chance even to a trainee at `p1`, and more often the more attempts
//! there are: the limit Wald's test would give (`ln((1−α)/β)/(P+Q)`, 1.15 for α = 0.05,
//! β = 0.20) calls most simulated trainees failing 30 % of the time proficient within 60
//! attempts (the test `walds_limit_calls_most_poor_trainees_proficient_over_a_long_run`). So `h` is chosen for the
//! lab's own numbers instead: the lowest limit at which a trainee failing at `p1` is called
//! proficient within `horizon` attempts no more often than `alpha`, found over simulated
//! trainees (a fixed seed: the same settings always give the same limit), and the chance
//! that a trainee at `p0` is called within the horizon is measured the same way and reported
//! with it.

use serde::{Deserialize, Serialize};

/// The rates a lab decides on.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CusumSettings {
    /// Failure rate still acceptable (p0), e.g. 0.10.
    pub acceptable: f64,
    /// Failure rate not acceptable (p1), e.g. 0.30; above `acceptable`.
    pub unacceptable: f64,
    /// Most often a trainee failing at `unacceptable` may be called proficient within the
    /// horizon, e.g. 0.05.
    pub alpha: f64,
    /// Attempts over which `alpha` holds, e.g. 50.
    pub horizon: usize,
}

impl Default for CusumSettings {
    fn default() -> Self {
        CusumSettings {
            acceptable: 0.10,
            unacceptable: 0.30,
            alpha: 0.05,
            horizon: 50,
        }
    }
}

/// Simulated trainees per rate when the limit is chosen.
const SIMULATED: usize = 4000;

impl CusumSettings {
    /// Why these settings make no test (the field named), or nothing.
    pub fn check(&self) -> Result<(), String> {
        let unit = |name: &str, v: f64| {
            if v > 0.0 && v < 1.0 {
                Ok(())
            } else {
                Err(format!("{name} must lie strictly between 0 and 1, not {v}"))
            }
        };
        unit("acceptable", self.acceptable)?;
        unit("unacceptable", self.unacceptable)?;
        unit("alpha", self.alpha)?;
        if self.unacceptable <= self.acceptable {
            return Err(format!(
                "unacceptable ({}) must be above acceptable ({})",
                self.unacceptable, self.acceptable
            ));
        }
        if !(5..=10_000).contains(&self.horizon) {
            return Err(format!(
                "horizon must be 5 to 10000 attempts, not {}",
                self.horizon
            ));
        }
        Ok(())
    }

    /// The fall per success, `s`.
    pub fn step(&self) -> f64 {
        let p = (self.unacceptable / self.acceptable).ln();
        let q = ((1.0 - self.acceptable) / (1.0 - self.unacceptable)).ln();
        q / (p + q)
    }
}

/// A CUSUM test ready to draw curves: `s`, the limit, and what the limit was measured to do.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CusumTest {
    pub settings: CusumSettings,
    /// The fall per success (a failure climbs by `1 − s`).
    pub s: f64,
    /// How far the curve must fall from its highest point for proficiency.
    pub h: f64,
    /// Simulated trainees failing at `unacceptable` called proficient within the horizon
    /// (at most `alpha`).
    pub false_call_rate: f64,
    /// Simulated trainees failing at `acceptable` called proficient within the horizon.
    pub detection_rate: f64,
}

/// One trainee's curve on one task.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Curve {
    /// The curve after each attempt, attempt 1 first (it starts from 0 before it).
    pub values: Vec<f64>,
    /// The first attempt (1-based) at which the curve had fallen `h`: proficient from there.
    pub proficient_at: Option<usize>,
}

/// The curve of `failures` (`true`: a failure), oldest first, against limit `h`.
pub fn curve(failures: &[bool], s: f64, h: f64) -> Curve {
    let mut values = Vec::with_capacity(failures.len());
    let (mut c, mut highest) = (0.0f64, 0.0f64);
    let mut proficient_at = None;
    for (i, &failed) in failures.iter().enumerate() {
        c += if failed { 1.0 - s } else { -s };
        highest = highest.max(c);
        // A hair of slack: a fall of exactly h counts, whatever the rounding.
        if proficient_at.is_none() && highest - c >= h - 1e-9 {
            proficient_at = Some(i + 1);
        }
        values.push(c);
    }
    Curve {
        values,
        proficient_at,
    }
}

/// A fixed stream of uniform numbers (xorshift64): the limit is the same on every machine.
struct Uniform(u64);

impl Uniform {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// For each simulated trainee failing at `rate`, the greatest fall from its highest point
/// within `horizon` attempts (the limit calls it proficient exactly when `h` ≤ that fall).
fn greatest_falls(rate: f64, s: f64, horizon: usize, seed: u64) -> Vec<f64> {
    let mut u = Uniform(seed);
    (0..SIMULATED)
        .map(|_| {
            let (mut c, mut highest, mut fall) = (0.0f64, 0.0f64, 0.0f64);
            for _ in 0..horizon {
                c += if u.next() < rate { 1.0 - s } else { -s };
                highest = highest.max(c);
                fall = fall.max(highest - c);
            }
            fall
        })
        .collect()
}

impl CusumTest {
    /// The test for these settings: the lowest limit whose false-call rate over simulated
    /// trainees at `unacceptable` is at most `alpha`.
    pub fn new(settings: CusumSettings) -> Result<CusumTest, String> {
        settings.check()?;
        let s = settings.step();
        let mut poor = greatest_falls(
            settings.unacceptable,
            s,
            settings.horizon,
            0x9e37_79b9_7f4a_7c15,
        );
        poor.sort_by(f64::total_cmp);
        // Called when fall ≥ h: the limit just above the (1 − alpha) quantile of the falls.
        let allowed = (settings.alpha * SIMULATED as f64).floor() as usize;
        let h = poor[SIMULATED - 1 - allowed.min(SIMULATED - 1)] + 1e-6;
        let rate = |falls: &[f64]| {
            falls.iter().filter(|&&f| f >= h - 1e-9).count() as f64 / falls.len() as f64
        };
        let good = greatest_falls(
            settings.acceptable,
            s,
            settings.horizon,
            0xd1b5_4a32_d192_ed03,
        );
        Ok(CusumTest {
            settings,
            s,
            h,
            false_call_rate: rate(&poor),
            detection_rate: rate(&good),
        })
    }

    /// The curve of `failures` under this test.
    pub fn curve(&self, failures: &[bool]) -> Curve {
        curve(failures, self.s, self.h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Worked by hand with p0 = 0.10, p1 = 0.30: P = ln 3 = 1.098612, Q = ln(0.9/0.7) =
    /// 0.251314, s = 0.251314 / 1.349927 = 0.186169. Attempts F S F then successes: 0.813831,
    /// 0.627662, 1.441493 (the highest), then down 0.186169 each. With h = 1.5, a fall of 1.5
    /// needs ceil(1.5 / 0.186169) = ceil(8.06) = 9 successes after the third attempt: attempt
    /// 12, where the curve is 1.441493 − 9 × 0.186169 = −0.234028.
    #[test]
    fn a_hand_worked_learning_curve() {
        let s = CusumSettings::default().step();
        assert!((s - 0.186169).abs() < 1e-6, "{s}");
        let mut attempts = vec![true, false, true];
        attempts.extend([false; 12]);
        let c = curve(&attempts, s, 1.5);
        assert!((c.values[0] - 0.813831).abs() < 1e-6);
        assert!((c.values[1] - 0.627662).abs() < 1e-6);
        assert!((c.values[2] - 1.441493).abs() < 1e-6);
        assert!((c.values[11] - -0.234028).abs() < 1e-6, "{}", c.values[11]);
        assert_eq!(c.proficient_at, Some(12));
        // Eight successes fall 1.489352 < 1.5: not yet.
        assert_eq!(curve(&attempts[..11], s, 1.5).proficient_at, None);
        // A failure in the run (attempt 8) lifts the curve to 1.441493 − 4 × 0.186169 +
        // 0.813831 = 1.510648, above the earlier highest: the fall counts from there, 9 more
        // successes, attempt 17.
        let mut broken = vec![true, false, true, false, false, false, false, true];
        broken.extend([false; 9]);
        let c = curve(&broken, s, 1.5);
        assert!((c.values[7] - 1.510648).abs() < 1e-6, "{}", c.values[7]);
        assert_eq!(c.proficient_at, Some(17));
        assert!(curve(&[], s, 1.5).values.is_empty());
    }

    #[test]
    fn settings_that_make_no_test_are_named() {
        let bad = |f: fn(&mut CusumSettings)| {
            let mut s = CusumSettings::default();
            f(&mut s);
            CusumTest::new(s).unwrap_err()
        };
        assert!(bad(|s| s.unacceptable = 0.05).contains("unacceptable"));
        assert!(bad(|s| s.acceptable = 0.0).contains("acceptable"));
        assert!(bad(|s| s.alpha = 1.5).contains("alpha"));
        assert!(bad(|s| s.alpha = f64::NAN).contains("alpha"));
        assert!(bad(|s| s.horizon = 2).contains("horizon"));
    }

    /// Why the limit is calibrated rather than Wald's: Wald's limit for these rates
    /// (ln((1−α)/β)/(P+Q) = 1.154 with α = 0.05, β = 0.20), measured from the curve's highest
    /// point, calls most trainees failing at p1 proficient within 60 attempts (84 % on
    /// 2026-12-23, 4000 simulated trainees).
    #[test]
    fn walds_limit_calls_most_poor_trainees_proficient_over_a_long_run() {
        let settings = CusumSettings::default();
        let s = settings.step();
        let (p, q) = (
            (settings.unacceptable / settings.acceptable).ln(),
            ((1.0 - settings.acceptable) / (1.0 - settings.unacceptable)).ln(),
        );
        let wald = (0.95f64 / 0.20).ln() / (p + q);
        assert!((wald - 1.154244).abs() < 1e-6, "{wald}");
        let called = greatest_falls(settings.unacceptable, s, 60, 2026)
            .iter()
            .filter(|&&f| f >= wald - 1e-9)
            .count() as f64
            / SIMULATED as f64;
        eprintln!("Wald's limit: trainees at p1 called proficient within 60 attempts: {called:.3}");
        assert!(called > 0.5, "{called}");
    }

    /// The limit does what it says on trainees it never saw (another seed): at p1, called
    /// proficient within the horizon about alpha of the time; at p0, most of the time.
    #[test]
    fn the_limit_holds_its_rates_on_fresh_simulated_trainees() {
        for settings in [
            CusumSettings::default(),
            CusumSettings {
                acceptable: 0.05,
                unacceptable: 0.20,
                alpha: 0.10,
                horizon: 80,
            },
            CusumSettings {
                acceptable: 0.20,
                unacceptable: 0.40,
                alpha: 0.05,
                horizon: 30,
            },
        ] {
            let test = CusumTest::new(settings).unwrap();
            assert!(test.false_call_rate <= settings.alpha, "{test:?}");
            let fresh = |rate: f64| {
                greatest_falls(rate, test.s, settings.horizon, 12345)
                    .iter()
                    .filter(|&&f| f >= test.h - 1e-9)
                    .count() as f64
                    / SIMULATED as f64
            };
            let (poor, good) = (fresh(settings.unacceptable), fresh(settings.acceptable));
            eprintln!(
                "{settings:?}: h {:.3}, called at p1 {poor:.3} (fit {:.3}), at p0 {good:.3} (fit {:.3})",
                test.h, test.false_call_rate, test.detection_rate
            );
            // Sampling error of a rate near 0.05 over 4000 trainees: about 0.0035.
            assert!(poor <= settings.alpha + 0.015, "{poor}");
            assert!(good > poor + 0.3, "{good} vs {poor}");
            assert!((good - test.detection_rate).abs() < 0.03);
            // The same settings, the same limit.
            assert_eq!(CusumTest::new(settings).unwrap().h, test.h);
        }
    }
}
