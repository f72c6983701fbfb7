//! Ctrl-C for commands that log: a process-wide flag that the first Ctrl-C (or SIGTERM) sets,
//! so the command leaves its loop and calls [`crate::Logger::finish`] normally. A second Ctrl-C
//! exits at once with status 130; the log then keeps everything up to its last flush.

use crate::writer::LogError;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;

static FLAG: AtomicBool = AtomicBool::new(false);
static INSTALLED: OnceLock<Result<(), String>> = OnceLock::new();

/// Install the Ctrl-C/SIGTERM handler (once per process; later calls return the same flag) and
/// return the flag it sets. Poll it with `flag.load(Ordering::Relaxed)` in the main loop.
///
/// Fails only when another handler was installed through the `ctrlc` crate first.
pub fn ctrlc_flag() -> Result<&'static AtomicBool, LogError> {
    let installed = INSTALLED.get_or_init(|| {
        ctrlc::set_handler(|| {
            if FLAG.swap(true, Ordering::SeqCst) {
                // Second interrupt: the user wants out now.
                std::process::exit(130);
            }
            eprintln!("interrupted: finishing (press Ctrl-C again to quit at once)");
        })
        .map_err(|e| e.to_string())
    });
    match installed {
        Ok(()) => Ok(&FLAG),
        Err(reason) => Err(LogError::Interrupt {
            reason: reason.clone(),
        }),
    }
}

/// Whether the flag of [`ctrlc_flag`] has been set (false if it was never installed).
pub fn interrupted() -> bool {
    FLAG.load(Ordering::Relaxed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flag_is_installed_once_and_starts_clear() {
        let a = ctrlc_flag().unwrap();
        let b = ctrlc_flag().unwrap();
        assert!(std::ptr::eq(a, b));
        assert!(!interrupted());
    }
}
