//! Measurement files (§4): commanded velocities (or goal positions) and measured positions at
//! a uniform period, for all joints or only some.

use std::path::Path;

use crate::board::HOME;
use crate::csv::{parse_table, read_header, table_to_csv};
use crate::error::FileError;
use crate::joints::{Joint, JointVector, N_JOINTS};

pub fn u_column(j: Joint) -> String {
    format!("u_{j}")
}

pub fn p_column(j: Joint) -> String {
    format!("p_{j}")
}

pub fn q_column(j: Joint) -> String {
    format!("q_{j}")
}

/// The motor-side encoder's column (§4): the motor's position where the transmission between
/// it and the joint's encoder may deflect.
pub fn qm_column(j: Joint) -> String {
    format!("qm_{j}")
}

/// A measurement: `commands[i]` is `u(t_i)`, `positions[i]` the measured `q(t_i)`, taken
/// before `commands[i]` acts (§3). Extra columns are kept, in file order.
///
/// A joint the file does not hold is absent (`present[j]` false): its command is 0 and its
/// position the home pose's, and every comparison leaves it out. A joint commanded by goal
/// positions (`p_J`) keeps them in `goals[j]`; its `commands` are their forward differences.
/// A joint with a motor-side encoder (`qm_J`) keeps its readings in `motor[j]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    pub period: f64,
    pub commands: Vec<JointVector>,
    pub positions: Vec<JointVector>,
    pub present: [bool; N_JOINTS],
    pub goals: [Option<Vec<f64>>; N_JOINTS],
    pub motor: [Option<Vec<f64>>; N_JOINTS],
    pub extra: Vec<(String, Vec<f64>)>,
}

/// Velocities from goal positions: `u_i = (p_{i+1} - p_i)/period`, the last row repeating
/// the one before (§4).
pub fn goal_rates(goals: &[f64], period: f64) -> Vec<f64> {
    let mut u: Vec<f64> = goals.windows(2).map(|w| (w[1] - w[0]) / period).collect();
    u.push(u.last().copied().unwrap_or(0.0));
    u
}

impl Measurement {
    /// Every joint present and commanded by velocity, no extra columns.
    pub fn new(period: f64, commands: Vec<JointVector>, positions: Vec<JointVector>) -> Self {
        assert_eq!(commands.len(), positions.len(), "one command per position");
        Measurement {
            period,
            commands,
            positions,
            present: [true; N_JOINTS],
            goals: Default::default(),
            motor: Default::default(),
            extra: Vec::new(),
        }
    }

    /// What the twin measures for `commands` from `q0` (with encoder noise when given): the
    /// measurement a rig with that model would record.
    pub fn simulated(
        model: &crate::actuator::ActuatorModel,
        q0: JointVector,
        commands: Vec<JointVector>,
        period: f64,
        noise: Option<&crate::actuator::MeasurementNoise>,
    ) -> Self {
        // The same run as with a motor encoder (its noise is a stream of its own), less it.
        let mut m = Measurement::simulated_with_motor(model, q0, commands, period, noise);
        m.motor = Default::default();
        m
    }

    /// [`Measurement::simulated`] with a motor-side encoder on every joint (`qm_J`).
    pub fn simulated_with_motor(
        model: &crate::actuator::ActuatorModel,
        q0: JointVector,
        commands: Vec<JointVector>,
        period: f64,
        noise: Option<&crate::actuator::MeasurementNoise>,
    ) -> Self {
        let (positions, motor) =
            crate::actuator::simulate_both_sides_from(model, q0, q0, &commands, period, noise);
        let mut m = Measurement::new(period, commands, positions);
        m.motor = std::array::from_fn(|j| Some(motor.iter().map(|th| th[j]).collect()));
        m
    }

    /// The joints with a motor-side encoder, in joint order.
    pub fn motor_joints(&self) -> impl Iterator<Item = Joint> + '_ {
        self.joints().filter(|j| self.motor[j.index()].is_some())
    }

    /// With one more extra column.
    pub fn with_extra(mut self, name: &str, values: Vec<f64>) -> Self {
        assert_eq!(values.len(), self.len(), "one value per sample");
        self.extra.push((name.to_string(), values));
        self
    }

    pub fn len(&self) -> usize {
        self.commands.len()
    }

    pub fn is_empty(&self) -> bool {
        self.commands.is_empty()
    }

    pub fn times(&self) -> Vec<f64> {
        (0..self.len()).map(|i| i as f64 * self.period).collect()
    }

    /// The joints the file holds, in joint order.
    pub fn joints(&self) -> impl Iterator<Item = Joint> + '_ {
        Joint::ALL.into_iter().filter(|j| self.present[j.index()])
    }

    pub fn has(&self, joint: Joint) -> bool {
        self.present[joint.index()]
    }

    /// Where each joint's reference starts (§3): the first goal where the file gives goal
    /// positions, else the first measured position.
    pub fn initial_reference(&self) -> JointVector {
        std::array::from_fn(|j| match &self.goals[j] {
            Some(g) => g[0],
            None => self.positions.first().map_or(0.0, |q| q[j]),
        })
    }

    /// The command columns of a joint the file holds (`u_J` or `p_J`).
    fn command_column(&self, j: Joint) -> String {
        if self.goals[j.index()].is_some() {
            p_column(j)
        } else {
            u_column(j)
        }
    }

    fn columns(&self) -> Vec<String> {
        std::iter::once("t".to_string())
            .chain(self.joints().map(|j| self.command_column(j)))
            .chain(self.joints().map(q_column))
            .chain(self.motor_joints().map(qm_column))
            .chain(self.extra.iter().map(|(n, _)| n.clone()))
            .collect()
    }

    /// Which joints a header holds and how, or the error naming the column.
    fn joint_columns(
        columns: &[String],
        path: &Path,
        header_line: usize,
    ) -> Result<[Option<bool>; N_JOINTS], FileError> {
        let has = |c: String| columns.contains(&c);
        let mut out = [None; N_JOINTS];
        for j in Joint::ALL {
            let (u, p, q) = (has(u_column(j)), has(p_column(j)), has(q_column(j)));
            let at = |field: String, msg: String| {
                FileError::new(path, msg).at_line(header_line).field(field)
            };
            if u && p {
                return Err(at(
                    p_column(j),
                    format!(
                        "both {} and {} are given: a joint is commanded by velocity or by goal position, not both",
                        u_column(j),
                        p_column(j)
                    ),
                ));
            }
            if (u || p) && !q {
                return Err(at(
                    q_column(j),
                    format!("missing column: {j} is commanded but not measured"),
                ));
            }
            if has(qm_column(j)) && !q {
                return Err(at(
                    qm_column(j),
                    format!(
                        "{} is the motor side of {j}'s transmission: it needs {j}'s own {} (and its command)",
                        qm_column(j),
                        q_column(j)
                    ),
                ));
            }
            if q && !(u || p) {
                return Err(at(
                    u_column(j),
                    format!(
                        "missing column: {j} is measured but has no command ({} or {})",
                        u_column(j),
                        p_column(j)
                    ),
                ));
            }
            if q {
                out[j.index()] = Some(p);
            }
        }
        if out.iter().all(Option::is_none) {
            return Err(FileError::new(
                path,
                format!(
                    "missing column: no joint has a command and a measured position (the header has: {})",
                    columns.join(",")
                ),
            )
            .at_line(header_line)
            .field("q_JOINT"));
        }
        Ok(out)
    }

    pub fn parse(text: &str, path: &Path) -> Result<Self, FileError> {
        // The header decides which joints the file holds, before any row is read.
        let (header_line, columns) = read_header(text, path)?;
        let kinds = Self::joint_columns(&columns, path, header_line)?;
        let table = parse_table(text, path, &[])?;
        let n = table.rows.len();
        let mut commands = vec![[0.0; N_JOINTS]; n];
        let mut positions = vec![HOME; n];
        let mut goals: [Option<Vec<f64>>; N_JOINTS] = Default::default();
        let mut motor: [Option<Vec<f64>>; N_JOINTS] = Default::default();
        for j in Joint::ALL {
            let Some(by_goal) = kinds[j.index()] else {
                continue;
            };
            motor[j.index()] = table.column(&qm_column(j));
            let q = table.column(&q_column(j)).expect("checked");
            let u = if by_goal {
                let g = table.column(&p_column(j)).expect("checked");
                let u = goal_rates(&g, table.period);
                goals[j.index()] = Some(g);
                u
            } else {
                table.column(&u_column(j)).expect("checked")
            };
            for i in 0..n {
                commands[i][j.index()] = u[i];
                positions[i][j.index()] = q[i];
            }
        }
        let known: Vec<String> = std::iter::once("t".to_string())
            .chain(
                Joint::ALL
                    .iter()
                    .flat_map(|&j| [u_column(j), p_column(j), q_column(j), qm_column(j)]),
            )
            .collect();
        let extra = table
            .columns
            .iter()
            .filter(|c| !known.contains(c))
            .map(|c| (c.clone(), table.column(c).expect("present")))
            .collect();
        Ok(Measurement {
            period: table.period,
            commands,
            positions,
            present: kinds.map(|k| k.is_some()),
            goals,
            motor,
            extra,
        })
    }

    pub fn load(path: &Path) -> Result<Self, FileError> {
        let text = crate::error::read_text(path)?;
        Self::parse(&text, path)
    }

    pub fn to_csv(&self) -> String {
        let joints: Vec<Joint> = self.joints().collect();
        let rows = (0..self.len()).map(|i| {
            let mut row = vec![i as f64 * self.period];
            for &j in &joints {
                row.push(match &self.goals[j.index()] {
                    Some(g) => g[i],
                    None => self.commands[i][j.index()],
                });
            }
            row.extend(joints.iter().map(|j| self.positions[i][j.index()]));
            row.extend(
                self.motor_joints()
                    .map(|j| self.motor[j.index()].as_ref().expect("a motor joint")[i]),
            );
            row.extend(self.extra.iter().map(|(_, v)| v[i]));
            row
        });
        table_to_csv(&self.columns(), rows)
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
            present: self.present,
            goals: std::array::from_fn(|j| {
                self.goals[j].as_ref().map(|g| g[range.clone()].to_vec())
            }),
            motor: std::array::from_fn(|j| {
                self.motor[j].as_ref().map(|g| g[range.clone()].to_vec())
            }),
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
        let m = Measurement::new(
            0.01,
            vec![
                [0.1, -0.2, 0.01, 1.0 / 3.0],
                [0.0; 4],
                [1e-9, 2.0, 0.0, -0.5],
            ],
            vec![
                [0.0, 0.0, 0.28, 0.0],
                [0.001, -0.002, 0.2801, 0.0033],
                [0.1 + 0.2, 0.0, 0.3, 0.0],
            ],
        )
        .with_extra("tip_x", vec![0.01, 0.02, 0.03]);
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
    fn a_file_may_hold_only_some_joints_commanded_by_goal() {
        // The BAM logs' shape: one joint, goal positions.
        let text = "t,p_roll,q_roll\n0,0,0.004\n0.01,0.02,0.004\n0.02,0.05,0.006\n";
        let m = Measurement::parse(text, Path::new("bam.csv")).unwrap();
        assert_eq!(m.present, [false, false, false, true]);
        assert_eq!(m.joints().collect::<Vec<_>>(), vec![Joint::Roll]);
        let u: Vec<f64> = m.commands.iter().map(|u| u[3]).collect();
        assert!((u[0] - 2.0).abs() < 1e-12 && (u[1] - 3.0).abs() < 1e-12 && u[2] == u[1]);
        // The reference starts at the goal, not at the resting position.
        assert_eq!(m.initial_reference()[3], 0.0);
        assert_eq!(m.positions[0][3], 0.004);
        assert_eq!(m.commands[0][0], 0.0);
        // Written back, the file is the same.
        assert_eq!(
            m.to_csv(),
            text.replace("0,0,0.004\n0.01", "0,0,0.004\n0.01")
        );
        assert_eq!(
            Measurement::parse(&m.to_csv(), Path::new("again.csv")).unwrap(),
            m
        );
    }

    #[test]
    fn both_a_goal_and_a_velocity_for_one_joint_is_refused() {
        let text = "t,u_roll,p_roll,q_roll\n0,0,0,0\n0.01,0,0,0\n";
        let e = Measurement::parse(text, Path::new("m.csv")).unwrap_err();
        assert_eq!(
            (e.line, e.field.as_deref()),
            (Some(1), Some("p_roll")),
            "{e}"
        );
        assert!(e.message.contains("not both"), "{e}");
        let e = Measurement::parse("t,x\n0,1\n0.01,2\n", Path::new("m.csv")).unwrap_err();
        assert!(e.message.contains("no joint"), "{e}");
    }

    #[test]
    fn a_motor_side_column_round_trips_and_needs_its_joint() {
        let text = "t,u_yaw,q_yaw,qm_yaw\n0,0.1,0.5,0.51\n0.01,0.1,0.501,0.512\n";
        let m = Measurement::parse(text, Path::new("m.csv")).unwrap();
        assert_eq!(m.motor[Joint::Yaw.index()], Some(vec![0.51, 0.512]));
        assert_eq!(m.motor_joints().collect::<Vec<_>>(), vec![Joint::Yaw]);
        assert!(m.extra.is_empty());
        assert_eq!(m.to_csv(), text);
        assert_eq!(m.slice(1..2).motor[Joint::Yaw.index()], Some(vec![0.512]));
        let e =
            Measurement::parse("t,u_yaw,q_yaw,qm_roll\n0,0,0,0\n", Path::new("m.csv")).unwrap_err();
        assert_eq!(
            (e.line, e.field.as_deref()),
            (Some(1), Some("qm_roll")),
            "{e}"
        );
        // Simulated, the motor side of a rigid joint is its load side; of an elastic one, not.
        use crate::actuator::{ActuatorModel, Effect};
        let mut model = ActuatorModel::nominal();
        model.joint_mut(Joint::Yaw).set_effect(Effect::Elastic {
            f: 10.0,
            zeta: 0.1,
            rho: 0.5,
        });
        let commands: Vec<JointVector> = (0..300)
            .map(|i| [0.2 * (i as f64 * 0.05).sin(); 4])
            .collect();
        let m = Measurement::simulated_with_motor(&model, HOME, commands, 0.01, None);
        let gap = |j: Joint| {
            let motor = m.motor[j.index()].as_ref().unwrap();
            m.positions
                .iter()
                .zip(motor)
                .fold(0.0f64, |a, (q, th)| a.max((q[j.index()] - th).abs()))
        };
        assert_eq!(gap(Joint::Pitch), 0.0);
        assert!(gap(Joint::Yaw) > 1e-5, "{}", gap(Joint::Yaw));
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
