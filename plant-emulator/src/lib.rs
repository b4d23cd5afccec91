//! The plant side of the HIL bridge: the rigid-body dynamics of the 6-SPS platform and the six
//! emulated CiA 402 drives in front of it.

pub mod dictionary;
pub mod dynamics;
pub mod emulator;
pub mod plant;

pub use dynamics::{PlantState, PlatformDynamics, Rk4Integrator};
