//! `hil-bridge monitor`: subscribes to the controller's and the emulator's telemetry, shows a live
//! status line, records every controller sample, counts what was lost, writes the latency report.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::recording::{Outputs, RecordingError, RecordingSetup, RunRecorder};
use crate::findings::RunFindings;
use crate::report::ReportBuilder;
use bridge::telemetry::{self, flag, ControllerSample, GapCounter, PlantSample, TelemetrySubscriber};
use bridge::timing::{histogram, record};

#[derive(Debug, Clone)]
pub struct MonitorOptions {
    pub prefix: String,
    pub duration: Option<Duration>,
    pub record: Option<PathBuf>,
    pub report: Option<PathBuf>,
    /// Stop when samples stop for this long after they started.
    pub idle_timeout: Duration,
    /// Print the live status line (to stderr) once a second.
    pub status: bool,
    /// Write an MCAP recording of the samples here (`recording`), the platform drawn with `rig`.
    pub mcap: Option<PathBuf>,
    /// Serve the same channels live on this address (`live`).
    pub live: Option<std::net::SocketAddr>,
    /// Before taking samples, wait up to this long for a viewer to subscribe to /controller.
    pub live_wait: Option<Duration>,
    /// Who the recording and the live server say wrote them.
    pub node: String,
    /// Also listen to this bus, passively (as `hil-bridge dump`): its frames on `/can`, what they
    /// change on `/log` (with `mcap` or `live`).
    pub bus: Option<BusListen>,
    pub rig: bridge::Rig,
}

/// A bus the monitor listens to, and the configuration its frames are decoded by.
#[derive(Debug, Clone)]
pub struct BusListen {
    pub spec: String,
    pub config: bridge::canopen::BusConfig,
}

/// What a report says of the 1 kHz loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopVerdict {
    Met,
    NotMet,
    /// A lockstep run: no deadlines to meet.
    NotJudged,
}

impl LoopVerdict {
    pub fn of(report: &crate::report::LatencyReport) -> LoopVerdict {
        match (report.paced, report.met) {
            (false, _) => LoopVerdict::NotJudged,
            (true, true) => LoopVerdict::Met,
            (true, false) => LoopVerdict::NotMet,
        }
    }

    pub fn words(self) -> &'static str {
        match self {
            LoopVerdict::Met => "met",
            LoopVerdict::NotMet => "not met",
            LoopVerdict::NotJudged => "not judged: lockstep",
        }
    }
}

#[derive(Debug, Clone, Default)]
pub struct MonitorOutcome {
    pub controller: GapCounter,
    pub plant: GapCounter,
    pub saw_final: bool,
    /// The final sample's stop cause (the controller's `StopCause` number; 0: the run completed).
    pub stop_cause: u32,
    /// The report's judgement of the loop (None: no report written).
    pub loop_verdict: Option<LoopVerdict>,
    pub cleaned_dead_nodes: usize,
    /// Remote only: what the relay said it lost before sending (it fell behind the publisher),
    /// and batches dropped as unreadable (a foreign layout version, say).
    pub relay_lost: u64,
    pub bad_batches: u64,
    /// Remote only: publish on the rig's host → received here (µs): p50, p99, max.
    pub latency_us: Option<(f64, f64, f64)>,
    /// Remote only: the controller's own end-of-run report, as it published it.
    pub controller_report: Option<serde_json::Value>,
}

fn progress_bar(done: f64, total: f64) -> String {
    let n = 20;
    let filled = ((done / total).clamp(0.0, 1.0) * n as f64).round() as usize;
    format!("[{}{}] {done:5.1}/{total:.0} s", "#".repeat(filled), ".".repeat(n - filled))
}

#[derive(Debug, thiserror::Error)]
pub enum MonitorError {
    #[error(transparent)]
    Telemetry(#[from] telemetry::TelemetryError),
    #[error("--record {}: {source}", .path.display())]
    Record { path: std::path::PathBuf, source: std::io::Error },
    #[error("--report: {0}")]
    Report(#[from] crate::report::ReportError),
    #[error("--mcap {0}")]
    Mcap(#[from] crate::mcap::McapError),
    #[error(transparent)]
    Recording(#[from] RecordingError),
    #[error("--bus: {0}")]
    Bus(#[from] bridge::transport::TransportError),
}

/// The monitor's MCAP recording: log times on the controller's clock (CLOCK_REALTIME: cycle k
/// at t0 + k·T, t0 from the first sample's publish stamp less its wake-up and cycle time).
struct MonitorRecording {
    rec: RunRecorder,
    t0_ns: Option<u64>,
    period_ns: u64,
    /// Plant samples that came before the controller's first (their SYNC's t_k unknown yet).
    pending_plant: Vec<PlantSample>,
    last_ns: u64,
}

/// Plant samples held at most before the controller's first sample.
const MAX_PENDING_PLANT: usize = 10_000;

impl MonitorRecording {
    fn controller(&mut self, s: &ControllerSample) {
        if self.t0_ns.is_none() {
            self.period_ns = if s.nominal_period_ns > 0 { s.nominal_period_ns } else { 1_000_000 };
            let published = if s.published_unix_ns > 0 { s.published_unix_ns } else { telemetry::unix_now_ns() };
            self.t0_ns = Some(published.saturating_sub(s.wakeup_ns + s.cycle_ns + s.cycle * self.period_ns));
            for p in std::mem::take(&mut self.pending_plant) {
                self.plant(&p);
            }
        }
        let at = self.t0_ns.unwrap_or(0) + s.cycle * self.period_ns;
        self.last_ns = self.last_ns.max(at);
        self.rec.controller(at, s, None);
    }

    fn plant(&mut self, p: &PlantSample) {
        match self.t0_ns {
            // SYNC n is cycle n − 1's.
            Some(t0) => self.rec.plant(t0 + p.sync.saturating_sub(1) * self.period_ns, p),
            None => {
                if self.pending_plant.len() < MAX_PENDING_PLANT {
                    self.pending_plant.push(*p);
                }
            }
        }
    }
}

/// One rig's side of the monitor: what it received, recorded and reports, whatever the source.
pub struct RigMonitor {
    pub prefix: String,
    record_path: Option<PathBuf>,
    recorder: Option<std::io::BufWriter<std::fs::File>>,
    report: Option<ReportBuilder>,
    pub out: MonitorOutcome,
    second: hdrhistogram::Histogram<u64>,
    second_count: u64,
    worst_error_m: f64,
    last_status_lost: u64,
    latency: hdrhistogram::Histogram<u64>,
    pub last_sample: Option<Instant>,
    pub final_at: Option<Instant>,
    recording: Option<MonitorRecording>,
}

impl RigMonitor {
    pub fn new(prefix: &str, record: Option<PathBuf>, with_report: bool) -> Result<RigMonitor, MonitorError> {
        let recorder = match &record {
            Some(p) => {
                let record_error = |source| MonitorError::Record { path: p.clone(), source };
                let mut w = std::io::BufWriter::new(std::fs::File::create(p).map_err(record_error)?);
                telemetry::write_record_header(&mut w).map_err(record_error)?;
                Some(w)
            }
            None => None,
        };
        Ok(RigMonitor {
            prefix: prefix.to_string(),
            record_path: record,
            recorder,
            report: with_report.then(ReportBuilder::new),
            out: MonitorOutcome::default(),
            second: histogram(),
            second_count: 0,
            worst_error_m: 0.0,
            last_status_lost: 0,
            latency: histogram(),
            last_sample: None,
            final_at: None,
            recording: None,
        })
    }

    /// Also put this rig's samples on the run's channels (`recording`): an MCAP file, a live
    /// server, or both (the platform drawn with `rig`). Nothing to put them on: unchanged.
    pub fn with_channels(mut self, outputs: &Outputs, rig: &bridge::Rig, node: &str, bus: &bridge::canopen::BusConfig) -> Result<RigMonitor, MonitorError> {
        if outputs.mcap.is_none() && outputs.live.is_none() {
            return Ok(self);
        }
        let setup = RecordingSetup { rig: rig.clone(), bus: bus.clone(), node: node.into(), timed: true };
        let rec = RunRecorder::create(outputs, setup)?;
        if let Some(live) = rec.live() {
            eprintln!("{}", live.announce());
        }
        self.recording = Some(MonitorRecording { rec, t0_ns: None, period_ns: 1_000_000, pending_plant: Vec::new(), last_ns: 0 });
        Ok(self)
    }

    /// One controller sample; `received_unix_ns`: when it arrived here, for a remote monitor's
    /// latency (None locally). Returns true for the run's final sample.
    pub fn controller(&mut self, s: &ControllerSample, received_unix_ns: Option<u64>) -> Result<bool, MonitorError> {
        self.last_sample = Some(Instant::now());
        if s.flags & flag::FINAL != 0 {
            self.out.saw_final = true;
            self.out.stop_cause = s.stop_cause;
            self.final_at.get_or_insert_with(Instant::now);
            return Ok(true);
        }
        self.out.controller.see(s.cycle);
        if let Some(w) = self.recorder.as_mut() {
            telemetry::write_record(w, s).map_err(|source| MonitorError::Record { path: self.record_path.clone().unwrap_or_default(), source })?;
        }
        if let Some(r) = self.report.as_mut() {
            r.add(s);
        }
        if let Some(r) = self.recording.as_mut() {
            r.controller(s);
        }
        if let Some(now) = received_unix_ns {
            if s.published_unix_ns > 0 {
                record(&mut self.latency, now.saturating_sub(s.published_unix_ns));
            }
        }
        record(&mut self.second, s.wakeup_ns);
        self.second_count += 1;
        self.worst_error_m = s.joint_error.iter().fold(self.worst_error_m, |m, e| m.max(e.abs()));
        Ok(false)
    }

    /// A frame heard on the bus at `unix_ns` (CLOCK_REALTIME, the samples' clock here).
    pub fn frame(&mut self, unix_ns: u64, frame: &bridge::frame::Frame) {
        if let Some(r) = self.recording.as_mut() {
            r.last_ns = r.last_ns.max(unix_ns);
            r.rec.frame(unix_ns, frame);
        }
    }

    pub fn plant(&mut self, p: &PlantSample) -> Result<(), MonitorError> {
        self.last_sample = Some(Instant::now());
        self.out.plant.see(p.sync);
        if let Some(r) = self.report.as_mut() {
            r.plant(p);
        }
        if let Some(r) = self.recording.as_mut() {
            r.plant(p);
        }
        Ok(())
    }

    /// The status line of the last second (and a fresh second).
    pub fn status_line(&mut self, elapsed_s: f64, duration: Option<Duration>) -> String {
        let (p99, max) = if self.second.is_empty() { (0.0, 0.0) } else { (self.second.value_at_quantile(0.99) as f64 / 1e3, self.second.max() as f64 / 1e3) };
        let bar = duration.map(|d| progress_bar(elapsed_s, d.as_secs_f64())).unwrap_or_else(|| format!("{elapsed_s:6.1} s"));
        let lost = self.out.controller.lost;
        let line = format!(
            "{bar}  {:4} Hz  wake-up p99 {p99:7.1} µs max {max:7.1} µs  worst |e| {:.2} mm  lost {lost}{}  plant {} ",
            self.second_count,
            self.worst_error_m * 1e3,
            if lost > self.last_status_lost { "!" } else { "" },
            self.out.plant.received
        );
        self.last_status_lost = lost;
        self.second.reset();
        self.second_count = 0;
        line
    }

    /// The live server of this rig's channels, if they are served.
    pub fn live(&self) -> Option<&crate::live::LiveServer> {
        self.recording.as_ref().and_then(|r| r.rec.live())
    }

    /// Flushes the record and writes the report: the outcome.
    pub fn finish(mut self, report_dir: Option<&Path>, source: &str) -> Result<MonitorOutcome, MonitorError> {
        if let Some(mut w) = self.recorder.take() {
            w.flush().map_err(|source| MonitorError::Record { path: self.record_path.clone().unwrap_or_default(), source })?;
        }
        if !self.latency.is_empty() {
            let us = |q: f64| self.latency.value_at_quantile(q) as f64 / 1e3;
            self.out.latency_us = Some((us(0.5), us(0.99), self.latency.max() as f64 / 1e3));
        }
        let mut latency = None;
        if let (Some(r), Some(dir)) = (self.report.take(), report_dir) {
            let report = r.finish(dir, &RunFindings::default())?;
            self.out.loop_verdict = Some(LoopVerdict::of(&report));
            // What the monitor itself saw (the report's own figures are in latency.json).
            let seen = serde_json::json!({
                "source": source,
                "telemetry": self.prefix,
                "controller_samples": self.out.controller.received,
                "controller_samples_lost": self.out.controller.lost,
                "plant_samples": self.out.plant.received,
                "plant_samples_lost": self.out.plant.lost,
                "run_finished": self.out.saw_final,
            });
            let write = |name: &str, text: String| {
                let path = dir.join(name);
                std::fs::write(&path, text).map_err(|source| MonitorError::Report(crate::report::ReportError::Io { path, source }))
            };
            write("monitor.json", serde_json::to_string_pretty(&seen).unwrap_or_default())?;
            if let Some(report) = &self.out.controller_report {
                write("controller_summary.json", serde_json::to_string_pretty(&report["summary"]).unwrap_or_default())?;
                if let Some(md) = report["report_md"].as_str() {
                    write("controller_report.md", md.to_string())?;
                }
            }
            latency = Some(report);
        }
        if let Some(mut r) = self.recording.take() {
            // No controller sample came: the plant's own clock places them.
            for p in std::mem::take(&mut r.pending_plant) {
                r.rec.plant((p.t_s.max(0.0) * 1e9) as u64, &p);
            }
            // The controller's own summary when its report came (a relay's); else what was seen.
            let summary = match &self.out.controller_report {
                Some(report) => report["summary"].clone(),
                None => {
                    let mut seen = serde_json::json!({ "source": source, "telemetry": self.prefix, "cycles": self.out.controller.received, "controller_samples_lost": self.out.controller.lost, "plant_samples": self.out.plant.received, "run_finished": self.out.saw_final });
                    if self.out.stop_cause != 0 {
                        seen["stop_reason"] = format!("the controller stopped the run (its stop cause {})", self.out.stop_cause).into();
                    }
                    seen
                }
            };
            let t0 = r.t0_ns.unwrap_or(0);
            r.rec.finish(t0, r.period_ns, r.last_ns, &summary, latency.as_ref())?;
        }
        Ok(self.out)
    }
}

fn unix_ns(t: std::time::SystemTime) -> u64 {
    t.duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// The frames the listened bus has queued, onto the rig's channels (no bus: nothing).
fn take_frames(bus: &mut Option<Box<dyn bridge::transport::Transport + Send>>, rig: &mut RigMonitor) -> Result<(), MonitorError> {
    if let Some(t) = bus.as_mut() {
        while let Some(rx) = t.recv(Duration::ZERO)? {
            rig.frame(unix_ns(rx.timestamp), &rx.frame);
        }
    }
    Ok(())
}

/// The local monitor: the rig's iceoryx2 services on this host.
pub fn run(opts: &MonitorOptions, stop: &AtomicBool) -> Result<MonitorOutcome, MonitorError> {
    run_with(opts, stop, || {})
}

/// `run`, telling `ready` once it listens (subscribed, its live server serving and the viewer
/// waited for): a run started after it loses no sample to it.
pub fn run_with(opts: &MonitorOptions, stop: &AtomicBool, ready: impl FnOnce()) -> Result<MonitorOutcome, MonitorError> {
    let (controller_name, plant_name) = telemetry::service_names(&opts.prefix);
    let controller = TelemetrySubscriber::<ControllerSample>::create(&controller_name)?;
    let plant = TelemetrySubscriber::<PlantSample>::create(&plant_name)?;
    let mut rig = RigMonitor::new(&opts.prefix, opts.record.clone(), opts.report.is_some())?;
    let bus_config = opts.bus.as_ref().map_or_else(bridge::canopen::BusConfig::default_six, |b| b.config.clone());
    rig = rig.with_channels(&Outputs { mcap: opts.mcap.as_deref(), live: opts.live }, &opts.rig, &opts.node, &bus_config)?;
    let mut bus = match &opts.bus {
        Some(b) if opts.mcap.is_some() || opts.live.is_some() => Some(bridge::transport::BusSpec::parse(&b.spec)?.open()?),
        _ => None,
    };
    rig.out.cleaned_dead_nodes = controller.cleaned_dead_nodes + plant.cleaned_dead_nodes;
    if let (Some(live), Some(wait)) = (rig.live(), opts.live_wait) {
        live.wait_for_subscriber("/controller", wait);
    }
    ready();
    let start = Instant::now();
    let mut next_status = start + Duration::from_secs(1);
    'outer: while !stop.load(Ordering::Relaxed) {
        while let Some(s) = controller.receive()? {
            if rig.controller(&s, None)? {
                break 'outer;
            }
        }
        while let Some(p) = plant.receive()? {
            rig.plant(&p)?;
        }
        take_frames(&mut bus, &mut rig)?;
        let now = Instant::now();
        if rig.last_sample.is_some_and(|t| now - t > opts.idle_timeout) {
            break;
        }
        if opts.duration.is_some_and(|d| now - start >= d) {
            break;
        }
        if now >= next_status {
            let line = rig.status_line((now - start).as_secs_f64(), opts.duration);
            if opts.status {
                eprint!("\r{line}");
                let _ = std::io::stderr().flush();
            }
            next_status += Duration::from_secs(1);
        }
        // The subscribers buffer 4 s of samples; polling every millisecond keeps them near empty.
        std::thread::sleep(Duration::from_millis(1));
    }
    // The emulator's last samples may still be on their way when the controller's run ends.
    let settle = Instant::now() + Duration::from_millis(100);
    while Instant::now() < settle {
        while let Some(p) = plant.receive()? {
            rig.plant(&p)?;
        }
        take_frames(&mut bus, &mut rig)?;
        std::thread::sleep(Duration::from_millis(5));
    }
    if opts.status {
        eprintln!();
    }
    rig.finish(opts.report.as_deref(), "hil-bridge monitor")
}
