//! The shared contract of the hexapod HIL bridge, along its seams:
//! - `protocol`: CAN frames, CANopen / CiA 402, SDO, PDO scaling, bus timing, DBC/EDS: the pure
//!   `hexapod-protocol` crate (`bridge/protocol`), re-exported here;
//! - `transport`: one `Transport` trait, one backend per file (UDP, SocketCAN, memory) and fault
//!   injection;
//! - `telemetry`: the samples and their iceoryx2 publish-subscribe, the record file, the wire layout;
//! - `timing`: real-time set-up and the latency histograms; `stall_probe`: who stalled the loop;
//! - the model (rig, kinematics) is the `hexapod-model` crate (`bridge/model`), re-exported here.
//!
//! Above this crate, by dependency: reports, plots and the local monitor (`hil-report`,
//! `bridge/report`), the Zenoh relay and remote monitor (`hil-remote`, `bridge/remote`), the
//! `hil-bridge` binary (`bridge/hil-bridge`). The emulator needs none of them.
//!
//! The flat paths (`bridge::canopen`, `bridge::faults`, …) are re-exports of the same modules.

pub mod cli;
pub mod latency_model;
pub mod loop_timing;
pub mod lss_master;
pub mod sdo_client;
pub mod sdo_exchange;
pub mod signals;
pub mod stall_probe;
pub mod telemetry;
pub mod timing;
pub mod transport;

pub use hexapod_protocol as protocol;
pub use protocol::{bus_file, bus_model, bus_timeline, busload, can_error, canopen, cia402, cob, emcy, files, frame, frame_bits, lss, meaning, pcap, scaling, sdo, split_mix};
pub use transport::{faults, python_can};

pub use hexapod_model::{dynamics, kinematics, rig, ConfigError, Rig, RigError, LEGS};

#[doc(hidden)]
pub use protocol::fuzz_cases;
