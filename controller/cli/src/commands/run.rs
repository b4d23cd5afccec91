//! `controller run`: the 1 kHz loop on a bus against six CiA 402 drives, emulated or real. Boots
//! them (one `BusSession`), runs the law with stall probes beside the loop, stops safely, and
//! prints the summary, the Table 3 analogue and the latency report's verdict.

use std::path::PathBuf;

use bridge::stall_probe::{self, CpuTimes, ProbeRecord};
use bridge::telemetry::{self, ControllerSample, ReportBlob, TelemetryPublisher, TelemetryRelay};
use bridge::transport::{CapturingTransport, Transport};
use bridge::Rig;
use controller::bus_port::RunOptions;
use controller::control_loop::LoopOutcome;
use controller::cycle::{ControlCycle, CycleRecord};
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use controller::session::BusSession;
use controller::summary::{BusLoopSummary, RealBusSummary, RunSummary, TelemetryCounts};
use controller::trajectory::PaperTrajectory;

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
    /// Run no stall probe beside the loop (it attributes each overrun burst to the host or to us).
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

pub fn main(a: Args) -> Outcome {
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
    // Everything that can be wrong with the inputs is found before anything moves.
    cycle.check_run(cycles).map_err(|e| e.to_string())?;
    if let Some(why) = &a.bus.bus.auto {
        eprintln!("controller: {why}");
    }
    let mut transport = a.bus.bus.spec.open().map_err(|e| e.to_string())?;
    if let Some(f) = a.faults.faults.clone() {
        transport = Box::new(bridge::faults::FaultyTransport::new(transport, f));
    }
    let bus_name = transport.name();
    let stop = bridge::signals::stop_flag();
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
    let period_ns = (period * 1e9).round() as u64;
    let preflight = if a.lockstep || a.preflight_s == 0.0 {
        None
    } else {
        match stall_probe::preflight(a.preflight_s, period_ns, realtime.fifo_priority.map(|p| (p + 1).min(99))) {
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
    let mut capture = CapturingTransport::new(transport.as_mut(), capture_frames);
    let (started, failure) = match BusSession::start(&mut capture, &bus_setup, rig.max_force_n, period, &opts) {
        Ok(session) => (Some(session), None),
        Err(e) => (None, Some(format!("start-up: {e}"))),
    };
    if let Some(why) = failure {
        // A start-up that failed is what a capture is asked for most.
        drop(started);
        if let Some(p) = &a.bus_pcap {
            match write_bus_pcap(p, &capture) {
                Ok(()) => eprintln!("controller: the start-up's frames: {}", p.display()),
                Err(w) => eprintln!("controller: warning: {w}"),
            }
        }
        return Err(why.into());
    }
    let mut session = started.expect("a start-up that did not fail made a session");

    let prefix = a.telemetry.prefix(&rig.name);
    let mut relay = prefix.as_ref().and_then(|p| {
        TelemetryRelay::<ControllerSample>::start(&telemetry::service_names(p).0)
            .map_err(|e| eprintln!("controller: warning: no telemetry: {e}"))
            .ok()
    });
    // The report's publisher exists from the start, so subscribers (relay, monitors) are
    // connected to it when the report comes: a publisher made and gone between two of their
    // polls would take its sample with it.
    let mut report_publisher = prefix.as_ref().filter(|_| relay.is_some()).and_then(|p| {
        TelemetryPublisher::<ReportBlob>::create(&telemetry::report_service_name(p))
            .map_err(|e| eprintln!("controller: warning: the end-of-run report will not be published: {e}"))
            .ok()
    });
    // Samples for the report, all allocated before the first cycle.
    let keep = keep_samples;
    let mut samples: Vec<ControllerSample> = Vec::with_capacity(if keep { cycles as usize + 1 } else { 0 });
    // Stall probes: one per CPU, one priority above the loop, sharing nothing with it.
    let probes = if a.no_probe {
        Vec::new()
    } else {
        let priority = realtime.fifo_priority.map(|p| (p + 1).min(99));
        stall_probe::start_on_every_cpu(period_ns, priority).unwrap_or_else(|e| {
            eprintln!("controller: warning: no stall probes: {e}");
            Vec::new()
        })
    };
    let cpu_before = CpuTimes::read();
    let cyclic_start = std::time::Instant::now();
    let mut outcome = if a.timing.is_some() { LoopOutcome::new().recording_timing(cycles) } else { LoopOutcome::new() };
    let cyclic = session.cyclic(&mut cycle, &opts, cycles, &stop, &mut outcome, &mut |s| {
        if let Some(r) = relay.as_mut() {
            r.push(s);
        }
        if keep && s.flags & telemetry::flag::FINAL == 0 && samples.len() < samples.capacity() {
            samples.push(*s);
        }
    });
    let cyclic_wall_s = cyclic_start.elapsed().as_secs_f64();
    if let Some(k) = keep_awake {
        k.stop();
    }
    let (capture, shutdown_errors) = session.safe_stop();
    let transport = &*capture;
    let end = cyclic.map_err(|e| e.to_string())?;
    let steal_percent = cpu_before.zip(CpuTimes::read()).and_then(|(a, b)| b.steal_percent_since(&a));
    let probes: Vec<ProbeRecord> = probes.into_iter().filter_map(|p| p.finish()).collect();
    for w in probes.iter().flat_map(|p| &p.warnings) {
        eprintln!("controller: warning: {w}");
    }
    let with_probes = outcome.first_scheduled_ns.filter(|_| !probes.is_empty());
    let telemetry = relay.map(|r| {
        let dropped = r.dropped;
        let (published, failed) = r.finish();
        TelemetryCounts { service: telemetry::service_names(prefix.as_deref().unwrap_or_default()).0, published, dropped, failed }
    });
    let summary = RunSummary {
        bus_loop: Some(BusLoopSummary::of(&outcome, end.undecoded.total(), transport.fault_counters(), shutdown_errors.iter().map(|e| e.to_string()).collect())),
        real: Some(RealBusSummary {
            bus: bus_name,
            lockstep: a.lockstep,
            cyclic_wall_s,
            overrun_cycles: outcome.overrun_cycles.clone(),
            overrun_ranges: outcome.overrun_ranges.clone(),
            missed_periods: outcome.missed_periods,
            overrun_bursts: with_probes.map(|t0| stall_probe::attribute(&outcome.overrun_ranges, t0, period_ns, &probes)),
            probes: probes.iter().map(ProbeRecord::figures).collect(),
            steal_percent,
            stop_attribution: with_probes.and(outcome.stopped_at_ns).map(|at| stall_probe::attribute_stop(&probes, at, period_ns)),
            // Real time only (a paced run): lockstep's stops have no host to attribute.
            stop_at_ns: outcome.first_scheduled_ns.and(outcome.stopped_at_ns),
            slowest_cycle: outcome.slowest_cycle.as_ref().map(controller::summary::SlowestCycle::of),
            bus_errors: outcome.counts.bus_errors,
            queue_full_waits: end.queue_full_waits,
            telemetry,
            realtime,
            preflight,
        }),
        ..RunSummary::new(a.law.name(), a.duration, a.rate, outcome.cycles_run, &cycle.metrics)
    };
    if let Some(dir) = &a.out.plot {
        controller::plots::write_run_plots(dir, &[(a.law, cycle.trace().to_vec())]).map_err(|e| format!("--plot {}: {e}", dir.display()))?;
    }
    if let Some(p) = &a.out.trace {
        controller::cycle::write_trace_csv(p, cycle.trace()).map_err(|e| format!("--trace {}: {e}", p.display()))?;
    }
    if let Some(p) = &a.timing {
        let record = outcome.timing_record(period_ns).ok_or_else(|| format!("--timing {}: no cycle ran", p.display()))?;
        std::fs::write(p, record.to_csv()).map_err(|e| format!("--timing {}: {e}", p.display()))?;
    }
    if let Some(c) = summary.real.as_ref().and_then(|r| r.slowest_cycle.as_ref()) {
        eprintln!("controller: {}", c.words());
    }
    let summary_json = serde_json::to_string(&summary).map_err(|e| e.to_string())?;
    let report = match &a.report {
        Some(dir) => {
            let mut builder = hil_report::report::ReportBuilder::new();
            for s in &samples {
                builder.add(s);
            }
            let report = builder.finish(dir, &summary.findings()).map_err(|e| format!("--report {}: {e}", dir.display()))?;
            std::fs::write(dir.join("summary.json"), serde_json::to_string_pretty(&summary).map_err(|e| e.to_string())?).map_err(|e| format!("--report {}: {e}", dir.display()))?;
            if !a.out.json {
                println!("{}", report.verdict);
                println!("report: {} (loop {})", dir.display(), hil_report::monitor::LoopVerdict::of(&report).words());
            }
            Some(report)
        }
        None => None,
    };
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
            cycle: &cycle,
            samples: Some(&samples),
            t0_ns: outcome.first_scheduled_ns.unwrap_or(0),
            ground_truth: &[],
            frames: &frames,
            bus: &bus_setup.bus,
            summary: &summary,
            latency: report.as_ref(),
        };
        controller::recording::write_run(p, &recording).map_err(|e| format!("--mcap {e}"))?;
    }
    if let Some(publisher) = report_publisher.as_mut() {
        // The verdict for monitors elsewhere (hil-bridge relay carries it to Zenoh).
        if let Err(e) = publish_report(publisher, &summary, report.as_ref().map(|r| r.markdown.as_str())) {
            eprintln!("controller: warning: the end-of-run report was not published: {e}");
        }
    }
    if a.out.json {
        println!("{summary_json}");
    } else {
        print!("{}", controller::report::table3(std::slice::from_ref(&summary)));
        print!("{}", controller::report::latency_table(std::slice::from_ref(&summary)));
    }
    for e in &shutdown_errors {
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
