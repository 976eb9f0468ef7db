//! The RPIN network in burn: backend-agnostic, no I/O and no simulation.

pub mod backbone;
#[cfg(feature = "native")]
// burn marks its LibTorch backend deprecated; here it is an optional training backend.
#[cfg_attr(feature = "tch", allow(deprecated))]
pub mod batch_norm;
pub mod config;
#[cfg(feature = "native")]
pub mod fused_conv;
pub mod interaction;
pub mod kinks;
pub mod layers;
pub mod loss;
pub mod net;
pub mod roi_align;
pub mod weights;

pub use config::{Interaction, RpinConfig};
pub use net::{Batch, Outputs, Rpin, Trace};

/// `f` on every item, on rayon's threads where the build has them (native, and the threaded
/// web package). At batch 1 the backend's ops are too small to split, but the history slots'
/// interaction networks and the history frames' backbone passes are independent.
pub(crate) fn par_map<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync + Send) -> Vec<R> {
    #[cfg(any(feature = "native", feature = "web-threads"))]
    {
        use rayon::prelude::*;
        items.par_iter().map(f).collect()
    }
    #[cfg(not(any(feature = "native", feature = "web-threads")))]
    {
        items.iter().map(f).collect()
    }
}

/// `f` on one of rayon's threads where the build has them: `par_map` inside it then forks from
/// the pool instead of handing each part in from outside and waiting.
pub(crate) fn in_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    #[cfg(any(feature = "native", feature = "web-threads"))]
    {
        rayon::scope(|_| f())
    }
    #[cfg(not(any(feature = "native", feature = "web-threads")))]
    {
        f()
    }
}
