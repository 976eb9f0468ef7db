//! Physics simulators that generate RPIN training data.

pub mod simb;

use std::fmt;

/// Error shared by the simulator modules.
#[derive(Debug, Clone, PartialEq)]
pub enum SimError {
    /// The configuration itself is unusable (zero frames, bad radius, empty speed list, ...).
    InvalidConfig(String),
    /// An input (position, velocity, radius) or a simulated value is NaN or infinite.
    NonFinite(String),
    /// A ball centre lies outside the range allowed by the table walls.
    OutOfTable(String),
    /// Two balls start interpenetrating.
    Overlap(String),
    /// The number of positions/velocities does not match the number of balls.
    ShapeMismatch(String),
    /// Random placement could not find a non-overlapping start within its attempt budget.
    Placement(String),
    /// A requested index (frame, video, ...) or count is out of range.
    OutOfRange(String),
    /// Writing the output failed.
    Io(String),
}

impl fmt::Display for SimError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SimError::InvalidConfig(m) => write!(f, "invalid config: {m}"),
            SimError::NonFinite(m) => write!(f, "non-finite value: {m}"),
            SimError::OutOfTable(m) => write!(f, "ball outside the table: {m}"),
            SimError::Overlap(m) => write!(f, "overlapping balls: {m}"),
            SimError::ShapeMismatch(m) => write!(f, "shape mismatch: {m}"),
            SimError::Placement(m) => write!(f, "cannot place balls: {m}"),
            SimError::OutOfRange(m) => write!(f, "out of range: {m}"),
            SimError::Io(m) => write!(f, "i/o error: {m}"),
        }
    }
}

impl std::error::Error for SimError {}
