//! Process-wide stop signals every device checks each cycle: a panic anywhere in the process
//! (through [`install_panic_hook`]) and an interrupt flag
//! ([`crate::device::Device::set_interrupt_flag`]; the binary's is `pcm_signal::install()`, set
//! by SIGINT, SIGTERM or SIGHUP), either of which sends an armed device to its safe state.
//!
//! A panic in the thread that owns the device also unwinds through the device's `Drop`, which
//! vents; the hook covers panics in other threads.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Once;

static PANICKED: AtomicBool = AtomicBool::new(false);
static HOOK: Once = Once::new();

/// Install (once per process) a panic hook that records the panic for every device, then runs
/// the previous hook (so the message is still printed).
pub fn install_panic_hook() {
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            PANICKED.store(true, Ordering::SeqCst);
            previous(info);
        }));
    });
}

/// Whether any thread has panicked since [`install_panic_hook`].
pub fn panicked() -> bool {
    PANICKED.load(Ordering::SeqCst)
}
