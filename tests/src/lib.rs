//! Helpers for the integration tests: an emulator on a thread, the controller's bus run in-process.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::thread::JoinHandle;

use bridge::canopen::{BusConfig, NodeId, PdoMapping};
use bridge::transport::{BusSpec, Transport};
use bridge::Rig;
use controller::cycle::ControlCycle;
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use controller::bus_port::{self, RunOptions};
use controller::control_loop::LoopOutcome;
use controller::session::BusSession;
use controller::trajectory::PaperTrajectory;
use nalgebra::Vector6;
use plant_emulator::emulator::{Emulator, EmulatorConfig, EmulatorError, EmulatorReport};

pub mod viewer;

/// A UDP multicast bus private to one test (group from `salt`, port from it and the process id,
/// below the ports the kernel lends to other sockets). All the tests run in one process (one
/// test binary), so no port is handed out twice in it: a port another call had moves on to the
/// next free one, whatever the salts.
pub fn private_udp_bus(salt: u16) -> String {
    static HANDED_OUT: std::sync::Mutex<std::collections::BTreeSet<u16>> = std::sync::Mutex::new(std::collections::BTreeSet::new());
    let mut handed_out = HANDED_OUT.lock().unwrap_or_else(|e| e.into_inner());
    let mut seed = std::process::id().wrapping_mul(7).wrapping_add(u32::from(salt) * 131);
    let port = loop {
        let port = bridge::transport::private_port(seed);
        if handed_out.insert(port) {
            break port;
        }
        seed = seed.wrapping_add(1);
    };
    format!("udp:239.74.163.{}:{port}", 100 + salt % 100)
}

/// The two cores of the one test binary: a real-time test holds them alone, every other test
/// shares them with the rest.
static CORES: std::sync::RwLock<()> = std::sync::RwLock::new(());

/// Held by each test that runs the bus in real time (its reactions measured in periods, its
/// lockstep feedback awaited within 20 ms): it runs alone, no other test of the binary beside
/// it, as it did in a test binary of its own (the binaries ran one after another).
pub fn one_real_time_test_at_a_time() -> std::sync::RwLockWriteGuard<'static, ()> {
    CORES.write().unwrap_or_else(|e| e.into_inner())
}

/// Held by every other test of the binary: they run side by side, but not beside a real-time one.
pub fn beside_other_tests() -> std::sync::RwLockReadGuard<'static, ()> {
    CORES.read().unwrap_or_else(|e| e.into_inner())
}

/// A name no other call in this process gets (for telemetry services and files of tests that
/// run at once in the one test binary): `what-PID-N`.
pub fn unique_name(what: &str) -> String {
    static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    format!("{what}-{}-{}", std::process::id(), NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed))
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
        power_up_mapping: None,
        quirks: Default::default(),
        serials: Vec::new(),
        unconfigured: false,
        latch_at: Default::default(),
        lss_answer_seed: 0,
        actuator: None,
    }
}

/// Starts an emulator on `bus` in a thread; set the flag to stop it (it also stops on NMT stop).
pub fn spawn_emulator(bus: &str, cfg: EmulatorConfig) -> (JoinHandle<Result<EmulatorReport, EmulatorError>>, Arc<AtomicBool>) {
    let mut t = BusSpec::parse(bus).unwrap().open().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let handle = std::thread::spawn(move || {
        Emulator::new(cfg).run(t.as_mut(), &flag)
    });
    (handle, stop)
}

/// The controller's bus run, in-process: start-up, `cycles` cycles at 1 kHz, safe stop.
pub fn run_controller(transport: &mut dyn Transport, kind: LawKind, cycles: u64, lockstep: bool, stop: &AtomicBool) -> Result<(ControlCycle, LoopOutcome), String> {
    let prefix = format!("hexapod/{}", unique_name(&format!("test-{}", kind.name())));
    run_controller_with(transport, kind, cycles, &RunOptions { lockstep, ..RunOptions::default() }, stop, &prefix, |f| f())
}

/// As `run_controller`, with `around` wrapped about the cyclic phase alone (to measure it).
pub fn run_controller_with(
    transport: &mut dyn Transport,
    kind: LawKind,
    cycles: u64,
    opts: &RunOptions,
    stop: &AtomicBool,
    telemetry_prefix: &str,
    around: impl FnOnce(&mut dyn FnMut()),
) -> Result<(ControlCycle, LoopOutcome), String> {
    let rig = Rig::paper();
    let mapping = PdoMapping::default();
    let bus = BusConfig::default_six();
    let mut cycle = ControlCycle::new(rig.clone(), Law::new(kind, &Gains::paper(), &rig), PaperTrajectory::new(None), 1e-3, 1.0).with_trace(cycles as usize);
    let setup = bridge::bus_file::BusSetup::linear(bus, mapping, rig.rated_force_n, 100);
    // Telemetry as the controller binary publishes it (a private service per test process).
    let name = bridge::telemetry::service_names(telemetry_prefix).0;
    let mut relay = bridge::telemetry::TelemetryRelay::<bridge::telemetry::ControllerSample>::start(&name).map_err(|e| e.to_string())?;
    let mut session = BusSession::start(transport, &setup, rig.max_force_n, cycle.period_s, opts).map_err(|e| e.to_string())?;
    // Paced runs record their timing, as `controller run --timing` does.
    let mut outcome = if opts.lockstep { LoopOutcome::new() } else { LoopOutcome::new().recording_timing(cycles) };
    let mut result = Ok(bus_port::CyclicEnd::default());
    around(&mut || result = session.cyclic(&mut cycle, opts, cycles, stop, &mut outcome, &mut |s| relay.push(s)));
    result.map_err(|e| e.to_string())?;
    session.safe_stop();
    let dropped = relay.dropped;
    let (_, failed) = relay.finish();
    if dropped + failed > 0 {
        return Err(format!("telemetry: {dropped} samples dropped, {failed} not sent"));
    }
    Ok((cycle, outcome))
}

/// The controller's run with explicit period, cycles and options; `safe_stop` false abandons the
/// session, leaving the drives as a killed controller would. Returns when the cyclic phase ended
/// (the bus's clock, ns).
pub fn run_controller_opts(
    transport: &mut dyn Transport,
    kind: LawKind,
    period_s: f64,
    cycles: u64,
    opts: &RunOptions,
    stop: &AtomicBool,
    safe_stop: bool,
) -> Result<(ControlCycle, LoopOutcome, u64), String> {
    let rig = Rig::paper();
    let mapping = PdoMapping::default();
    let bus = BusConfig::default_six();
    let mut cycle = ControlCycle::new(rig.clone(), Law::new(kind, &Gains::paper(), &rig), PaperTrajectory::new(None), period_s, 1.0);
    let setup = bridge::bus_file::BusSetup::linear(bus, mapping, rig.rated_force_n, 100);
    let mut session = BusSession::start(transport, &setup, rig.max_force_n, period_s, opts).map_err(|e| e.to_string())?;
    let mut outcome = LoopOutcome::new();
    session.cyclic(&mut cycle, opts, cycles, stop, &mut outcome, &mut |_| {}).map_err(|e| e.to_string())?;
    let ended = session.transport().now_ns();
    if safe_stop {
        session.safe_stop();
    } else {
        session.abandon();
    }
    Ok((cycle, outcome, ended))
}

/// The longest a SYNC or RPDO1 waited in the emulator's socket between the kernel's receive
/// stamp and its handling (s): the emulator's thread held by the host with frames queued, which
/// its `max_held` (lateness past a timeout) does not see.
pub fn emulator_queue_wait_s(report: &plant_emulator::emulator::EmulatorReport) -> f64 {
    let lag = &report.stamp_lag;
    lag.sync.max.unwrap_or(0.0).max(lag.rpdo.max.unwrap_or(0.0)) * 1e-6
}

/// Records a retried test attempt where the test run shows it: `scripts/test.sh` prints this
/// file after `cargo test` (passing tests' own output is captured by the harness).
pub fn log_retry(test: &str, attempt: usize, evidence: &str) {
    log_line(&format!("{test}: attempt {attempt} retried: {evidence}\n"));
}

/// A real-time test whose every attempt the host disturbed (each on evidence measured apart from
/// what it asserts): it can say nothing either way, and says so loudly — on stderr and in the
/// retry log, where `scripts/test.sh` counts such tests by name. Its behaviour is judged on the
/// modelled bus in virtual time, where no host stall decides an outcome.
pub fn not_judged(test: &str, attempts: usize) {
    log_line(&format!("NOT JUDGED: {test}: all {attempts} attempts were disturbed by the host's scheduling (evidence above)\n"));
}

fn log_line(line: &str) {
    use std::io::Write;
    eprint!("{line}");
    let path = std::env::var("HIL_RETRY_LOG").map(std::path::PathBuf::from).unwrap_or_else(|_| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/test-retries.log"));
    if let Ok(mut f) = std::fs::OpenOptions::new().create(true).append(true).open(path) {
        let _ = f.write_all(line.as_bytes());
    }
}

/// An emulator on a thread over a fault-injecting transport; returns its report and what it injected.
pub fn spawn_faulty_emulator(
    bus: &str,
    cfg: EmulatorConfig,
    faults: &str,
) -> (JoinHandle<Result<(EmulatorReport, [u64; 16]), EmulatorError>>, Arc<AtomicBool>) {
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
