//! Stop signals for pcm: SIGINT (Ctrl-C), SIGTERM and SIGHUP.
//!
//! - The **first** of them sets one process-wide stop flag ([`install`] returns it). Every loop
//!   polls it and leaves normally, so the command writes what it writes and finishes its log; a
//!   device (`pcm_hw::device::Device::set_interrupt_flag`) that sees it while armed vents and
//!   verifies the vent by read-back. The signal is remembered: [`first_signal`], and the exit
//!   status the binary should end with, [`exit_status`] = 128 + its number (130 SIGINT, 143
//!   SIGTERM, 129 SIGHUP), whatever came after it.
//! - A **later** signal, while no [`ExitHold`] is held, exits at once with that same status (the
//!   user wants out now; an MCAP log then keeps everything up to its last flush). While one is
//!   held ([`hold_exit`], taken by whatever owns an open device), it never exits: it only says
//!   that the arm is being vented first. The thread that owns the device has seen the flag, vents,
//!   verifies, drops the guard and returns; the binary then exits with [`exit_status`].
//!
//! Signals are read on a thread of their own ([`signal_hook::iterator::Signals`]), never in a
//! signal handler, so the reaction may run any code. Several instances of one signal that arrive
//! before that thread reads them may be counted once; the stop and the exit status do not depend
//! on it.
//!
//! ```no_run
//! # fn main() -> Result<(), pcm_signal::SignalError> {
//! use std::sync::atomic::Ordering;
//! let stop = pcm_signal::install()?;      // once per process; later calls return the same flag
//! {
//!     let _hold = pcm_signal::hold_exit(); // a device is open: no signal may skip its vent
//!     while !stop.load(Ordering::SeqCst) { /* one control cycle */ }
//!     // vent, verify, close the device
//! }
//! if let Some(status) = pcm_signal::exit_status() {
//!     std::process::exit(status);          // 128 + the first signal's number
//! }
//! # Ok(()) }
//! ```

#![forbid(unsafe_code)]

use signal_hook::iterator::Signals;
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicUsize, Ordering};
use std::sync::{Mutex, MutexGuard, OnceLock};
use thiserror::Error;

pub use signal_hook::consts::signal::{SIGHUP, SIGINT, SIGTERM};

/// The signals [`install`] handles: Ctrl-C, `kill`'s default and a closed terminal.
pub const SIGNALS: [i32; 3] = [SIGINT, SIGTERM, SIGHUP];

/// The stop flag: set by the first signal, never cleared.
static STOP: AtomicBool = AtomicBool::new(false);
/// The first signal's number (0: none yet).
static FIRST: AtomicI32 = AtomicI32::new(0);
/// How many signals the handler thread has read.
static COUNT: AtomicUsize = AtomicUsize::new(0);
/// How many [`ExitHold`]s are alive. A mutex, not an atomic: the handler decides to exit while
/// holding it, so no guard can be taken between its check and the exit.
static HOLDS: Mutex<usize> = Mutex::new(0);
/// The outcome of the one installation.
static INSTALLED: OnceLock<Result<(), String>> = OnceLock::new();

/// The signal handler could not be installed.
#[derive(Debug, Clone, Error)]
pub enum SignalError {
    /// Registering the signals or starting the thread that reads them failed.
    #[error("cannot install the handler of SIGINT/SIGTERM/SIGHUP: {reason}")]
    Install {
        /// The operating system's reason.
        reason: String,
    },
}

/// Install the handler of [`SIGNALS`] (once per process; later calls return the same flag, or
/// the same error) and return the stop flag it sets. Poll it with `flag.load(Ordering::SeqCst)`
/// (or `Relaxed`) in every loop that should stop, and hand it to the device.
///
/// Until this is called the signals keep their default action (the process dies at once), so
/// call it before anything that must not be cut short starts.
pub fn install() -> Result<&'static AtomicBool, SignalError> {
    let installed = INSTALLED.get_or_init(|| {
        let mut signals = Signals::new(SIGNALS).map_err(|e| e.to_string())?;
        std::thread::Builder::new()
            .name("pcm-signal".into())
            .spawn(move || {
                for sig in signals.forever() {
                    on_signal(sig);
                }
            })
            .map(drop)
            .map_err(|e| e.to_string())
    });
    match installed {
        Ok(()) => Ok(&STOP),
        Err(reason) => Err(SignalError::Install {
            reason: reason.clone(),
        }),
    }
}

/// Whether a stop was asked for (false if [`install`] was never called).
pub fn stop_requested() -> bool {
    STOP.load(Ordering::SeqCst)
}

/// The number of the first signal received, if any.
pub fn first_signal() -> Option<i32> {
    match FIRST.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// How many signals were received so far (see the module doc for repeated ones).
pub fn signal_count() -> usize {
    COUNT.load(Ordering::SeqCst)
}

/// The exit status after a signal: 128 + the first signal's number (130 SIGINT, 143 SIGTERM,
/// 129 SIGHUP), or `None` when none was received.
pub fn exit_status() -> Option<i32> {
    first_signal().map(status_of)
}

/// The conventional name of the handled signals (`"signal"` for any other number).
pub fn signal_name(sig: i32) -> &'static str {
    match sig {
        SIGINT => "SIGINT",
        SIGTERM => "SIGTERM",
        SIGHUP => "SIGHUP",
        _ => "signal",
    }
}

/// While held, no signal exits the process: take one for as long as a device is open (or
/// anything else that must be brought to a safe state before the process may end). Guards nest;
/// the last one dropped lifts the deferral. Dropping it never exits by itself: the holder
/// returns, and the binary exits with [`exit_status`].
#[must_use = "the exit is deferred only while the guard is alive"]
#[derive(Debug)]
pub struct ExitHold {
    _private: (),
}

/// Take an [`ExitHold`].
pub fn hold_exit() -> ExitHold {
    *holds() += 1;
    ExitHold { _private: () }
}

impl Drop for ExitHold {
    fn drop(&mut self) {
        let mut h = holds();
        *h = h.saturating_sub(1);
    }
}

/// Whether an [`ExitHold`] is alive now.
pub fn exit_held() -> bool {
    *holds() > 0
}

fn holds() -> MutexGuard<'static, usize> {
    // Nothing panics while holding it; a poisoned count is still the count.
    HOLDS.lock().unwrap_or_else(|e| e.into_inner())
}

fn status_of(sig: i32) -> i32 {
    128 + sig
}

/// What the handler thread does with a signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Action {
    /// The first signal: set the flag.
    Stop,
    /// A later one while a guard is held: say so, do not exit.
    Defer,
    /// A later one while no guard is held: exit with this status.
    Exit(i32),
}

/// The decision for the `nth` signal (1-based), the first having been `first`, with `holds`
/// guards alive.
fn decide(nth: usize, first: i32, holds: usize) -> Action {
    if nth <= 1 {
        Action::Stop
    } else if holds > 0 {
        Action::Defer
    } else {
        Action::Exit(status_of(first))
    }
}

fn on_signal(sig: i32) {
    let nth = COUNT.fetch_add(1, Ordering::SeqCst) + 1;
    if nth == 1 {
        // The number before the flag: whoever sees the flag also sees the signal.
        FIRST.store(sig, Ordering::SeqCst);
        STOP.store(true, Ordering::SeqCst);
    }
    let first = FIRST.load(Ordering::SeqCst);
    let h = holds();
    let held = *h > 0;
    let action = decide(nth, first, *h);
    if let Action::Exit(status) = action {
        // Still holding the count's lock: no guard can be taken before the process is gone.
        std::process::exit(status);
    }
    drop(h);
    let name = signal_name(sig);
    let status = status_of(first);
    match action {
        Action::Stop if held => eprintln!(
            "interrupted by {name}: stopping; the arm is vented and verified before pcm exits \
             (status {status})"
        ),
        Action::Stop => {
            eprintln!("interrupted by {name}: finishing (signal again to quit at once)")
        }
        _ => eprintln!(
            "{name} again: the arm is being vented first; pcm exits (status {status}) once it \
             is vented and verified"
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_signal_stops_later_ones_exit_unless_held() {
        assert_eq!(decide(1, SIGINT, 0), Action::Stop);
        assert_eq!(decide(1, SIGTERM, 3), Action::Stop);
        assert_eq!(decide(2, SIGINT, 0), Action::Exit(130));
        assert_eq!(decide(2, SIGTERM, 0), Action::Exit(143));
        assert_eq!(decide(5, SIGHUP, 0), Action::Exit(129));
        assert_eq!(decide(2, SIGINT, 1), Action::Defer);
        assert_eq!(decide(9, SIGINT, 2), Action::Defer);
    }

    #[test]
    fn names_and_statuses() {
        assert_eq!(
            SIGNALS.map(status_of),
            [130, 143, 129],
            "Linux numbers: SIGINT 2, SIGTERM 15, SIGHUP 1"
        );
        assert_eq!(signal_name(SIGTERM), "SIGTERM");
        assert_eq!(signal_name(0), "signal");
    }

    #[test]
    fn installed_once_no_signal_yet_and_guards_nest() {
        let a = install().unwrap();
        let b = install().unwrap();
        assert!(std::ptr::eq(a, b));
        assert!(!stop_requested());
        assert_eq!(first_signal(), None);
        assert_eq!(exit_status(), None);
        let g1 = hold_exit();
        let g2 = hold_exit();
        assert!(exit_held());
        drop(g1);
        assert!(exit_held());
        drop(g2);
        assert!(!exit_held());
    }
}
