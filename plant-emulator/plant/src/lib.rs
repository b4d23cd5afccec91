//! The plant of the HIL bridge: the 6-SPS platform's rigid-body dynamics (`hexapod-model`'s,
//! re-exported here) with what a drive does to a force command and to a measurement, and the
//! holding brakes (`Plant`).
//!
//! Both the emulated drives (`plant-emulator`) and the controller's offline simulation use it, so
//! a lockstep run over the bus and `controller sim` compute the same numbers; the controller's
//! library links the plant without the emulated drives. `actuator`: what stands between a drive's
//! force command and its leg on a real rig (`Plant::with_actuators`).
//!
//! No bus, no clock, no I/O but reading a rig or actuator file: the crate links neither transports nor telemetry
//! (`tests/tests/seams.rs`).

pub use hexapod_model::dynamics;
pub mod actuator;
pub mod actuator_file;
mod plant;

pub use dynamics::{DynamicsError, Payload, PlantState, PlatformDynamics, Rk4Integrator, DEFAULT_STEP_S};
pub use actuator::{ActuatorParams, LegActuator};
pub use actuator_file::{actuator_flag, load_actuator, ActuatorError, ActuatorSpec, LegActuators, LegOverride};
pub use plant::{LegMeasurement, Plant};
