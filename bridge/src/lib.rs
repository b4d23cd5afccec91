//! The shared contract of the hexapod HIL bridge, along its seams:
//! - `protocol`: CAN frames, CANopen / CiA 402, SDO, PDO scaling, bus timing, DBC/EDS (pure);
//! - `transport`: one `Transport` trait, one backend per file (UDP, SocketCAN, memory) and fault
//!   injection;
//! - `telemetry`: iceoryx2 publish-subscribe, the monitor, latency reports, plots;
//! - `timing`: real-time set-up and the latency histograms;
//! - the model (rig, kinematics) is the `hexapod-model` crate (`bridge/model`), re-exported here.
//!
//! The older flat paths (`bridge::canopen`, `bridge::faults`, …) are re-exports of the same modules.

pub mod cli;
pub mod latency_model;
pub mod sdo_client;
pub mod protocol;
pub mod signals;
pub mod stall_probe;
pub mod telemetry;
pub mod timing;
pub mod transport;

pub use protocol::{bus_file, bus_model, bus_timeline, busload, can_error, canopen, cia402, cob, emcy, files, frame, frame_bits, scaling, sdo};
pub use telemetry::{monitor, plot, report};
pub use transport::{faults, python_can};

pub use hexapod_model::{dynamics, kinematics, rig, Rig, RigError, LEGS};

/// Property-test case count: `HIL_FUZZ_CASES` (scripts/fuzz.sh sets a million), else `default`.
#[doc(hidden)]
pub fn fuzz_cases(default: u32) -> u32 {
    std::env::var("HIL_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}
