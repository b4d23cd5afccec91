//! The shared contract of the hexapod HIL bridge: the rig description and its kinematics (used by
//! both the controller and the plant emulator), and the bus protocol, transports and timing.

pub mod cli;
pub mod kinematics;
pub mod plot;
pub mod rig;
pub mod scaling;

pub use rig::{Rig, RigError, LEGS};
