//! Helpers for the integration tests: an emulator on a thread, the controller's bus run in-process.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::thread::JoinHandle;

use bridge::canopen::{BusConfig, NodeId, PdoMapping};
use bridge::scaling::PdoScaling;
use bridge::transport::{BusSpec, Transport};
use bridge::Rig;
use controller::cycle::ControlCycle;
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use controller::run::{self, RunOptions, RunOutcome};
use controller::trajectory::PaperTrajectory;
use nalgebra::Vector6;
use plant_emulator::emulator::{Emulator, EmulatorConfig, EmulatorReport};

/// A UDP multicast bus private to one test (group and port from the test's name and process id).
pub fn private_udp_bus(salt: u16) -> String {
    let port = 30000 + ((std::process::id() as u16).wrapping_mul(7).wrapping_add(salt.wrapping_mul(131))) % 30000;
    format!("udp:239.74.163.{}:{port}", 100 + salt % 100)
}

pub fn paper_start_pose() -> Vector6<f64> {
    PaperTrajectory::new(None).pose(0.0).pose
}

pub fn emulator_config(nodes: &[u8], lockstep: bool) -> EmulatorConfig {
    let mapping = PdoMapping::default();
    EmulatorConfig {
        rig: Rig::paper(),
        bus: BusConfig::new(nodes.iter().map(|n| NodeId::new(*n).unwrap()).collect(), &mapping).unwrap(),
        mapping,
        lockstep,
        initial_pose: paper_start_pose(),
        heartbeat_ms: 50,
        integrator_step_s: plant_emulator::dynamics::DEFAULT_STEP_S,
        exit_on_nmt_stop: true,
        watchdog_periods: 3,
    }
}

/// Starts an emulator on `bus` in a thread; set the flag to stop it (it also stops on NMT stop).
pub fn spawn_emulator(bus: &str, cfg: EmulatorConfig) -> (JoinHandle<Result<EmulatorReport, String>>, Arc<AtomicBool>) {
    let mut t = BusSpec::parse(bus).unwrap().open().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let handle = std::thread::spawn(move || {
        Emulator::new(cfg).run(t.as_mut(), &flag)
    });
    (handle, stop)
}

/// The controller's bus run, in-process: start-up, `cycles` cycles, safe stop.
pub fn run_controller(transport: &mut dyn Transport, kind: LawKind, cycles: u64, lockstep: bool, stop: &AtomicBool) -> Result<(ControlCycle, RunOutcome), String> {
    let prefix = format!("hexapod/test-{}-{}", std::process::id(), kind.name());
    run_controller_with(transport, kind, cycles, lockstep, stop, &prefix, |f| f())
}

/// As `run_controller`, with `around` wrapped about the cyclic phase alone (to measure it).
pub fn run_controller_with(
    transport: &mut dyn Transport,
    kind: LawKind,
    cycles: u64,
    lockstep: bool,
    stop: &AtomicBool,
    telemetry_prefix: &str,
    around: impl FnOnce(&mut dyn FnMut()),
) -> Result<(ControlCycle, RunOutcome), String> {
    let rig = Rig::paper();
    let mapping = PdoMapping::default();
    let bus = BusConfig::default_six();
    let mut cycle = ControlCycle::new(rig.clone(), Law::new(kind, &Gains::paper()), PaperTrajectory::new(None), 1e-3, 1.0).with_trace(cycles as usize);
    let opts = RunOptions { cycles, lockstep, ..RunOptions::default() };
    run::start_up(transport, &bus, &mapping, rig.rated_force_n, &opts)?;
    let initial = run::initial_measurement(&cycle);
    let scaling = PdoScaling::for_rig(&rig);
    let mut outcome = RunOutcome::new();
    // Telemetry as the controller binary publishes it (a private service per test process).
    let name = bridge::telemetry::service_names(telemetry_prefix).0;
    let mut relay = bridge::telemetry::TelemetryRelay::<bridge::telemetry::ControllerSample>::start(&name)?;
    around(&mut || run::cyclic(transport, &bus, &scaling, &mut cycle, initial, &opts, stop, &mut outcome, &mut |s| relay.push(s)));
    let dropped = relay.dropped;
    let (_, failed) = relay.finish();
    if dropped + failed > 0 {
        return Err(format!("telemetry: {dropped} samples dropped, {failed} not sent"));
    }
    run::shut_down(transport, &bus);
    Ok((cycle, outcome))
}

/// The controller's run with explicit options; `shut_down` false leaves the drives as a killed
/// controller would. Returns the instant the cyclic phase ended.
pub fn run_controller_opts(transport: &mut dyn Transport, kind: LawKind, opts: &RunOptions, stop: &AtomicBool, shut_down: bool) -> Result<(ControlCycle, RunOutcome, std::time::Instant), String> {
    let rig = Rig::paper();
    let mapping = PdoMapping::default();
    let bus = BusConfig::default_six();
    let mut cycle = ControlCycle::new(rig.clone(), Law::new(kind, &Gains::paper()), PaperTrajectory::new(None), opts.period_s, 1.0);
    run::start_up(transport, &bus, &mapping, rig.rated_force_n, opts)?;
    let initial = run::initial_measurement(&cycle);
    let mut outcome = RunOutcome::new();
    run::cyclic(transport, &bus, &PdoScaling::for_rig(&rig), &mut cycle, initial, opts, stop, &mut outcome, &mut |_| {});
    let ended = std::time::Instant::now();
    if shut_down {
        run::shut_down(transport, &bus);
    }
    Ok((cycle, outcome, ended))
}

/// An emulator on a thread over a fault-injecting transport; returns its report and what it injected.
pub fn spawn_faulty_emulator(
    bus: &str,
    cfg: EmulatorConfig,
    faults: &str,
) -> (JoinHandle<Result<(EmulatorReport, [u64; 16]), String>>, Arc<AtomicBool>) {
    let inner = BusSpec::parse(bus).unwrap().open().unwrap();
    let mut t = bridge::faults::FaultyTransport::new(inner, bridge::faults::FaultSpec::parse(faults).unwrap());
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let handle = std::thread::spawn(move || {
        let report = Emulator::new(cfg).run(&mut t, &flag)?;
        Ok((report, t.dropped_by_function))
    });
    (handle, stop)
}
