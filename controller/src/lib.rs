//! The controller of the HIL bridge: the paper's synchronised fast terminal sliding mode law and
//! its two baselines, the reference trajectory, and the control cycle shared by the offline
//! simulation and the real-time loop.

pub mod cycle;
pub mod gains;
pub mod laws;
pub mod plots;
pub mod report;
pub mod run;
pub mod sim;
pub mod trajectory;
