//! The plant side of the HIL bridge: the rigid-body dynamics of the 6-SPS platform.

pub mod dynamics;
pub mod plant;

pub use dynamics::{PlantState, PlatformDynamics, Rk4Integrator};
