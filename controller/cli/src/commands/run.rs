//! `controller run`: the 1 kHz loop on a bus against six CiA 402 drives, emulated or real. Boots
//! them (one `BusSession`), runs the law with stall probes beside the loop, stops safely, and
//! prints the summary, the Table 3 analogue and the latency report's verdict.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use bridge::stall_probe::{self, CpuTimes, Preflight, ProbeRecord};
use bridge::telemetry::{self, ControllerSample, ReportBlob, TelemetryPublisher, TelemetryRelay};
use bridge::timing::{KeepAwake, RtSetup};
use bridge::transport::{CapturingTransport, Transport, TransportError};
use bridge::Rig;
use controller::bus_port::{CyclicEnd, RunOptions};
use controller::control_loop::LoopOutcome;
use controller::cycle::{ControlCycle, CycleRecord};
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use controller::session::BusSession;
use controller::summary::{BusLoopSummary, RealBusSummary, RunSummary, TelemetryCounts};
use controller::trajectory::PaperTrajectory;
use hil_report::report::LatencyReport;

use super::{check_record_memory, Failure, Outcome};

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    bus: bridge::cli::BusArgs,
    /// ftsm, ftsm-dc, asstc or pid.
    #[arg(long, default_value = "ftsm", value_parser = super::law)]
    law: LawKind,
    #[arg(long, default_value_t = 6.0, value_parser = bridge::cli::seconds_value)]
    duration: f64,
    /// Control rate (Hz).
    #[arg(long, default_value_t = 1000.0, value_parser = bridge::cli::rate_hz)]
    rate: f64,
    /// The emulator advances one period per SYNC; feedback is awaited (up to 1 s) instead of a deadline.
    #[arg(long)]
    lockstep: bool,
    #[arg(long)]
    rig: Option<PathBuf>,
    #[arg(long)]
    gains: Option<PathBuf>,
    #[command(flatten)]
    drives: bridge::cli::DriveArgs,
    /// Bus configuration file (TOML, like protocol/bus-default.toml): the drives, their PDO
    /// mappings to write at boot and their scaling; it names the nodes and the mapping, so
    /// --nodes and --mapping are refused beside it. Default: the emulator's six drives.
    #[arg(long, conflicts_with_all = ["nodes", "mapping"])]
    bus_config: Option<PathBuf>,
    #[command(flatten)]
    realtime: bridge::cli::RealTimeArgs,
    /// Consecutive cycles a drive's feedback may be missing before the safe stop.
    #[arg(long, default_value_t = 3)]
    max_missed: u32,
    /// Feedback deadline as a fraction of the period after t_k.
    #[arg(long, default_value_t = 0.8, value_parser = bridge::cli::fraction_below_one)]
    feedback_deadline: f64,
    /// Seconds to wait for the drives' boot-up or heartbeat.
    #[arg(long, default_value_t = 5.0, value_parser = bridge::cli::seconds_value)]
    boot_timeout: f64,
    #[command(flatten)]
    out: super::OutputArgs,
    /// Write the latency report (summary.json, latency.json, latency.hlog, report.md, plots) to this directory.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Write each cycle's instants (SYNC sent, feedback in, commands sent, the age told to the
    /// law) to this CSV file: with the drives' (`plant-emulator --timing`), `controller sim
    /// --replay-timing` runs the scenario offline with exactly these instants.
    #[arg(long, conflicts_with = "lockstep")]
    timing: Option<PathBuf>,
    /// Write every frame the controller sent and received (start-up, cycles, safe stop) to this
    /// pcap capture for Wireshark (SocketCAN link type, ns time stamps).
    #[arg(long)]
    bus_pcap: Option<PathBuf>,
    #[command(flatten)]
    telemetry: bridge::cli::TelemetryArgs,
    #[command(flatten)]
    faults: bridge::cli::FaultArgs,
    /// Fastest plausible leg speed (m/s): faster feedback is a fault.
    #[arg(long, default_value_t = 2.0, value_parser = bridge::cli::positive_number)]
    max_leg_speed: f64,
    /// Run no stall probe beside the loop (it attributes each overrun burst to the host or to us;
    /// a lockstep run, which has no period to overrun, runs none).
    #[arg(long)]
    no_probe: bool,
    /// The RPDO1s' mean time from queued to received by their drives, less the SYNC's (µs), added
    /// to the latch-to-actuation lag the controller measures; the delay-aware law is told the
    /// sum. 0 suits UDP and vcan; on a real CAN bus e.g. 6 RPDO1 of 4 bytes at 1 Mbit/s:
    /// 79 µs × 3.5 − 47 µs ≈ 230 µs.
    #[arg(long, default_value_t = 0.0, value_parser = super::latency_us)]
    command_transit_us: f64,
    /// Seconds of the host check before a real-time run: the stall probes alone measure the
    /// wake-up latency and say whether the host is fit for the period (0: no check; lockstep
    /// runs have none).
    #[arg(long, default_value_t = 1.0, value_parser = bridge::cli::seconds_or_zero)]
    preflight_s: f64,
}

/// The controller's default SCHED_FIFO priority (the emulator runs below it, the probes above).
const PRIORITY: i32 = 80;

/// The stall probes' and the host check's priority: one above the loop's.
fn probe_priority(realtime: &RtSetup) -> Option<i32> {
    realtime.fifo_priority.map(|p| (p + 1).min(99))
}

/// The run: inputs checked before anything moves, the host set up and checked, the drives booted,
/// the cyclic phase with its safe stop, then what it measured written out and printed.
pub fn main(a: Args) -> Outcome {
    let (plan, mut cycle) = prepare(&a)?;
    let live = start_live_view(&a, &plan.rig, &plan.bus_setup.bus)?;
    let mut transport = open_bus(&a)?;
    let bus_name = transport.name();
    let stop = bridge::signals::stop_flag();
    let mut host = set_up_host(&a, plan.period_ns);
    let mut capture = CapturingTransport::new(transport.as_mut(), plan.capture_frames);
    let boot_started = std::time::Instant::now();
    let (started, failure) = match BusSession::start(&mut capture, &plan.bus_setup, plan.rig.max_force_n, plan.period_s, &plan.opts) {
        Ok(session) => (Some(session), None),
        Err(e) => (None, Some(e.to_string())),
    };
    if let Some(why) = failure {
        // No session holds the capture any more: its frames can be written.
        drop(started);
        return Err(start_up_failed(&a, &capture, why));
    }
    let session = started.expect("a start-up that did not fail made a session");
    let boot_wall_s = boot_started.elapsed().as_secs_f64();
    eprintln!("controller: {} drives booted in {:.0} ms", plan.bus_setup.bus.nodes.len(), boot_wall_s * 1e3);
    let mut telemetry = TelemetryOut::start(&a, &plan.rig);
    let mut run = run_cyclic(&a, &plan, &mut cycle, session, &stop, &mut telemetry, &mut host)?;
    run.boot_wall_s = boot_wall_s;
    let counts = telemetry.relay.take().map(|r| {
        let dropped = r.dropped;
        let (published, failed) = r.finish();
        TelemetryCounts { service: telemetry::service_names(telemetry.prefix.as_deref().unwrap_or_default()).0, published, dropped, failed }
    });
    if let Some(view) = live {
        eprintln!("controller: {}", view.finish());
    }
    let summary = summarise(&a, &plan, &cycle, &run, bus_name, counts, host);
    write_records(&a, &cycle, &run.outcome, plan.period_ns)?;
    if let Some(c) = summary.real.as_ref().and_then(|r| r.slowest_cycle.as_ref()) {
        eprintln!("controller: {}", c.words());
    }
    let summary_json = serde_json::to_string(&summary).map_err(|e| e.to_string())?;
    let report = write_report(&a, &run.samples, &summary)?;
    write_bus_recordings(&a, &plan, &cycle, &run, &summary, report.as_ref())?;
    if let Some(publisher) = telemetry.report_publisher.as_mut() {
        // The verdict for monitors elsewhere (hil-bridge relay carries it to Zenoh).
        if let Err(e) = publish_report(publisher, &summary, report.as_ref().map(|r| r.markdown.as_str())) {
            eprintln!("controller: warning: the end-of-run report was not published: {e}");
        }
    }
    finish(&a, &summary, &summary_json, &run.shutdown_errors)
}

/// What the flags make of the run before anything moves.
struct Plan {
    rig: Rig,
    bus_setup: bridge::bus_file::BusSetup,
    period_s: f64,
    period_ns: u64,
    cycles: u64,
    /// Every cycle's sample is kept (for `--report` or `--mcap`).
    keep_samples: bool,
    /// Room for this many frames in the bus capture (0: no capture).
    capture_frames: usize,
    opts: RunOptions,
}

/// The inputs read and checked, every record's memory bounded: everything that can be wrong with
/// them is found before anything moves.
fn prepare(a: &Args) -> Result<(Plan, ControlCycle), Failure> {
    let rig = Rig::load_or_paper(a.rig.as_deref()).map_err(|e| e.to_string())?;
    let gains = Gains::load_or_paper(a.gains.as_deref()).map_err(|e| e.to_string())?;
    let period = 1.0 / a.rate;
    // The drives: a bus configuration file, or the emulator's drives on --nodes with --mapping.
    let bus_setup = match &a.bus_config {
        Some(path) => bridge::bus_file::BusSetup::load(path).map_err(|e| format!("--bus-config: {e}"))?,
        None => {
            let (bus, mapping) = a.drives.bus()?;
            bridge::bus_file::BusSetup::linear(bus, mapping, rig.rated_force_n, 100)
        }
    };
    let cycles = (a.duration / period).round() as u64;
    if let Some(flag) = a.out.recording_flag() {
        check_record_memory(flag, cycles, std::mem::size_of::<CycleRecord>())?;
    }
    let keep_samples = a.report.is_some() || a.out.mcap.is_some();
    if keep_samples {
        check_record_memory(if a.report.is_some() { "--report" } else { "--mcap" }, cycles, std::mem::size_of::<ControllerSample>())?;
    }
    // Room for every frame: a SYNC, three PDOs per drive and a heartbeat a cycle, and the
    // start-up's and safe stop's SDO and NMT traffic.
    let capture_frames = if a.bus_pcap.is_some() || a.out.mcap.is_some() { cycles as usize * (2 + 3 * bus_setup.bus.nodes.len()) + 20_000 } else { 0 };
    if capture_frames > 0 {
        check_record_memory(if a.bus_pcap.is_some() { "--bus-pcap" } else { "--mcap" }, capture_frames as u64, std::mem::size_of::<bridge::transport::CapturedFrame>())?;
    }
    if a.timing.is_some() {
        check_record_memory("--timing", cycles, std::mem::size_of::<bridge::loop_timing::ControllerCycleTiming>())?;
    }
    let mut cycle = ControlCycle::new(rig.clone(), Law::new(a.law, &gains, &rig), PaperTrajectory::new(None), period, a.out.after);
    if a.out.recording_flag().is_some() {
        cycle = cycle.with_trace(cycles as usize);
    }
    let opts = RunOptions {
        lockstep: a.lockstep,
        feedback_deadline_fraction: a.feedback_deadline,
        max_missed_cycles: a.max_missed,
        max_leg_speed_m_s: a.max_leg_speed,
        boot_timeout: std::time::Duration::from_secs_f64(a.boot_timeout),
        command_transit_s: a.command_transit_us * 1e-6,
        sync_counter_overflow: bus_setup.sync_counter_overflow,
        commands_act_at_sync: bus_setup.transmission.rpdo1 <= 240,
        ..RunOptions::default()
    };
    cycle.check_run(cycles).map_err(|e| e.to_string())?;
    let plan = Plan { rig, bus_setup, period_s: period, period_ns: (period * 1e9).round() as u64, cycles, keep_samples, capture_frames, opts };
    Ok((plan, cycle))
}

/// The bus the flags name, with the faults they inject.
fn open_bus(a: &Args) -> Result<Box<dyn Transport + Send>, Failure> {
    if let Some(why) = &a.bus.bus.auto {
        eprintln!("controller: {why}");
    }
    let mut transport = a.bus.bus.spec.open().map_err(|e| e.to_string())?;
    if let Some(f) = a.faults.faults.clone() {
        transport = Box::new(bridge::faults::FaultyTransport::new(transport, f));
    }
    Ok(transport)
}

/// What the host gave the run: the real-time set-up, the CPUs kept awake, the host check.
struct Host {
    realtime: RtSetup,
    keep_awake: Option<KeepAwake>,
    preflight: Option<Preflight>,
}

/// Real-time scheduling, the CPUs kept awake, then the host check (real time only), each
/// warning and going on where not permitted.
fn set_up_host(a: &Args, period_ns: u64) -> Host {
    let mut realtime = bridge::timing::setup(a.realtime.fifo_priority(if a.lockstep { 0 } else { PRIORITY }), a.realtime.cpu);
    for w in &realtime.warnings {
        eprintln!("controller: warning: {w}");
    }
    // From before the host check, so it measures the host as the run will find it.
    let (keep_awake, warnings) = bridge::timing::keep_awake_if(a.realtime.keep_awake, &mut realtime);
    for w in &warnings {
        eprintln!("controller: warning: {w}");
    }
    // The host's hour matters as much as ours: say before the run whether it is fit.
    let preflight = if a.lockstep || a.preflight_s == 0.0 {
        None
    } else {
        match stall_probe::preflight(a.preflight_s, period_ns, probe_priority(&realtime)) {
            Ok(p) => {
                eprintln!("controller: {}", p.verdict());
                Some(p)
            }
            Err(e) => {
                eprintln!("controller: warning: no host check: {e}");
                None
            }
        }
    };
    Host { realtime, keep_awake, preflight }
}

/// A failed start-up, with its frames written where `--bus-pcap` asks: a start-up that failed is
/// what a capture is asked for most.
fn start_up_failed<T: Transport>(a: &Args, capture: &CapturingTransport<T>, why: String) -> Failure {
    if let Some(p) = &a.bus_pcap {
        match write_bus_pcap(p, capture) {
            Ok(()) => eprintln!("controller: the start-up's frames: {}", p.display()),
            Err(w) => eprintln!("controller: warning: {w}"),
        }
    }
    Failure::Run(format!("start-up: {why}"))
}

/// `--live`: the viewers' server, up (and a viewer waited for) before the drives boot.
fn start_live_view(a: &Args, rig: &Rig, bus_config: &bridge::canopen::BusConfig) -> Result<Option<super::live_view::LiveView>, Failure> {
    let Some(addr) = a.out.live_addr()? else { return Ok(None) };
    let prefix = a.telemetry.prefix(&rig.name).ok_or_else(|| super::usage("--live", "serves the run's telemetry: not with --no-telemetry"))?;
    // The view listens to the bus too (as `hil-bridge dump`): the frames on /can, the boot and the
    // drives' state changes on /log, as they happen.
    let bus = hil_report::monitor::BusListen { spec: a.bus.bus.spec.to_string(), config: bus_config.clone() };
    let view = super::live_view::LiveView::start(&prefix, addr, a.out.live_wait.map(std::time::Duration::from_secs_f64), rig, bus)?;
    Ok(Some(view))
}

/// The run's telemetry out: each cycle's sample, and the end-of-run report.
struct TelemetryOut {
    prefix: Option<String>,
    relay: Option<TelemetryRelay<ControllerSample>>,
    report_publisher: Option<TelemetryPublisher<ReportBlob>>,
}

impl TelemetryOut {
    fn start(a: &Args, rig: &Rig) -> TelemetryOut {
        let prefix = a.telemetry.prefix(&rig.name);
        let relay = prefix.as_ref().and_then(|p| {
            TelemetryRelay::<ControllerSample>::start(&telemetry::service_names(p).0)
                .map_err(|e| eprintln!("controller: warning: no telemetry: {e}"))
                .ok()
        });
        // The report's publisher exists from the start, so subscribers (relay, monitors) are
        // connected to it when the report comes: a publisher made and gone between two of their
        // polls would take its sample with it.
        let report_publisher = prefix.as_ref().filter(|_| relay.is_some()).and_then(|p| {
            TelemetryPublisher::<ReportBlob>::create(&telemetry::report_service_name(p))
                .map_err(|e| eprintln!("controller: warning: the end-of-run report will not be published: {e}"))
                .ok()
        });
        TelemetryOut { prefix, relay, report_publisher }
    }
}

/// What the cyclic phase and its safe stop leave.
struct CyclicRun<'c, T: Transport> {
    outcome: LoopOutcome,
    end: CyclicEnd,
    wall_s: f64,
    /// The boot before it (wall time).
    boot_wall_s: f64,
    /// The bus, back from the safe stop.
    capture: &'c mut CapturingTransport<T>,
    shutdown_errors: Vec<TransportError>,
    /// Every cycle's sample when `Plan::keep_samples`.
    samples: Vec<ControllerSample>,
    probes: Vec<ProbeRecord>,
    steal_percent: Option<f64>,
}

/// The cyclic phase with stall probes beside the loop, then the safe stop.
fn run_cyclic<'c, T: Transport>(a: &Args, plan: &Plan, cycle: &mut ControlCycle, mut session: BusSession<&'c mut CapturingTransport<T>>, stop: &AtomicBool, telemetry: &mut TelemetryOut, host: &mut Host) -> Result<CyclicRun<'c, T>, Failure> {
    let cycles = plan.cycles;
    // Samples for the report, all allocated before the first cycle.
    let keep = plan.keep_samples;
    let mut samples: Vec<ControllerSample> = Vec::with_capacity(if keep { cycles as usize + 1 } else { 0 });
    // Stall probes: one per CPU, one priority above the loop, sharing nothing with it. Lockstep
    // has no period to overrun, so nothing to attribute: no probe takes the CPUs' time there.
    let probes = if a.no_probe || a.lockstep {
        Vec::new()
    } else {
        stall_probe::start_on_every_cpu(plan.period_ns, probe_priority(&host.realtime)).unwrap_or_else(|e| {
            eprintln!("controller: warning: no stall probes: {e}");
            Vec::new()
        })
    };
    let cpu_before = CpuTimes::read();
    let cyclic_start = std::time::Instant::now();
    let mut outcome = if a.timing.is_some() { LoopOutcome::new().recording_timing(cycles) } else { LoopOutcome::new() };
    let cyclic = session.cyclic(cycle, &plan.opts, cycles, stop, &mut outcome, &mut |s| {
        if let Some(r) = telemetry.relay.as_mut() {
            r.push(s);
        }
        if keep && s.flags & telemetry::flag::FINAL == 0 && samples.len() < samples.capacity() {
            samples.push(*s);
        }
    });
    let wall_s = cyclic_start.elapsed().as_secs_f64();
    if let Some(k) = host.keep_awake.take() {
        k.stop();
    }
    let (capture, shutdown_errors) = session.safe_stop();
    let end = cyclic.map_err(|e| e.to_string())?;
    let steal_percent = cpu_before.zip(CpuTimes::read()).and_then(|(a, b)| b.steal_percent_since(&a));
    let probes: Vec<ProbeRecord> = probes.into_iter().filter_map(|p| p.finish()).collect();
    for w in probes.iter().flat_map(|p| &p.warnings) {
        eprintln!("controller: warning: {w}");
    }
    Ok(CyclicRun { outcome, end, wall_s, boot_wall_s: 0.0, capture, shutdown_errors, samples, probes, steal_percent })
}

/// The run's summary: the loop, the bus, the probes' attribution of overruns and of an early stop.
fn summarise<T: Transport>(a: &Args, plan: &Plan, cycle: &ControlCycle, run: &CyclicRun<'_, T>, bus_name: String, telemetry: Option<TelemetryCounts>, host: Host) -> RunSummary {
    let (outcome, probes, period_ns) = (&run.outcome, &run.probes, plan.period_ns);
    let with_probes = outcome.first_scheduled_ns.filter(|_| !probes.is_empty());
    RunSummary {
        bus_loop: Some(BusLoopSummary::of(outcome, run.end.undecoded.total(), run.capture.fault_counters(), run.shutdown_errors.iter().map(|e| e.to_string()).collect())),
        real: Some(RealBusSummary {
            bus: bus_name,
            lockstep: a.lockstep,
            boot_wall_s: run.boot_wall_s,
            cyclic_wall_s: run.wall_s,
            overrun_cycles: outcome.overrun_cycles.clone(),
            overrun_ranges: outcome.overrun_ranges.clone(),
            missed_periods: outcome.missed_periods,
            overrun_bursts: with_probes.map(|t0| stall_probe::attribute(&outcome.overrun_ranges, t0, period_ns, probes)),
            probes: probes.iter().map(ProbeRecord::figures).collect(),
            steal_percent: run.steal_percent,
            stop_attribution: with_probes.and(outcome.stopped_at_ns).map(|at| stall_probe::attribute_stop(probes, at, period_ns)),
            // Real time only (a paced run): lockstep's stops have no host to attribute.
            stop_at_ns: outcome.first_scheduled_ns.and(outcome.stopped_at_ns),
            slowest_cycle: outcome.slowest_cycle.as_ref().map(controller::summary::SlowestCycle::of),
            bus_errors: outcome.counts.bus_errors,
            queue_full_waits: run.end.queue_full_waits,
            telemetry,
            realtime: host.realtime,
            preflight: host.preflight,
        }),
        ..RunSummary::new(a.law.name(), a.duration, a.rate, outcome.cycles_run, &cycle.metrics)
    }
}

/// The per-cycle records the flags ask for: plots, the trace, the loop's timing.
fn write_records(a: &Args, cycle: &ControlCycle, outcome: &LoopOutcome, period_ns: u64) -> Outcome {
    if let Some(dir) = &a.out.plot {
        controller::plots::write_run_plots(dir, &[(a.law, cycle.trace().to_vec())]).map_err(|e| format!("--plot {}: {e}", dir.display()))?;
    }
    if let Some(p) = &a.out.trace {
        controller::cycle::write_trace_csv(p, cycle.trace(), None).map_err(|e| format!("--trace {}: {e}", p.display()))?;
    }
    if let Some(p) = &a.timing {
        let record = outcome.timing_record(period_ns).ok_or_else(|| format!("--timing {}: no cycle ran", p.display()))?;
        std::fs::write(p, record.to_csv()).map_err(|e| format!("--timing {}: {e}", p.display()))?;
    }
    Ok(())
}

/// `--report DIR`: the latency report and the summary beside it.
fn write_report(a: &Args, samples: &[ControllerSample], summary: &RunSummary) -> Result<Option<LatencyReport>, Failure> {
    let Some(dir) = &a.report else { return Ok(None) };
    let mut builder = hil_report::report::ReportBuilder::new();
    for s in samples {
        builder.add(s);
    }
    let report = builder.finish(dir, &summary.findings()).map_err(|e| format!("--report {}: {e}", dir.display()))?;
    std::fs::write(dir.join("summary.json"), serde_json::to_string_pretty(summary).map_err(|e| e.to_string())?).map_err(|e| format!("--report {}: {e}", dir.display()))?;
    if !a.out.json {
        println!("{}", report.verdict);
        println!("report: {} (loop {})", dir.display(), hil_report::monitor::LoopVerdict::of(&report).words());
    }
    Ok(Some(report))
}

/// What the bus capture feeds: `--bus-pcap` and the `--mcap` recording.
fn write_bus_recordings<T: Transport>(a: &Args, plan: &Plan, cycle: &ControlCycle, run: &CyclicRun<'_, T>, summary: &RunSummary, report: Option<&LatencyReport>) -> Outcome {
    let capture = &*run.capture;
    if capture.overflowed > 0 {
        eprintln!("controller: warning: the bus capture kept {} frames; {} more did not fit the room reserved", capture.frames().len(), capture.overflowed);
    }
    if let Some(p) = &a.bus_pcap {
        write_bus_pcap(p, capture)?;
    }
    if let Some(p) = &a.out.mcap {
        let mut frames: Vec<(u64, bridge::frame::Frame)> = capture.frames().iter().map(|c| (c.t_ns, c.frame)).collect();
        frames.sort_by_key(|(t_ns, _)| *t_ns);
        let recording = controller::recording::RunRecording {
            cycle,
            samples: Some(&run.samples),
            t0_ns: run.outcome.first_scheduled_ns.unwrap_or(0),
            ground_truth: &[],
            frames: &frames,
            bus: &plan.bus_setup.bus,
            summary,
            latency: report,
        };
        let outputs = hil_report::recording::Outputs { mcap: Some(p), live: None };
        controller::recording::write_run(&outputs, &recording, None, |_| {}).map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// Prints the summary (JSON or the tables) and the safe stop's errors; an early stop fails the run.
fn finish(a: &Args, summary: &RunSummary, summary_json: &str, shutdown_errors: &[TransportError]) -> Outcome {
    if a.out.json {
        println!("{summary_json}");
    } else {
        print!("{}", controller::report::table3(std::slice::from_ref(summary)));
        print!("{}", controller::report::latency_table(std::slice::from_ref(summary)));
    }
    for e in shutdown_errors {
        eprintln!("controller: safe stop: {e}");
    }
    match summary.stop_reason() {
        Some(r) => {
            let by = summary.real.as_ref().and_then(|r| r.stop_attribution.as_ref()).map(|a| format!(" [{a}]")).unwrap_or_default();
            Err(Failure::Run(format!("run ended early in the safe state: {r}{by}")))
        }
        None => Ok(()),
    }
}
/// The captured frames as a pcap file, in time order, stamped in wall time.
fn write_bus_pcap<T: Transport>(path: &std::path::Path, capture: &CapturingTransport<T>) -> Result<(), String> {
    let mut frames: Vec<(u64, &bridge::frame::Frame)> = capture.frames().iter().map(|c| (capture.wall_ns(c.t_ns), &c.frame)).collect();
    frames.sort_by_key(|(t_ns, _)| *t_ns);
    std::fs::write(path, bridge::pcap::capture(frames)).map_err(|e| format!("--bus-pcap {}: {e}", path.display()))
}

/// Publishes the end-of-run report on `<prefix>/report` (iceoryx2), for the relay and monitors.
fn publish_report(publisher: &mut TelemetryPublisher<ReportBlob>, summary: &RunSummary, report_md: Option<&str>) -> Result<(), String> {
    use bridge::telemetry::wire;
    let summary = serde_json::to_value(summary).map_err(|e| e.to_string())?;
    let batch = wire::encode_report(&summary, report_md);
    let blob = match ReportBlob::new(&batch) {
        Some(b) => b,
        // Too long with report.md: the summary alone carries the verdict.
        None => ReportBlob::new(&wire::encode_report(&summary, None)).ok_or_else(|| format!("the summary is {} bytes, more than {}", batch.len(), telemetry::REPORT_CAPACITY))?,
    };
    publisher.publish(&blob);
    if publisher.failed > 0 {
        return Err("iceoryx2 could not loan or send the sample".into());
    }
    Ok(())
}
