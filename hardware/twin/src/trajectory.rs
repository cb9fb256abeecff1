//! Joint trajectories: what the rig replays, what agents and experts produce, what the
//! station draws as the ghost tool. Shared by `learning` and `app`.
//!
//! File form: the measurement CSV's `t` and `q_*` columns; `u_*` columns are read when all
//! four are present (the velocity commands that produced the positions), other columns are
//! ignored.

use std::path::Path;

use nalgebra::Vector3;

use crate::csv::{Table, parse_table, table_to_csv};
use crate::error::FileError;
use crate::joints::{Joint, JointVector};
use crate::kinematics::forward;
use crate::measurement::{Measurement, q_column, u_column};

#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// Sample period, seconds.
    pub period: f64,
    /// Joint positions at `t_i = i·period`.
    pub positions: Vec<JointVector>,
    /// Velocity commands `u(t_i)`, if known; empty otherwise.
    pub commands: Vec<JointVector>,
}

impl Trajectory {
    pub fn new(period: f64, positions: Vec<JointVector>) -> Self {
        Trajectory {
            period,
            positions,
            commands: Vec::new(),
        }
    }

    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    pub fn duration(&self) -> f64 {
        self.len().saturating_sub(1) as f64 * self.period
    }

    pub fn start(&self) -> Option<JointVector> {
        self.positions.first().copied()
    }

    /// Position at time `t`, linearly interpolated, held at the ends.
    pub fn sample(&self, t: f64) -> JointVector {
        let n = self.len();
        assert!(n > 0, "empty trajectory");
        let x = (t / self.period).clamp(0.0, (n - 1) as f64);
        let i = (x.floor() as usize).min(n - 1);
        let j = (i + 1).min(n - 1);
        let f = x - i as f64;
        std::array::from_fn(|k| self.positions[i][k] * (1.0 - f) + self.positions[j][k] * f)
    }

    /// Velocity at time `t` from the neighbouring samples (the slope of [`Trajectory::sample`]).
    pub fn velocity(&self, t: f64) -> JointVector {
        let n = self.len();
        if n < 2 || t < 0.0 || t >= self.duration() {
            return [0.0; 4];
        }
        let i = ((t / self.period).floor() as usize).min(n - 2);
        std::array::from_fn(|k| (self.positions[i + 1][k] - self.positions[i][k]) / self.period)
    }

    /// Tool-tip path.
    pub fn tip_path(&self) -> Vec<Vector3<f64>> {
        self.positions.iter().map(forward).collect()
    }

    /// Path length of the tip, metres.
    pub fn tip_path_length(&self) -> f64 {
        self.tip_path()
            .windows(2)
            .map(|w| (w[1] - w[0]).norm())
            .sum()
    }

    pub fn from_measurement(m: &Measurement) -> Self {
        Trajectory {
            period: m.period,
            positions: m.positions.clone(),
            commands: m.commands.clone(),
        }
    }

    fn from_table(table: &Table) -> Self {
        let q: Vec<usize> = Joint::ALL
            .iter()
            .map(|&j| table.column_index(&q_column(j)).expect("required"))
            .collect();
        let u: Option<Vec<usize>> = Joint::ALL
            .iter()
            .map(|&j| table.column_index(&u_column(j)))
            .collect();
        Trajectory {
            period: table.period,
            positions: table
                .rows
                .iter()
                .map(|r| std::array::from_fn(|k| r[q[k]]))
                .collect(),
            commands: u
                .map(|u| {
                    table
                        .rows
                        .iter()
                        .map(|r| std::array::from_fn(|k| r[u[k]]))
                        .collect()
                })
                .unwrap_or_default(),
        }
    }

    pub fn parse(text: &str, path: &Path) -> Result<Self, FileError> {
        let required: Vec<String> = Joint::ALL.iter().map(|&j| q_column(j)).collect();
        let required: Vec<&str> = required.iter().map(String::as_str).collect();
        Ok(Self::from_table(&parse_table(text, path, &required)?))
    }

    pub fn load(path: &Path) -> Result<Self, FileError> {
        let text = crate::error::read_text(path)?;
        Self::parse(&text, path)
    }

    pub fn to_csv(&self) -> String {
        let with_u = self.commands.len() == self.positions.len() && !self.commands.is_empty();
        let mut columns = vec!["t".to_string()];
        if with_u {
            columns.extend(Joint::ALL.iter().map(|&j| u_column(j)));
        }
        columns.extend(Joint::ALL.iter().map(|&j| q_column(j)));
        let rows = (0..self.len()).map(|i| {
            let mut row = vec![i as f64 * self.period];
            if with_u {
                row.extend_from_slice(&self.commands[i]);
            }
            row.extend_from_slice(&self.positions[i]);
            row
        });
        table_to_csv(&columns, rows)
    }

    pub fn save(&self, path: &Path) -> Result<(), FileError> {
        crate::error::write_text(path, &self.to_csv())
    }

    /// A uniform trajectory at `period` from samples at increasing but irregular times (e.g.
    /// telemetry as it arrived), linearly interpolated, starting at the first sample's time.
    /// Samples whose time does not increase are dropped.
    pub fn from_timed_samples(samples: &[(f64, JointVector)], period: f64) -> Self {
        let mut kept: Vec<(f64, JointVector)> = Vec::with_capacity(samples.len());
        for &(t, q) in samples {
            if kept.last().is_none_or(|(last, _)| t > *last) {
                kept.push((t, q));
            }
        }
        let Some(&(t0, _)) = kept.first() else {
            return Trajectory::new(period, Vec::new());
        };
        let span = kept.last().expect("non-empty").0 - t0;
        let n = (span / period + 1e-9).floor() as usize + 1;
        let mut k = 0;
        let positions = (0..n)
            .map(|i| {
                let t = t0 + i as f64 * period;
                while k + 1 < kept.len() && kept[k + 1].0 < t {
                    k += 1;
                }
                let (ta, a) = kept[k];
                let Some(&(tb, b)) = kept.get(k + 1) else {
                    return a;
                };
                let f = ((t - ta) / (tb - ta)).clamp(0.0, 1.0);
                std::array::from_fn(|j| a[j] + f * (b[j] - a[j]))
            })
            .collect();
        Trajectory::new(period, positions)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn irregular_samples_become_a_uniform_trajectory() {
        // q = t on every joint, sampled at irregular times with a repeat: linear, so the
        // interpolation is exact.
        let times = [0.100, 0.118, 0.118, 0.139, 0.160, 0.181, 0.200];
        let samples: Vec<(f64, JointVector)> = times.iter().map(|&t| (t, [t; 4])).collect();
        let tr = Trajectory::from_timed_samples(&samples, 0.01);
        assert_eq!(tr.len(), 11);
        for (i, q) in tr.positions.iter().enumerate() {
            assert!(
                (q[2] - (0.100 + i as f64 * 0.01)).abs() < 1e-12,
                "{i}: {q:?}"
            );
        }
        assert!(Trajectory::from_timed_samples(&[], 0.01).is_empty());
    }

    #[test]
    fn interpolates_and_holds_the_ends() {
        let t = Trajectory::new(0.1, vec![[0.0, 0.0, 0.28, 0.0], [0.1, -0.2, 0.30, 1.0]]);
        let mid = t.sample(0.05);
        assert!((mid[0] - 0.05).abs() < 1e-12 && (mid[2] - 0.29).abs() < 1e-12);
        assert_eq!(t.sample(-1.0), t.positions[0]);
        assert_eq!(t.sample(5.0), t.positions[1]);
        assert!((t.velocity(0.02)[1] + 2.0).abs() < 1e-12);
        assert_eq!(t.velocity(0.2), [0.0; 4]);
    }

    #[test]
    fn file_round_trip_with_and_without_commands() {
        let mut t = Trajectory::new(
            0.05,
            vec![
                [0.0, 0.0, 0.28, 0.0],
                [0.01, 0.02, 0.281, 0.1],
                [0.02, 0.03, 0.282, 0.3],
            ],
        );
        assert_eq!(
            Trajectory::parse(&t.to_csv(), Path::new("a.csv")).unwrap(),
            t
        );
        t.commands = vec![[0.2, 0.4, 0.02, 2.0]; 3];
        assert_eq!(
            Trajectory::parse(&t.to_csv(), Path::new("a.csv")).unwrap(),
            t
        );
        let e = Trajectory::parse("t,q_pitch\n0,0\n0.05,0\n", Path::new("a.csv")).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("q_yaw"));
    }
}
