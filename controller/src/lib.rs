//! The controller of the HIL bridge: the paper's synchronised fast terminal sliding mode law and
//! its two baselines, the reference trajectory, and the one control loop
//! (wait → read → supervise → compute → write → record) with its ports: the simulated plant, the
//! bus in lockstep, the bus in real time (a modelled bus in virtual time is a transport; the run on
//! it with the emulated drives is `controller-cli`'s); `sweep` runs the offline loop over a grid
//! of laws, delays and plant model errors.

pub mod boot;
pub mod campaign;
pub mod campaign_draw;
pub mod campaign_report;
pub mod bus_port;
pub mod commission;
pub mod control_loop;
pub mod cycle;
pub mod demo_verdict;
pub mod plots;
pub mod port;
pub mod recording;
pub mod replay;
pub mod report;
pub mod sim;
pub mod session;
/// The boot's old path (`controller::startup::survey`, …), kept for its callers.
pub use boot as startup;
pub mod summary;
pub mod supervisor;
pub mod sweep;

pub use hexapod_laws::{gains, implicit_step, laws, trajectory};
