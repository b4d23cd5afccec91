//! The bus contract, pure (no I/O but reading its files; no transport, no clock): the bus
//! configuration file (`bus_file`), the one frame table (`cob`), CAN frames (`frame`), SocketCAN's
//! error frames (`can_error`), CANopen messages and the PDO mapping (`canopen`), the SDO codec and
//! server (`sdo`), EMCY codes in words (`emcy`), the CiA 402 state machine (`cia402`), PDO units
//! (`scaling`), LSS commissioning (`lss`, CiA 305), bus timing (`busload`: worst case; `frame_bits`: exact lengths; `bus_model`: a
//! classic or FD bus with arbitration in virtual time; `bus_timeline`: the control cycle on it),
//! the DBC/EDS files rendered from the same tables (`files`), pcap captures (`pcap`), a frame's CANopen meaning as fields (`meaning`), and the house's one seeded
//! generator (`split_mix`).

pub mod bus_file;
pub mod bus_model;
pub mod bus_timeline;
pub mod busload;
pub mod can_error;
pub mod canopen;
pub mod cob;
pub mod cia402;
pub mod emcy;
pub mod files;
pub mod frame;
pub mod frame_bits;
pub mod lss;
pub mod meaning;
pub mod pcap;
pub mod scaling;
pub mod sdo;
pub mod split_mix;

pub use hexapod_model::{Rig, LEGS};

/// Property-test case count: `HIL_FUZZ_CASES` (scripts/fuzz.sh sets a million), else `default`.
#[doc(hidden)]
pub fn fuzz_cases(default: u32) -> u32 {
    std::env::var("HIL_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}
