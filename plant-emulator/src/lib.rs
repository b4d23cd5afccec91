//! The plant side of the HIL bridge: the six emulated CiA 402 drives in front of the 6-SPS
//! platform (the plant itself, dynamics and brakes, is the `hexapod-plant` crate).

pub mod dictionary;
pub mod emcy_code;
/// The platform's rigid-body dynamics live in the model crate (the laws' nominal model uses them
/// too); re-exported here where the plant's users have always found them.
pub use hexapod_plant::dynamics;
pub mod emulator;
/// The plant the drives act on: its own crate, re-exported where its users found it.
pub use hexapod_plant as plant;
pub mod quirks;

/// What `plant-emulator` prints on stderr (`plant-emulator: six drives on BUS (...)`) once its
/// drives are on the bus, just before they boot: the readiness signal scripts and tests wait for.
pub const READY_LINE: &str = "six drives on";

pub use dynamics::{PlantState, PlatformDynamics, Rk4Integrator};

#[cfg(test)]
mod lss_tests;
#[cfg(test)]
mod quirk_tests;
#[cfg(test)]
mod test_rig;
