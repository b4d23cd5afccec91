//! The control laws, pure: `(measurement, reference) → forces`, no I/O, no clock, no allocation.
//! The same law runs offline, in lockstep and in real time; this crate links no transport,
//! telemetry or plotting crate (a test of the workspace checks it).
//!
//! - `laws`: the paper's synchronised fast terminal sliding mode law (20), ASSTC (Appendix C),
//!   joint PID; the synchronisation and coupling errors.
//! - `delay_compensated`: `ftsm-dc`, law (20) on the state predicted over the feedback's delay.
//! - `gains`: Table 2 and gains files, validated.
//! - `trajectory`: section 4's pose trajectory and its joint-space image.

pub mod delay_compensated;
pub mod ftsm;
pub mod gains;
pub mod implicit_step;
pub mod laws;
pub mod trajectory;
