//! Long calls from Python: the work runs on a thread of its own while the calling thread waits
//! with the GIL released, wakes every [`POLL`] to run Python's signal handlers (Ctrl-C →
//! `KeyboardInterrupt`) and hands progress reports to a Python callback.
//!
//! Stopping: an exception (from a signal or from the callback) sets the *interrupt* flag, which
//! the dynamics wrapper [`Interruptible`] turns into an error at the next control step, so the
//! work ends within milliseconds; the call then raises that exception. A callback that returns
//! `False` only asks the work to stop at its next report (a clean stop: the trainers finish
//! their iteration or epoch and return what they have).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use pcm_core::{BatchDynamics, Dynamics, DynamicsError, Position, Pressures};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;

/// How often the waiting thread runs the signal handlers.
pub const POLL: Duration = Duration::from_millis(50);

/// How long an interrupted call waits for the work to end before it raises anyway (the work
/// then ends on its own in the background).
pub const GRACE: Duration = Duration::from_millis(500);

/// The error [`Interruptible`] returns once the interrupt flag is set.
#[derive(Debug)]
pub struct Interrupted;

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("interrupted")
    }
}

impl std::error::Error for Interrupted {}

/// Dynamics that fail with [`Interrupted`] at the first step or reset after `flag` is set;
/// otherwise the wrapped dynamics unchanged (one relaxed atomic load per call).
#[derive(Debug, Clone)]
pub struct Interruptible<D> {
    inner: D,
    flag: Arc<AtomicBool>,
}

impl<D> Interruptible<D> {
    /// Wrap `inner`, watching `flag`.
    pub fn new(inner: D, flag: Arc<AtomicBool>) -> Self {
        Self { inner, flag }
    }

    fn check(&self) -> Result<(), DynamicsError> {
        if self.flag.load(Ordering::Relaxed) {
            return Err(DynamicsError::from_backend(Interrupted));
        }
        Ok(())
    }
}

impl<D: Dynamics> Dynamics for Interruptible<D> {
    fn dt(&self) -> f64 {
        self.inner.dt()
    }
    fn p_max(&self) -> f64 {
        self.inner.p_max()
    }
    fn reset(&mut self, pressures: &Pressures, seed: u64) -> Result<Position, DynamicsError> {
        self.check()?;
        self.inner.reset(pressures, seed)
    }
    fn step(&mut self, command: &Pressures) -> Result<Position, DynamicsError> {
        self.check()?;
        self.inner.step(command)
    }
}

impl<B: BatchDynamics> BatchDynamics for Interruptible<B> {
    fn len(&self) -> usize {
        self.inner.len()
    }
    fn dt(&self) -> f64 {
        self.inner.dt()
    }
    fn p_max(&self) -> f64 {
        self.inner.p_max()
    }
    fn reset_arm(
        &mut self,
        arm: usize,
        pressures: &Pressures,
        seed: u64,
    ) -> Result<Position, DynamicsError> {
        self.check()?;
        self.inner.reset_arm(arm, pressures, seed)
    }
    fn step_all(
        &mut self,
        commands: &[Pressures],
        positions: &mut [Position],
    ) -> Result<(), DynamicsError> {
        self.check()?;
        self.inner.step_all(commands, positions)
    }
    fn reset_masked(
        &mut self,
        mask: &[bool],
        pressures: &[Pressures],
        seeds: &[u64],
        positions: &mut [Position],
    ) -> Result<(), DynamicsError> {
        self.check()?;
        self.inner.reset_masked(mask, pressures, seeds, positions)
    }
}

enum Msg<M, T> {
    Report(M, mpsc::SyncSender<bool>),
    Done(std::thread::Result<T>),
}

/// The work's side of the progress channel.
pub struct Reporter<M, T> {
    tx: mpsc::Sender<Msg<M, T>>,
    stop: Arc<AtomicBool>,
}

impl<M, T> Reporter<M, T> {
    /// Hand `m` to the Python callback and wait for its verdict: `true` to go on, `false` when
    /// the callback returned `False`, raised, or the call was interrupted.
    pub fn report(&self, m: M) -> bool {
        let (rtx, rrx) = mpsc::sync_channel(1);
        if self.tx.send(Msg::Report(m, rtx)).is_err() {
            return false;
        }
        rrx.recv().unwrap_or(false) && !self.stop.load(Ordering::Relaxed)
    }
}

/// Run `work` on a thread of its own; the caller waits with the GIL released, running Python's
/// signal handlers every [`POLL`] and `on_report` (with the GIL) for every report. A Python
/// exception (a signal's `KeyboardInterrupt`, or one `on_report` raised) sets `interrupt` and
/// is raised once the work has ended (at most [`GRACE`] later). `on_report` returning `false`
/// asks the work to stop cleanly. A panic in the work is a `RuntimeError`.
pub fn run<M, T>(
    py: Python<'_>,
    interrupt: Arc<AtomicBool>,
    work: impl FnOnce(Reporter<M, T>) -> T + Send + 'static,
    mut on_report: impl FnMut(Python<'_>, M) -> PyResult<bool>,
) -> PyResult<T>
where
    M: Send + 'static,
    T: Send + 'static,
{
    let (tx, rx) = mpsc::channel::<Msg<M, T>>();
    let stop = Arc::new(AtomicBool::new(false));
    let reporter = Reporter {
        tx: tx.clone(),
        stop: stop.clone(),
    };
    let flag = interrupt.clone();
    let stop_w = stop.clone();
    std::thread::Builder::new()
        .name("pcm-work".into())
        .spawn(move || {
            let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| work(reporter)));
            let _ = tx.send(Msg::Done(out));
            // Keep the flags alive until the end of the work.
            drop((flag, stop_w));
        })
        .map_err(|e| PyRuntimeError::new_err(format!("cannot start a worker thread: {e}")))?;
    let mut failure: Option<(PyErr, Instant)> = None;
    let fail = |e: PyErr, failure: &mut Option<(PyErr, Instant)>| {
        interrupt.store(true, Ordering::Relaxed);
        stop.store(true, Ordering::Relaxed);
        failure.get_or_insert((e, Instant::now()));
    };
    let mut rx = rx;
    loop {
        // The receiver travels into the detached closure and back (it is Send, not Sync).
        let (msg, back) = py.detach(move || (rx.recv_timeout(POLL), rx));
        rx = back;
        match msg {
            Ok(Msg::Report(m, reply)) => {
                let go = if failure.is_some() {
                    false
                } else {
                    match on_report(py, m) {
                        Ok(go) => {
                            if !go {
                                stop.store(true, Ordering::Relaxed);
                            }
                            go
                        }
                        Err(e) => {
                            fail(e, &mut failure);
                            false
                        }
                    }
                };
                let _ = reply.send(go);
            }
            Ok(Msg::Done(out)) => {
                if let Some((e, _)) = failure {
                    return Err(e);
                }
                return out.map_err(|p| {
                    let why = p
                        .downcast_ref::<&str>()
                        .map(|s| s.to_string())
                        .or_else(|| p.downcast_ref::<String>().cloned())
                        .unwrap_or_else(|| "unknown cause".into());
                    PyRuntimeError::new_err(format!("internal error (a bug in pcm): {why}"))
                });
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => {
                return Err(failure.map(|(e, _)| e).unwrap_or_else(|| {
                    PyRuntimeError::new_err("internal error: the worker thread vanished")
                }))
            }
        }
        if failure.is_none() {
            if let Err(e) = py.check_signals() {
                fail(e, &mut failure);
            }
        }
        if let Some((e, since)) = failure.take() {
            if since.elapsed() > GRACE {
                return Err(e);
            }
            failure = Some((e, since));
        }
    }
}
