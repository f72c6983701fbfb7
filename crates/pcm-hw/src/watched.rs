//! A device with a keeper thread: the command-deadline watchdog fires even while the caller is
//! stuck (a policy that hangs between two steps), not only at its next call.
//!
//! [`Watched`] owns the [`Device`] behind a mutex. The keeper wakes every control period; when
//! the device is armed and no cycle has run for `watchdog.command_deadline_periods` periods, it
//! runs a cycle without a command itself, which trips the deadline fault and vents the arm.
//! Dropping a `Watched` stops the keeper and drops the device (which vents).

use crate::device::Device;
use crate::supervisor::SafetyState;
use crate::transport::Transport;
use pcm_core::{Dynamics, DynamicsError, Position, Pressures};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Instant;

struct Inner<T: Transport> {
    dev: Device<T>,
    last_cycle: Instant,
}

/// A [`Device`] guarded by a keeper thread (see the module doc).
pub struct Watched<T: Transport + 'static = serialport::TTYPort> {
    inner: Arc<Mutex<Inner<T>>>,
    stop: Arc<AtomicBool>,
    keeper: Option<JoinHandle<()>>,
    dt: f64,
    p_max: f64,
}

fn lock<T: Transport>(m: &Mutex<Inner<T>>) -> MutexGuard<'_, Inner<T>> {
    // A panic while holding the lock leaves the device usable for venting.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl<T: Transport + 'static> Watched<T> {
    /// Start the keeper for `dev` (configured or not; it acts only while the device is armed).
    /// Fails only when the keeper thread cannot be spawned.
    pub fn new(dev: Device<T>) -> std::io::Result<Self> {
        let period = dev.config().control.period();
        let deadline = period * dev.config().watchdog.command_deadline_periods;
        let dt = dev.dt();
        let p_max = dev.p_max();
        let inner = Arc::new(Mutex::new(Inner {
            dev,
            last_cycle: Instant::now(),
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let (i2, s2) = (Arc::clone(&inner), Arc::clone(&stop));
        let keeper = std::thread::Builder::new()
            .name("pcm-hw-keeper".into())
            .spawn(move || {
                while !s2.load(Ordering::SeqCst) {
                    std::thread::sleep(period);
                    let mut g = lock(&i2);
                    if g.dev.state() == &SafetyState::Armed && g.last_cycle.elapsed() > deadline {
                        g.dev.cycle(None);
                        g.last_cycle = Instant::now();
                    }
                }
            })?;
        Ok(Self {
            inner,
            stop,
            keeper: Some(keeper),
            dt,
            p_max,
        })
    }

    /// Run `f` on the device (holding the lock, so the keeper waits).
    pub fn with<R>(&self, f: impl FnOnce(&mut Device<T>) -> R) -> R {
        let mut g = lock(&self.inner);
        let r = f(&mut g.dev);
        g.last_cycle = Instant::now();
        r
    }

    /// The supervisor's state now.
    pub fn state(&self) -> SafetyState {
        lock(&self.inner).dev.state().clone()
    }

    /// Stop the keeper and hand the device back (`None` only if another handle to it
    /// survived, which this type never creates).
    pub fn into_inner(mut self) -> Option<Device<T>> {
        self.stop_keeper();
        let inner = Arc::clone(&self.inner);
        drop(self);
        Arc::try_unwrap(inner)
            .ok()
            .map(|m| m.into_inner().unwrap_or_else(|e| e.into_inner()).dev)
    }

    fn stop_keeper(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(k) = self.keeper.take() {
            let _ = k.join();
        }
    }
}

impl<T: Transport + 'static> Drop for Watched<T> {
    fn drop(&mut self) {
        self.stop_keeper();
    }
}

impl<T: Transport + 'static> Dynamics for Watched<T> {
    fn dt(&self) -> f64 {
        self.dt
    }

    fn p_max(&self) -> f64 {
        self.p_max
    }

    fn reset(&mut self, pressures: &Pressures, seed: u64) -> Result<Position, DynamicsError> {
        self.with(|d| d.reset(pressures, seed))
    }

    fn step(&mut self, command: &Pressures) -> Result<Position, DynamicsError> {
        // Pace outside the lock, so the keeper can act while the caller waits.
        let wait = self.with(|d| d.time_to_next_cycle());
        std::thread::sleep(wait);
        self.with(|d| d.step(command))
    }
}
