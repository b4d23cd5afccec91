//! The plant side of the HIL bridge: the rigid-body dynamics of the 6-SPS platform and the six
//! emulated CiA 402 drives in front of it.

pub mod dictionary;
/// The platform's rigid-body dynamics live in the model crate (the laws' nominal model uses them
/// too); re-exported here where the plant's users have always found them.
pub use bridge::dynamics;
pub mod emulator;
pub mod plant;
pub mod quirks;

/// What `plant-emulator` prints on stderr (`plant-emulator: six drives on BUS (...)`) once its
/// drives are on the bus, just before they boot: the readiness signal scripts and tests wait for.
pub const READY_LINE: &str = "six drives on";

pub use dynamics::{PlantState, PlatformDynamics, Rk4Integrator};

#[cfg(test)]
mod quirk_tests;
