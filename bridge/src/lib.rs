//! The shared contract of the hexapod HIL bridge: the rig description and its kinematics (used by
//! both the controller and the plant emulator), the CANopen protocol, the transports, bus timing.

pub mod busload;
pub mod canopen;
pub mod cia402;
pub mod cli;
pub mod faults;
pub mod files;
pub mod frame;
pub mod monitor;
pub mod plot;
pub mod python_can;
pub mod report;
pub mod scaling;
pub mod sdo;
pub mod signals;
pub mod telemetry;
pub mod timing;
pub mod transport;

pub use hexapod_model::{kinematics, rig, Rig, RigError, LEGS};

/// Property-test case count: `HIL_FUZZ_CASES` (scripts/fuzz.sh sets a million), else `default`.
#[doc(hidden)]
pub fn fuzz_cases(default: u32) -> u32 {
    std::env::var("HIL_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}
