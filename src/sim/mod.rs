//! Physics simulators that generate RPIN training data.

pub mod phyre;
pub mod simb;

/// Error shared by the simulator modules.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// The configuration itself is unusable (zero frames, bad radius, empty speed list, ...).
    #[error("invalid config: {0}")]
    InvalidConfig(String),
    /// An input (position, velocity, radius) or a simulated value is NaN or infinite.
    #[error("non-finite value: {0}")]
    NonFinite(String),
    /// A ball centre lies outside the range allowed by the table walls.
    #[error("ball outside the table: {0}")]
    OutOfTable(String),
    /// Two balls start interpenetrating.
    #[error("overlapping balls: {0}")]
    Overlap(String),
    /// The number of positions/velocities does not match the number of balls.
    #[error("shape mismatch: {0}")]
    ShapeMismatch(String),
    /// Random placement could not find a non-overlapping start within its attempt budget.
    #[error("cannot place balls: {0}")]
    Placement(String),
    /// A requested index (frame, video, ...) or count is out of range.
    #[error("out of range: {0}")]
    OutOfRange(String),
    /// Writing the output failed.
    #[error("i/o error: {0}")]
    Io(String),
    /// A PHYRE action is malformed: a component is NaN or infinite, or a literal ball has a
    /// zero, negative or non-finite radius. (A well-formed action that overlaps a body or
    /// leaves the scene is not an error: its status is `InvalidInput`, as in PHYRE.)
    #[error("invalid action: {0}")]
    InvalidAction(String),
    /// No PHYRE task with that id (ids look like `"00000:000"`).
    #[error("unknown task: {0}")]
    UnknownTask(String),
    /// The task file is truncated, malformed or inconsistent.
    #[error("bad task file: {0}")]
    BadTaskFile(String),
    /// Any other bad argument (stride 0, a frame index out of range, ...).
    #[error("bad argument: {0}")]
    BadArgument(String),
}
