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

/// The pool's threads, held for one rollout in lanes (`on_every_thread`).
pub(crate) struct Lanes {
    pub count: usize,
    _held: std::sync::MutexGuard<'static, ()>,
}

/// The pool's threads as lanes for a rollout of `slots` history slots: where the build has a
/// pool of 2 to `slots` threads and no other rollout holds them. Lanes wait for each other at
/// barriers, so two rollouts in lanes at once could each hold a thread the other waits for.
pub(crate) fn lanes(slots: usize) -> Option<Lanes> {
    #[cfg(any(feature = "native", feature = "web-threads"))]
    {
        static HELD: std::sync::Mutex<()> = std::sync::Mutex::new(());
        let count = rayon::current_num_threads();
        if !(2..=slots).contains(&count) {
            return None;
        }
        let held = HELD.try_lock().ok()?;
        Some(Lanes { count, _held: held })
    }
    #[cfg(not(any(feature = "native", feature = "web-threads")))]
    {
        let _ = slots;
        None
    }
}

/// `f(lane)` once on every thread of the pool, all at the same time (`lane` < the pool's
/// threads).
pub(crate) fn on_every_thread(f: impl Fn(usize) + Sync) {
    #[cfg(any(feature = "native", feature = "web-threads"))]
    {
        rayon::broadcast(|ctx| f(ctx.index()));
    }
    #[cfg(not(any(feature = "native", feature = "web-threads")))]
    {
        f(0)
    }
}
