//! Ctrl-C and SIGTERM: set a flag that loops poll at least once per cycle (no work in the handler).
//!
//! One owner of the signals in every process: signal-hook registers the flag; iceoryx2's nodes
//! are created with their own signal handling disabled (`telemetry`), so neither replaces the
//! other's handler.

use std::sync::atomic::AtomicBool;
use std::sync::{Arc, OnceLock};

static STOP: OnceLock<Arc<AtomicBool>> = OnceLock::new();

/// The process's stop flag, with SIGINT and SIGTERM registered on first use.
pub fn stop_flag() -> Arc<AtomicBool> {
    STOP.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            // Fails only for the signals the OS forbids handling (SIGKILL, SIGSTOP): not these.
            if let Err(e) = signal_hook::flag::register(signal, flag.clone()) {
                eprintln!("warning: signal {signal} not handled ({e}): stop with SIGKILL only");
            }
        }
        flag
    })
    .clone()
}
