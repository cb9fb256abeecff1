//! Joint names, order, ranges and velocity limits (§1).

use serde::{Deserialize, Serialize};

/// Number of joints the twin simulates. The optional `grip` DOF is carried by the protocol only.
pub const N_JOINTS: usize = 4;

/// A value per joint, always in [`Joint::ALL`] order.
pub type JointVector = [f64; N_JOINTS];

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Joint {
    Pitch,
    Yaw,
    Insertion,
    Roll,
}

impl Joint {
    pub const ALL: [Joint; N_JOINTS] = [Joint::Pitch, Joint::Yaw, Joint::Insertion, Joint::Roll];

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        match self {
            Joint::Pitch => "pitch",
            Joint::Yaw => "yaw",
            Joint::Insertion => "insertion",
            Joint::Roll => "roll",
        }
    }

    pub fn from_name(name: &str) -> Option<Joint> {
        Joint::ALL.into_iter().find(|j| j.name() == name)
    }

    /// SI unit of the joint's position.
    pub fn unit(self) -> &'static str {
        match self {
            Joint::Insertion => "m",
            _ => "rad",
        }
    }

    /// How the UI shows the joint (rig-model.md §1: SI in code, mm and degrees on screen):
    /// the factor from SI and the unit's name.
    pub fn display_unit(self) -> (f64, &'static str) {
        match self {
            Joint::Insertion => (1000.0, "mm"),
            _ => (180.0 / std::f64::consts::PI, "deg"),
        }
    }

    /// Allowed position range `[min, max]`.
    pub fn range(self) -> (f64, f64) {
        match self {
            Joint::Pitch | Joint::Yaw => (-0.52, 0.52),
            Joint::Insertion => (0.15, 0.40),
            Joint::Roll => (-3.14, 3.14),
        }
    }

    /// Largest allowed |velocity|.
    pub fn velocity_limit(self) -> f64 {
        match self {
            Joint::Pitch | Joint::Yaw => 0.8,
            Joint::Insertion => 0.08,
            Joint::Roll => 2.5,
        }
    }

    /// Whether the gravity effect can act on this joint (§3: pitch and yaw only).
    pub fn has_gravity(self) -> bool {
        matches!(self, Joint::Pitch | Joint::Yaw)
    }
}

impl std::fmt::Display for Joint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Joint {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Joint::from_name(s).ok_or_else(|| {
            format!("unknown joint `{s}` (expected one of pitch, yaw, insertion, roll)")
        })
    }
}

/// The velocity limits as a vector.
pub fn velocity_limits() -> JointVector {
    Joint::ALL.map(Joint::velocity_limit)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_in_order() {
        for (i, j) in Joint::ALL.into_iter().enumerate() {
            assert_eq!(j.index(), i);
            assert_eq!(Joint::from_name(j.name()), Some(j));
        }
        assert!("elbow".parse::<Joint>().is_err());
    }
}
