//! What the emulator is told: the rig, the bus, the drives' behaviours, where they latch.

use bridge::canopen::{BusConfig, PdoMapping};
use bridge::Rig;
use nalgebra::Vector6;

use crate::quirks::DriveProfile;

#[derive(Debug, Clone)]
pub struct EmulatorConfig {
    pub rig: Rig,
    pub bus: BusConfig,
    pub mapping: PdoMapping,
    pub lockstep: bool,
    pub initial_pose: Vector6<f64>,
    pub heartbeat_ms: u16,
    pub integrator_step_s: f64,
    /// Stop when every drive has been started and then stopped by NMT.
    pub exit_on_nmt_stop: bool,
    /// A drive in Operation enabled faults after this many periods without SYNC or RPDO1, or of
    /// commands above its maximum force (real time only: lockstep time is the controller's).
    pub watchdog_periods: u32,
    /// The mappings the drives have at power-up (None: `mapping`, ready for the controller;
    /// CiA 402's predefined ones for a drive out of the box). A controller may rewrite them in
    /// pre-operational; a drive uses what its dictionary holds when it is started.
    pub power_up_mapping: Option<PdoMapping>,
    /// The drives' vendor behaviours, per node (default: every drive the ideal one).
    pub quirks: DriveProfile,
    /// Each drive's serial number 0x1018:4, in leg order (empty: its node id).
    pub serials: Vec<u32>,
    /// The drives power up without a node id (LSS: 0xFF) and answer only LSS until a master
    /// gives them one (CiA 305); `bus.nodes` are then only placeholders.
    pub unconfigured: bool,
    /// Where on the plant's timeline a drive latches its SYNC and applies a command.
    pub latch_at: LatchAt,
    /// Seeds the drives' LSS answer delays (`lss-spread`): the same seed, the same delays.
    pub lss_answer_seed: u64,
    /// An actuator between each drive and its leg (None: ideal force sources, exact sensors).
    pub actuator: Option<hexapod_plant::LegActuators>,
}

/// Where on the plant's timeline a drive latches its feedback at a SYNC and applies an RPDO1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LatchAt {
    /// At the frame's receive stamp (the kernel's, or the modelled bus's end of EOF), as a drive
    /// that latches in hardware: the emulator's own scheduling stays out of the plant's timeline.
    #[default]
    Stamp,
    /// When the emulator's thread handles the frame: its scheduling jitter enters the plant's
    /// timeline (how the drives worked before; kept to measure the difference).
    Handling,
}

impl std::str::FromStr for LatchAt {
    type Err = String;
    fn from_str(s: &str) -> Result<LatchAt, String> {
        match s {
            "stamp" => Ok(LatchAt::Stamp),
            "handling" => Ok(LatchAt::Handling),
            _ => Err(format!("{s:?}: stamp or handling")),
        }
    }
}
