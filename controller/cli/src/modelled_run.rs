//! The whole HIL run on a modelled CAN bus, in virtual time, in one thread: the controller's
//! start-up (SDO, NMT, CiA 402), its cyclic phase on the one control loop, the safe stop, and the
//! six emulated drives with the plant behind them, all on the modelled bus's clock. Nothing here
//! is a second implementation: the controller code is the `session` (`boot`, `bus_port`), the drives are
//! `plant_emulator::Emulator`; only the bus and the clock are modelled.

use std::sync::atomic::AtomicBool;

use bridge::bus_model::Delivery;
use bridge::bus_timeline::BusProfile;
use bridge::canopen::{BusConfig, DecodeCounters, PdoMapping};
use bridge::latency_model::LatencyModel;
use bridge::telemetry::ControllerSample;
use bridge::transport::modelled::{ModelledBusCounters, ModelledBusError};
use bridge::transport::faults::{FaultSpec, FaultyTransport};
use bridge::transport::{FaultCounters, ModelledBus, ModelledBusOptions, Transport};
use bridge::Rig;
use nalgebra::Vector6;
use plant_emulator::emulator::{Emulator, EmulatorConfig, EmulatorError, EmulatorReport};

use controller::bus_port::{RunError, RunOptions};
use controller::control_loop::LoopOutcome;
use controller::cycle::ControlCycle;
use controller::session::BusSession;
use controller::boot::StartUpError;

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
    /// Faults injected into the frames the controller sends (as `controller run --faults`).
    pub faults: Option<FaultSpec>,
    /// Seeded random bit errors on the wire (error frames, retransmissions, fault confinement).
    pub bit_errors: Option<bridge::bus_model::BitErrors>,
    /// Every drive loses power at this virtual time (s): from then on they send and hear
    /// nothing, as an emulator killed or a drive cabinet switched off.
    pub drives_power_off_at_s: Option<f64>,
    /// The drives' vendor behaviours (default: ideal drives).
    pub quirks: plant_emulator::quirks::DriveProfile,
    /// The bus file the controller boots with (None: the emulator's linear drives on `bus`
    /// with `mapping`, as `controller sim --bus-model` has them).
    pub setup: Option<bridge::bus_file::BusSetup>,
    /// The mappings the drives power up with (None: `mapping`, ready for the controller).
    pub power_up_mapping: Option<PdoMapping>,
    /// How long the world runs on after the controller's safe stop (s): its frames reach the
    /// drives, and the drives' own timers (life guarding) may act.
    pub after_stop_s: f64,
    /// The drives' serial numbers in leg order (empty: their node ids), and whether they power
    /// up without a node id (LSS), waiting to be commissioned.
    pub serials: Vec<u32>,
    pub unconfigured: bool,
    /// Record each cycle's instants, the controller's and the drives' (`ModelledOutcome`'s
    /// `outcome.timing` and `drive_timing`: what `controller sim --replay-timing` replays).
    pub record_timing: bool,
    /// Keep the plant's ground truth at every SYNC (`ModelledOutcome::ground_truth`).
    pub record_ground_truth: bool,
    /// An actuator behind each drive (None: ideal force sources, exact sensors).
    pub actuator: Option<hexapod_plant::LegActuators>,
}

impl ModelledRig {
    /// The emulator's six drives on `profile` with the documented defaults: the default mapping,
    /// drives answering 50 µs after a frame's end of EOF with priority-ordered mailboxes, 100 ms
    /// heartbeats, three-period watchdogs, 32-frame transmit queues, no faults, no bit errors.
    pub fn defaults(profile: BusProfile, initial_pose: Vector6<f64>) -> ModelledRig {
        ModelledRig {
            profile,
            mapping: PdoMapping::default(),
            bus: BusConfig::default_six(),
            initial_pose,
            drive_response: LatencyModel::fixed_s(bridge::bus_timeline::NodeTiming::default().drive_sync_to_tpdo_s),
            heartbeat_ms: 100,
            integrator_step_s: hexapod_plant::dynamics::DEFAULT_STEP_S,
            watchdog_periods: 3,
            tx_queue_frames: 32,
            drive_tx_order: bridge::bus_model::TxOrder::ByIdentifier,
            keep_frames: false,
            faults: None,
            bit_errors: None,
            drives_power_off_at_s: None,
            quirks: Default::default(),
            setup: None,
            power_up_mapping: None,
            after_stop_s: 0.01,
            serials: Vec::new(),
            unconfigured: false,
            record_timing: false,
            record_ground_truth: false,
            actuator: None,
        }
    }
}

/// The six emulated drives on the modelled bus, with their power supply: until `off_at_ns`
/// they are the emulator; after it, silent and deaf.
struct PoweredDrives {
    emulator: Emulator,
    off_at_ns: u64,
}

impl PoweredDrives {
    fn powered(&self, t: &dyn Transport) -> bool {
        t.now_ns() < self.off_at_ns
    }
}

impl bridge::transport::BusAgent for PoweredDrives {
    type Error = EmulatorError;
    fn start(&mut self, t: &mut dyn Transport) -> Result<(), EmulatorError> {
        self.emulator.start(t)
    }
    fn on_frame(&mut self, t: &mut dyn Transport, frame: &bridge::frame::Frame, heard_by: &[u8]) -> Result<(), EmulatorError> {
        if !self.powered(t) {
            return Ok(());
        }
        bridge::transport::BusAgent::on_frame(&mut self.emulator, t, frame, heard_by)
    }
    fn next_timer_ns(&self) -> u64 {
        let next = bridge::transport::BusAgent::next_timer_ns(&self.emulator);
        if next >= self.off_at_ns {
            u64::MAX
        } else {
            next
        }
    }
    fn on_timer(&mut self, t: &mut dyn Transport) -> Result<(), EmulatorError> {
        if !self.powered(t) {
            return Ok(());
        }
        bridge::transport::BusAgent::on_timer(&mut self.emulator, t)
    }
    fn on_error_state(&mut self, t: &mut dyn Transport, node: u8, state: bridge::bus_model::ErrorState) -> Result<(), EmulatorError> {
        if !self.powered(t) {
            return Ok(());
        }
        bridge::transport::BusAgent::on_error_state(&mut self.emulator, t, node, state)
    }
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
    /// When cycle 0 began on the bus's clock (s): cycle k begins a k periods later.
    pub first_cycle_s: f64,
    pub frames: Vec<(usize, Delivery)>,
    /// Failures of the safe stop's sends.
    pub shutdown_errors: Vec<String>,
    /// What the fault injection did to the controller's frames.
    pub injected: Option<FaultCounters>,
    /// Each SYNC's latch and its commands' actuation, when `record_timing`.
    pub drive_timing: Vec<bridge::loop_timing::DriveSyncTiming>,
    /// The plant's ground truth at each SYNC, `(bus clock ns, sample)`, when `record_ground_truth`.
    pub ground_truth: Vec<(u64, bridge::telemetry::PlantSample)>,
}

#[derive(Debug, thiserror::Error)]
pub enum ModelledRunError {
    #[error("modelled bus: {0}")]
    Bus(#[from] ModelledBusError),
    #[error("start-up: {source}{}", .drives.as_ref().map(|e| format!(" (the drives: {e})")).unwrap_or_default())]
    StartUp { source: StartUpError, drives: Option<String>, emulator: Box<EmulatorReport> },
    #[error(transparent)]
    Run(#[from] RunError),
    #[error("PDO mapping: {0}")]
    Mapping(String),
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
    let mut emulator = Emulator::new(EmulatorConfig {
        rig: rig.clone(),
        bus: modelled.bus.clone(),
        mapping: modelled.mapping.clone(),
        lockstep: false,
        initial_pose: modelled.initial_pose,
        heartbeat_ms: modelled.heartbeat_ms,
        integrator_step_s: modelled.integrator_step_s,
        exit_on_nmt_stop: false,
        watchdog_periods: modelled.watchdog_periods,
        power_up_mapping: modelled.power_up_mapping.clone(),
        quirks: modelled.quirks.clone(),
        serials: modelled.serials.clone(),
        unconfigured: modelled.unconfigured,
        latch_at: Default::default(),
        lss_answer_seed: 0,
        actuator: modelled.actuator,
    });
    if modelled.record_timing {
        // A SYNC a cycle, and a few of the start-up's.
        emulator = emulator.record_timing(cycles as usize + 64);
    }
    if modelled.record_ground_truth {
        emulator = emulator.record_ground_truth(cycles as usize + 64);
    }
    let options = ModelledBusOptions {
        profile: modelled.profile,
        drive_nodes: modelled.bus.nodes.iter().map(|n| n.get()).collect(),
        drive_response: modelled.drive_response.clone(),
        tx_queue_frames: modelled.tx_queue_frames,
        drive_tx_order: modelled.drive_tx_order,
        keep_frames: modelled.keep_frames,
        bit_errors: modelled.bit_errors,
    };
    let off_at_ns = modelled.drives_power_off_at_s.map_or(u64::MAX, |s| (s * 1e9).round() as u64);
    let mut world = ModelledBus::new(options, PoweredDrives { emulator, off_at_ns })?;
    let mut opts = opts.clone();
    opts.lockstep = false;
    opts.modelled_controller.get_or_insert_with(Default::default);
    let layout = modelled.mapping.layout().map_err(|e| ModelledRunError::Mapping(e.to_string()))?;
    opts.command_transit_s = modelled.profile.command_transit_s(layout.rpdo1_len, modelled.bus.nodes.len());
    let phases = match &modelled.faults {
        Some(spec) => {
            let mut faulty = FaultyTransport::new(&mut world, *spec);
            let p = run_phases(&mut faulty, rig, modelled, cycle, &opts, cycles, telemetry);
            p.map(|mut p| {
                p.injected = Some(faulty.counters);
                p
            })
        }
        None => run_phases(&mut world, rig, modelled, cycle, &opts, cycles, telemetry),
    };
    let drives = world.agent_error().map(|e: &EmulatorError| e.to_string());
    let p = match phases {
        Ok(p) => p,
        Err(PhaseError::StartUp(source)) => return Err(ModelledRunError::StartUp { source, drives, emulator: Box::new(world.agent_mut().emulator.finish()) }),
        Err(PhaseError::Run(e)) => return Err(e.into()),
    };
    let cyclic_s = (p.cyclic_end_ns - p.startup_ns) as f64 * 1e-9;
    let cyclic_load = p.busy_at_end.iter().zip(&p.busy_at_start).map(|(end, start)| if cyclic_s > 0.0 { (end - start) / cyclic_s } else { 0.0 }).collect();
    let drive_timing = world.agent_mut().emulator.timing().to_vec();
    let ground_truth = world.agent_mut().emulator.ground_truth().to_vec();
    let emulator = world.agent_mut().emulator.finish();
    // The loop's own record of when cycle 0 was due (the start-up's end + one period).
    let first_cycle_s = p.outcome.first_scheduled_ns.map_or(p.startup_ns as f64 * 1e-9, |ns| ns as f64 * 1e-9);
    Ok(ModelledOutcome {
        outcome: p.outcome,
        undecoded: p.undecoded,
        emulator,
        emulator_error: drives,
        counters: world.counters(),
        cyclic_load,
        startup_s: p.startup_ns as f64 * 1e-9,
        first_cycle_s,
        frames: world.frames().to_vec(),
        shutdown_errors: p.shutdown_errors,
        injected: p.injected,
        drive_timing,
        ground_truth,
    })
}

/// How long each modelled bus has been busy (s), through whatever sits in front of it.
trait BusBusy {
    fn busy_s(&self) -> Vec<f64>;
}

impl<A: bridge::transport::BusAgent> BusBusy for ModelledBus<A> {
    fn busy_s(&self) -> Vec<f64> {
        self.counters().busy_s
    }
}

impl<T: BusBusy + ?Sized> BusBusy for &mut T {
    fn busy_s(&self) -> Vec<f64> {
        (**self).busy_s()
    }
}

impl<T: Transport + BusBusy> BusBusy for FaultyTransport<T> {
    fn busy_s(&self) -> Vec<f64> {
        self.inner().busy_s()
    }
}

struct Phases {
    outcome: LoopOutcome,
    undecoded: DecodeCounters,
    startup_ns: u64,
    cyclic_end_ns: u64,
    busy_at_start: Vec<f64>,
    busy_at_end: Vec<f64>,
    shutdown_errors: Vec<String>,
    injected: Option<FaultCounters>,
}

enum PhaseError {
    StartUp(StartUpError),
    Run(RunError),
}

/// Start-up, cyclic phase, safe stop, exactly as on a real bus, on `t` (the modelled bus, or
/// the fault injection in front of it). Bus time is read through `t` alone.
fn run_phases<T: Transport + BusBusy>(t: &mut T, rig: &Rig, modelled: &ModelledRig, cycle: &mut ControlCycle, opts: &RunOptions, cycles: u64, telemetry: &mut dyn FnMut(&ControllerSample)) -> Result<Phases, PhaseError> {
    let setup = modelled.setup.clone().unwrap_or_else(|| bridge::bus_file::BusSetup::linear(modelled.bus.clone(), modelled.mapping.clone(), rig.rated_force_n, modelled.heartbeat_ms));
    let mut session = BusSession::start(&mut *t, &setup, rig.max_force_n, cycle.period_s, opts).map_err(PhaseError::StartUp)?;
    let startup_ns = session.transport().now_ns();
    let busy_at_start = session.transport().busy_s();
    let mut outcome = if modelled.record_timing { LoopOutcome::new().recording_timing(cycles) } else { LoopOutcome::new() };
    let end = session.cyclic(cycle, opts, cycles, &AtomicBool::new(false), &mut outcome, telemetry).map_err(PhaseError::Run)?;
    let cyclic_end_ns = session.transport().now_ns();
    let busy_at_end = session.transport().busy_s();
    let (t, errors) = session.safe_stop();
    let shutdown_errors = errors.into_iter().map(|e| e.to_string()).collect();
    // Let the safe stop's frames reach the drives.
    let settle = t.now_ns() + (modelled.after_stop_s * 1e9) as u64;
    t.sleep_until_ns(settle);
    Ok(Phases { outcome, undecoded: end.undecoded, startup_ns, cyclic_end_ns, busy_at_start, busy_at_end, shutdown_errors, injected: None })
}

/// The frames that start in cycle `k` (`first_cycle_s` + k·period, one period long), as a Gantt
/// chart: one row per sending node of each bus, the feedback deadline and the next cycle marked.
pub fn cycle_gantt(out: &ModelledOutcome, k: u64, period_s: f64, deadline_fraction: f64) -> hil_report::plot::Gantt<'static> {
    const KINDS: [&str; 5] = ["SYNC", "TPDO1 (feedback)", "RPDO1 (force)", "TPDO2 (status)", "other (heartbeat, SDO, NMT, EMCY)"];
    let t_k = out.first_cycle_s + k as f64 * period_s;
    let boxes = out
        .frames
        .iter()
        .filter(|(_, d)| d.start_s >= t_k && d.start_s < t_k + period_s)
        .map(|(bus, d)| {
            let id = d.frame.id;
            let kind = match id & !0x7F {
                0x080 if id == 0x080 => 0,
                0x180 => 1,
                0x200 => 2,
                0x280 => 3,
                _ => 4,
            };
            let row = if d.node == 0 { format!("bus {bus} · controller") } else { format!("bus {bus} · node {}", id & 0x7F) };
            hil_report::plot::GanttBox { row, start_us: (d.start_s - t_k) * 1e6, end_us: (d.end_s - t_k) * 1e6, label: format!("{id:03X}"), kind }
        })
        .collect();
    hil_report::plot::Gantt {
        title: format!("cycle {k}: every frame from its start of frame to the end of its interframe space"),
        boxes,
        kinds: &KINDS,
        marks: vec![(deadline_fraction * period_s * 1e6, "feedback deadline".into()), (period_s * 1e6, "t_k+1".into())],
    }
}
