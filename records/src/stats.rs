//! Two-sample t-tests from summary statistics (paper §IV-D, Table I), the study score eq. (7)
//! and summaries of samples.

use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, StudentsT};

/// A sample as published tables give it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub mean: f64,
    /// Sample standard deviation (n − 1 in the denominator).
    pub sd: f64,
    pub n: usize,
}

impl Summary {
    /// The summary of `xs` (sample standard deviation); `None` for fewer than two values.
    pub fn of(xs: &[f64]) -> Option<Summary> {
        if xs.len() < 2 {
            return None;
        }
        let (mean, sd) = twin::stats::mean_std(xs);
        Some(Summary {
            mean,
            sd,
            n: xs.len(),
        })
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TTest {
    pub t: f64,
    pub df: f64,
    pub p_two_sided: f64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StatsError {
    #[error("group {0}: n must be at least 2, got {1}")]
    TooSmall(&'static str, usize),
    #[error("group {0}: the standard deviation must be finite and non-negative, got {1}")]
    BadSd(&'static str, f64),
    #[error("both groups have zero spread: the t statistic is undefined")]
    NoSpread,
}

fn check(name: &'static str, s: &Summary) -> Result<(), StatsError> {
    if s.n < 2 {
        return Err(StatsError::TooSmall(name, s.n));
    }
    if !(s.sd.is_finite() && s.sd >= 0.0) {
        return Err(StatsError::BadSd(name, s.sd));
    }
    Ok(())
}

fn two_sided(t: f64, df: f64) -> f64 {
    let dist = StudentsT::new(0.0, 1.0, df).expect("df > 0");
    (2.0 * dist.cdf(-t.abs())).min(1.0)
}

/// Student's two-sample t-test with the pooled variance (the paper's Table I).
pub fn student(a: &Summary, b: &Summary) -> Result<TTest, StatsError> {
    check("a", a)?;
    check("b", b)?;
    let (na, nb) = (a.n as f64, b.n as f64);
    let df = na + nb - 2.0;
    let pooled = ((na - 1.0) * a.sd.powi(2) + (nb - 1.0) * b.sd.powi(2)) / df;
    let se = (pooled * (1.0 / na + 1.0 / nb)).sqrt();
    if se == 0.0 {
        return Err(StatsError::NoSpread);
    }
    let t = (a.mean - b.mean) / se;
    Ok(TTest {
        t,
        df,
        p_two_sided: two_sided(t, df),
    })
}

/// Welch's t-test (unequal variances), with the Welch–Satterthwaite degrees of freedom.
pub fn welch(a: &Summary, b: &Summary) -> Result<TTest, StatsError> {
    check("a", a)?;
    check("b", b)?;
    let (va, vb) = (a.sd.powi(2) / a.n as f64, b.sd.powi(2) / b.n as f64);
    let se = (va + vb).sqrt();
    if se == 0.0 {
        return Err(StatsError::NoSpread);
    }
    let df =
        (va + vb).powi(2) / (va.powi(2) / (a.n as f64 - 1.0) + vb.powi(2) / (b.n as f64 - 1.0));
    let t = (a.mean - b.mean) / se;
    Ok(TTest {
        t,
        df,
        p_two_sided: two_sided(t, df),
    })
}

/// The study score, eq. (7): `c7 − time − c8 · N_f` (c7 = 300, c8 = 100 in the paper).
pub fn study_score(c7: f64, c8: f64, total_time_s: f64, failures: usize) -> f64 {
    c7 - total_time_s - c8 * failures as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    const STATION: Summary = Summary {
        mean: 178.48,
        sd: 86.97,
        n: 25,
    };
    const BOX: Summary = Summary {
        mean: 101.96,
        sd: 75.97,
        n: 25,
    };

    #[test]
    fn table_one_is_reproduced() {
        let r = student(&STATION, &BOX).unwrap();
        assert!((r.t - 3.313).abs() < 5e-4, "t = {}", r.t);
        assert_eq!(r.df, 48.0);
        assert!(r.p_two_sided < 0.005);
        // scipy.stats.ttest_ind_from_stats(178.48, 86.97, 25, 101.96, 75.97, 25):
        // t = 3.313178572163131, p = 0.0017595172167308643.
        assert!((r.t - 3.313178572163131).abs() < 1e-9);
        assert!((r.p_two_sided - 0.0017595172167308643).abs() < 1e-9);
    }

    #[test]
    fn both_variants_match_independent_values() {
        // scipy, equal_var=False: t = 3.313178572163131, p = 0.0017775541418238016, df 47.14826.
        let w = welch(&STATION, &BOX).unwrap();
        assert!((w.t - 3.313178572163131).abs() < 1e-9);
        assert!((w.df - 47.1482620543269).abs() < 1e-9);
        assert!((w.p_two_sided - 0.0017775541418238016).abs() < 1e-9);
        // Unequal sizes and spreads, where the two differ: scipy gives
        // Student t = -1.3459547551454139, p = 0.1926687499013815;
        // Welch t = -1.6984155512168935, p = 0.10489503753384327, df 20.050847457627125.
        let (a, b) = (
            Summary {
                mean: 10.0,
                sd: 2.0,
                n: 8,
            },
            Summary {
                mean: 12.5,
                sd: 5.0,
                n: 15,
            },
        );
        let s = student(&a, &b).unwrap();
        assert!(
            (s.t + 1.3459547551454139).abs() < 1e-9
                && (s.p_two_sided - 0.1926687499013815).abs() < 1e-9
        );
        let w = welch(&a, &b).unwrap();
        assert!(
            (w.t + 1.6984155512168935).abs() < 1e-9
                && (w.p_two_sided - 0.10489503753384327).abs() < 1e-9
        );
        assert!((w.df - 20.050847457627125).abs() < 1e-9);
    }

    #[test]
    fn bad_summaries_are_refused() {
        let one = Summary {
            mean: 1.0,
            sd: 1.0,
            n: 1,
        };
        assert_eq!(student(&one, &BOX), Err(StatsError::TooSmall("a", 1)));
        let flat = Summary {
            mean: 1.0,
            sd: 0.0,
            n: 5,
        };
        assert_eq!(welch(&flat, &flat), Err(StatsError::NoSpread));
        assert!(matches!(
            student(
                &BOX,
                &Summary {
                    sd: f64::NAN,
                    ..BOX
                }
            ),
            Err(StatsError::BadSd("b", _))
        ));
        let s = Summary::of(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert!((s.mean - 2.5).abs() < 1e-12 && (s.sd - 1.2909944487358056).abs() < 1e-12);
        assert_eq!(study_score(300.0, 100.0, 95.5, 1), 104.5);
    }
}
