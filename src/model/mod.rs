//! The RPIN network in burn: backend-agnostic, no I/O and no simulation.

pub mod backbone;
#[cfg(feature = "native")]
// burn marks its LibTorch backend deprecated; here it is an optional training backend.
#[cfg_attr(feature = "tch", allow(deprecated))]
pub mod batch_norm;
pub mod config;
#[cfg(feature = "native")]
pub mod fused_conv;
pub mod host;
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

/// A barrier for the rollout's lanes that spins briefly before it sleeps: a step is about a
/// millisecond, and a lane that went to sleep (a futex wait in the browser's workers) has to be
/// woken. In the browser, best rollout step of three runs in interleaved page loads: 1.40-1.41
/// ms against 1.44-1.52 with `std::sync::Barrier` (the same rollout otherwise).
pub(crate) struct StepBarrier {
    lanes: usize,
    arrived: std::sync::atomic::AtomicUsize,
    generation: std::sync::atomic::AtomicUsize,
    sleep: std::sync::Mutex<()>,
    wake: std::sync::Condvar,
}

impl StepBarrier {
    /// Spins before sleeping (about 50-100 microseconds here).
    const SPINS: usize = 20_000;

    pub(crate) fn new(lanes: usize) -> Self {
        StepBarrier {
            lanes,
            arrived: Default::default(),
            generation: Default::default(),
            sleep: Default::default(),
            wake: Default::default(),
        }
    }

    pub(crate) fn wait(&self) {
        use std::sync::atomic::Ordering::{AcqRel, Acquire, Relaxed, Release};
        use std::sync::PoisonError;
        let generation = self.generation.load(Acquire);
        if self.arrived.fetch_add(1, AcqRel) + 1 == self.lanes {
            // The count is reset before the generation moves on, so a lane that sees the new
            // generation and arrives at the next barrier counts from zero.
            self.arrived.store(0, Relaxed);
            let _held = self.sleep.lock().unwrap_or_else(PoisonError::into_inner);
            self.generation.fetch_add(1, Release);
            self.wake.notify_all();
            return;
        }
        for _ in 0..Self::SPINS {
            if self.generation.load(Acquire) != generation {
                return;
            }
            std::hint::spin_loop();
        }
        // Checked under the lock that the last lane moves the generation under: no lost wake-up.
        let mut held = self.sleep.lock().unwrap_or_else(PoisonError::into_inner);
        while self.generation.load(Acquire) == generation {
            held = self.wake.wait(held).unwrap_or_else(PoisonError::into_inner);
        }
    }
}
