//! Measurement files (§4): commanded velocities and measured positions at a uniform period.

use std::path::Path;

use crate::csv::{Table, parse_table, table_to_csv};
use crate::error::FileError;
use crate::joints::{Joint, JointVector};

pub fn u_column(j: Joint) -> String {
    format!("u_{j}")
}

pub fn q_column(j: Joint) -> String {
    format!("q_{j}")
}

/// A measurement: `commands[i]` is `u(t_i)`, `positions[i]` the measured `q(t_i)`, taken
/// before `commands[i]` acts (§3). Extra columns are kept, in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    pub period: f64,
    pub commands: Vec<JointVector>,
    pub positions: Vec<JointVector>,
    pub extra: Vec<(String, Vec<f64>)>,
}

impl Measurement {
    pub fn len(&self) -> usize {
        self.commands.len()
    }

    pub fn is_empty(&self) -> bool {
        self.commands.is_empty()
    }

    pub fn times(&self) -> Vec<f64> {
        (0..self.len()).map(|i| i as f64 * self.period).collect()
    }

    fn required_columns() -> Vec<String> {
        Joint::ALL
            .iter()
            .map(|&j| u_column(j))
            .chain(Joint::ALL.iter().map(|&j| q_column(j)))
            .collect()
    }

    pub fn from_table(table: &Table) -> Self {
        let idx = |name: String| table.column_index(&name).expect("required column");
        let u: Vec<usize> = Joint::ALL.iter().map(|&j| idx(u_column(j))).collect();
        let q: Vec<usize> = Joint::ALL.iter().map(|&j| idx(q_column(j))).collect();
        let known: Vec<String> = std::iter::once("t".to_string())
            .chain(Self::required_columns())
            .collect();
        let extra = table
            .columns
            .iter()
            .filter(|c| !known.contains(c))
            .map(|c| (c.clone(), table.column(c).expect("present")))
            .collect();
        Measurement {
            period: table.period,
            commands: table
                .rows
                .iter()
                .map(|r| std::array::from_fn(|k| r[u[k]]))
                .collect(),
            positions: table
                .rows
                .iter()
                .map(|r| std::array::from_fn(|k| r[q[k]]))
                .collect(),
            extra,
        }
    }

    pub fn parse(text: &str, path: &Path) -> Result<Self, FileError> {
        let required = Self::required_columns();
        let required: Vec<&str> = required.iter().map(String::as_str).collect();
        Ok(Self::from_table(&parse_table(text, path, &required)?))
    }

    pub fn load(path: &Path) -> Result<Self, FileError> {
        let text = crate::error::read_text(path)?;
        Self::parse(&text, path)
    }

    pub fn to_csv(&self) -> String {
        let columns: Vec<String> = std::iter::once("t".to_string())
            .chain(Self::required_columns())
            .chain(self.extra.iter().map(|(n, _)| n.clone()))
            .collect();
        let rows = (0..self.len()).map(|i| {
            let mut row = vec![i as f64 * self.period];
            row.extend_from_slice(&self.commands[i]);
            row.extend_from_slice(&self.positions[i]);
            row.extend(self.extra.iter().map(|(_, v)| v[i]));
            row
        });
        table_to_csv(&columns, rows)
    }

    pub fn save(&self, path: &Path) -> Result<(), FileError> {
        crate::error::write_text(path, &self.to_csv())
    }

    /// The samples `range` as a measurement of their own, time starting again at 0.
    pub fn slice(&self, range: std::ops::Range<usize>) -> Measurement {
        Measurement {
            period: self.period,
            commands: self.commands[range.clone()].to_vec(),
            positions: self.positions[range.clone()].to_vec(),
            extra: self
                .extra
                .iter()
                .map(|(n, v)| (n.clone(), v[range.clone()].to_vec()))
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "t,u_pitch,u_yaw,u_insertion,u_roll,q_pitch,q_yaw,q_insertion,q_roll";

    #[test]
    fn round_trip_keeps_extra_columns_and_every_bit() {
        let m = Measurement {
            period: 0.01,
            commands: vec![
                [0.1, -0.2, 0.01, 1.0 / 3.0],
                [0.0; 4],
                [1e-9, 2.0, 0.0, -0.5],
            ],
            positions: vec![
                [0.0, 0.0, 0.28, 0.0],
                [0.001, -0.002, 0.2801, 0.0033],
                [0.1 + 0.2, 0.0, 0.3, 0.0],
            ],
            extra: vec![("tip_x".into(), vec![0.01, 0.02, 0.03])],
        };
        let text = m.to_csv();
        assert!(text.starts_with(&format!("{HEADER},tip_x\n")));
        assert_eq!(Measurement::parse(&text, Path::new("m.csv")).unwrap(), m);
    }

    #[test]
    fn a_file_missing_a_joint_column_is_refused() {
        let text =
            "t,u_pitch,u_yaw,u_insertion,q_pitch,q_yaw,q_insertion,q_roll\n0,0,0,0,0,0,0.28,0\n";
        let e = Measurement::parse(text, Path::new("m.csv")).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("u_roll"));
        assert_eq!(e.line, Some(1));
    }

    #[test]
    fn columns_may_come_in_any_order() {
        let text = "q_roll,q_insertion,q_yaw,q_pitch,u_roll,u_insertion,u_yaw,u_pitch,t\n4,3,2,1,8,7,6,5,0\n4,3,2,1,8,7,6,5,0.05\n";
        let m = Measurement::parse(text, Path::new("m.csv")).unwrap();
        assert_eq!(m.positions[1], [1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m.commands[0], [5.0, 6.0, 7.0, 8.0]);
        assert_eq!(m.period, 0.05);
    }
}
