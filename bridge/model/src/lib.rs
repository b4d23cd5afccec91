//! The model of the rig: its description (`rig`, read from a validated TOML file) and its
//! kinematics (`kinematics`), shared by the controller, the laws and the plant emulator. Pure:
//! no I/O beyond reading the rig file, no clock, no allocation in the kinematics.

pub mod config;
pub mod dynamics;
pub mod kinematics;
pub mod rig;

pub use kinematics::{JointGeometry, LEGS};
pub use config::ConfigError;
pub use rig::{Rig, RigError};
