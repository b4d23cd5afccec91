//! The whole HIL run on a modelled CAN bus, in virtual time, in one thread: the controller's
//! start-up (SDO, NMT, CiA 402), its cyclic phase on the one control loop, the safe stop, and the
//! six emulated drives with the plant behind them, all on the modelled bus's clock. Nothing here
//! is a second implementation: the controller code is `startup` and `bus_port`, the drives are
//! `plant_emulator::Emulator`; only the bus and the clock are modelled.

use std::sync::atomic::AtomicBool;

use bridge::bus_model::Delivery;
use bridge::bus_timeline::BusProfile;
use bridge::canopen::{BusConfig, DecodeCounters, PdoMapping};
use bridge::latency_model::LatencyModel;
use bridge::scaling::PdoScaling;
use bridge::telemetry::ControllerSample;
use bridge::transport::modelled::{ModelledBusCounters, ModelledBusError};
use bridge::transport::{ModelledBus, ModelledBusOptions, Transport};
use bridge::Rig;
use nalgebra::Vector6;
use plant_emulator::emulator::{Emulator, EmulatorConfig, EmulatorError, EmulatorReport};

use crate::bus_port::{self, RunError, RunOptions};
use crate::control_loop::LoopOutcome;
use crate::cycle::ControlCycle;
use crate::startup::{self, StartUpError};

/// How the modelled rig is built: the bus and the nodes' timing.
#[derive(Debug, Clone)]
pub struct ModelledRig {
    pub profile: BusProfile,
    pub mapping: PdoMapping,
    pub bus: BusConfig,
    pub initial_pose: Vector6<f64>,
    /// From a frame's end of EOF to the drive's answer queued (SYNC to TPDO1).
    pub drive_response: LatencyModel,
    pub heartbeat_ms: u16,
    pub integrator_step_s: f64,
    /// The drives' watchdogs (SYNC, RPDO1, over-force) in periods.
    pub watchdog_periods: u32,
    pub tx_queue_frames: usize,
    pub drive_tx_order: bridge::bus_model::TxOrder,
    /// Keep every frame (for `--bus-log` and `--bus-csv`).
    pub keep_frames: bool,
}

/// What a modelled run did.
pub struct ModelledOutcome {
    pub outcome: LoopOutcome,
    pub undecoded: DecodeCounters,
    pub emulator: EmulatorReport,
    /// The drives' own failure, if they stopped answering because of one.
    pub emulator_error: Option<String>,
    pub counters: ModelledBusCounters,
    /// Fraction of the cyclic phase each bus was busy.
    pub cyclic_load: Vec<f64>,
    /// Virtual time the start-up took (s).
    pub startup_s: f64,
    pub frames: Vec<(usize, Delivery)>,
    /// Failures of the safe stop's sends.
    pub shutdown_errors: Vec<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum ModelledRunError {
    #[error("modelled bus: {0}")]
    Bus(#[from] ModelledBusError),
    #[error("start-up: {source}{}", .drives.as_ref().map(|e| format!(" (the drives: {e})")).unwrap_or_default())]
    StartUp { source: StartUpError, drives: Option<String> },
    #[error(transparent)]
    Run(#[from] RunError),
}

/// Runs `cycles` control cycles of `cycle`'s law on the modelled rig; `opts.modelled_controller`
/// is the controller node's timing (its default when None).
pub fn run_modelled(
    rig: &Rig,
    modelled: &ModelledRig,
    cycle: &mut ControlCycle,
    opts: &RunOptions,
    cycles: u64,
    telemetry: &mut dyn FnMut(&ControllerSample),
) -> Result<ModelledOutcome, ModelledRunError> {
    let emulator = Emulator::new(EmulatorConfig {
        rig: rig.clone(),
        bus: modelled.bus.clone(),
        mapping: modelled.mapping.clone(),
        lockstep: false,
        initial_pose: modelled.initial_pose,
        heartbeat_ms: modelled.heartbeat_ms,
        integrator_step_s: modelled.integrator_step_s,
        exit_on_nmt_stop: false,
        watchdog_periods: modelled.watchdog_periods,
    });
    let options = ModelledBusOptions {
        profile: modelled.profile,
        drive_nodes: modelled.bus.nodes.iter().map(|n| n.get()).collect(),
        drive_response: modelled.drive_response.clone(),
        tx_queue_frames: modelled.tx_queue_frames,
        drive_tx_order: modelled.drive_tx_order,
        keep_frames: modelled.keep_frames,
    };
    let mut world = ModelledBus::new(options, emulator)?;
    let mut opts = opts.clone();
    opts.lockstep = false;
    opts.modelled_controller.get_or_insert_with(Default::default);
    let period_s = cycle.period_s;
    if let Err(source) = startup::start_up(&mut world, &modelled.bus, &modelled.mapping, rig.rated_force_n, period_s, &opts) {
        let drives = world.agent_error().map(|e| e.to_string());
        startup::shut_down(&mut world, &modelled.bus);
        return Err(ModelledRunError::StartUp { source, drives });
    }
    let startup_ns = world.now_ns();
    let busy_at_start: Vec<f64> = world.counters().busy_s;
    let mut outcome = LoopOutcome::new();
    let scaling = PdoScaling::for_rig(rig);
    let undecoded = bus_port::cyclic(&mut world, &modelled.bus, &scaling, cycle, &opts, cycles, &AtomicBool::new(false), &mut outcome, telemetry)?;
    let cyclic_s = (world.now_ns() - startup_ns) as f64 * 1e-9;
    let cyclic_load = world.counters().busy_s.iter().zip(&busy_at_start).map(|(end, start)| if cyclic_s > 0.0 { (end - start) / cyclic_s } else { 0.0 }).collect();
    let shutdown_errors = startup::shut_down(&mut world, &modelled.bus).into_iter().map(|e| e.to_string()).collect();
    // Let the safe stop's frames reach the drives.
    let settle = world.now_ns() + 10_000_000;
    world.sleep_until_ns(settle);
    let emulator_error = world.agent_error().map(|e: &EmulatorError| e.to_string());
    let emulator = world.agent_mut().finish();
    Ok(ModelledOutcome {
        outcome,
        undecoded,
        emulator,
        emulator_error,
        counters: world.counters(),
        cyclic_load,
        startup_s: startup_ns as f64 * 1e-9,
        frames: world.frames().to_vec(),
        shutdown_errors,
    })
}
