//! Physics simulators that generate RPIN training data.

pub mod phyre;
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
    /// A PHYRE action is malformed: a component is NaN or infinite, or a literal ball has a
    /// zero, negative or non-finite radius. (A well-formed action that overlaps a body or
    /// leaves the scene is not an error: its status is `InvalidInput`, as in PHYRE.)
    InvalidAction(String),
    /// No PHYRE task with that id (ids look like `"00000:000"`).
    UnknownTask(String),
    /// The task file is truncated, malformed or inconsistent.
    BadTaskFile(String),
    /// Any other bad argument (stride 0, a frame index out of range, ...).
    BadArgument(String),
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
            SimError::InvalidAction(m) => write!(f, "invalid action: {m}"),
            SimError::UnknownTask(m) => write!(f, "unknown task: {m}"),
            SimError::BadTaskFile(m) => write!(f, "bad task file: {m}"),
            SimError::BadArgument(m) => write!(f, "bad argument: {m}"),
        }
    }
}

impl std::error::Error for SimError {}
