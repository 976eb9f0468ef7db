//! The RPIN network in burn: backend-agnostic, no I/O and no simulation.

pub mod backbone;
#[cfg(feature = "native")]
// burn marks its LibTorch backend deprecated; here it is an optional training backend.
#[cfg_attr(feature = "tch", allow(deprecated))]
pub mod batch_norm;
pub mod config;
pub mod interaction;
pub mod layers;
pub mod loss;
pub mod net;
pub mod roi_align;
pub mod weights;

pub use config::{Interaction, RpinConfig};
pub use net::{Batch, Outputs, Rpin, Trace};
