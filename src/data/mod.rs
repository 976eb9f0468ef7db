//! Training and evaluation samples built from the sandbox: rendered frames, input boxes and
//! targets in the layout the model takes.

pub mod simb;
