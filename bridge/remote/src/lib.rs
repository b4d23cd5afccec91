//! Telemetry beyond one host, over Zenoh: `hil-bridge relay` on the rig's host republishes the
//! iceoryx2 services as batches (`wire`) on `<prefix>/controller`, `<prefix>/plant` and
//! `<prefix>/report`; `hil-bridge monitor --zenoh-connect` does what the local monitor does from
//! them, for one rig or several (`hexapod/*`).
//!
//! The relay is a subscriber like the local monitor: it never slows the controller (iceoryx2's
//! safe overflow: a relay that falls 4 s behind loses its oldest samples, counts them from the
//! cycle gaps and says so in every batch). Its Zenoh publishers are reliable and block when the
//! network is congested, so what it sent is what a connected monitor gets.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use zenoh::Wait;

use hil_report::monitor::{MonitorOutcome, RigMonitor};
use bridge::telemetry::wire;
use bridge::telemetry::{ControllerSample, GapCounter, PlantSample, ReportBlob, TelemetrySubscriber};

/// Where a Zenoh session listens and what it connects to (`tcp/0.0.0.0:7447`, `tcp/HOST:7447`).
#[derive(Debug, Clone, Default)]
pub struct Endpoints {
    pub listen: Vec<String>,
    pub connect: Vec<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum RemoteError {
    #[error("--telemetry {expr:?}: not a Zenoh key expression ({reason})")]
    KeyExpr { expr: String, reason: String },
    #[error("zenoh endpoint {endpoint:?}: {reason}")]
    Endpoint { endpoint: String, reason: String },
    #[error("zenoh session (listen {listen:?}, connect {connect:?}): {reason}")]
    Session { listen: Vec<String>, connect: Vec<String>, reason: String },
    #[error("zenoh {what} on {key:?}: {reason}")]
    Declare { what: &'static str, key: String, reason: String },
    #[error("zenoh put on {key:?}: {reason}")]
    Put { key: String, reason: String },
    #[error(transparent)]
    Telemetry(#[from] bridge::telemetry::TelemetryError),
}

/// A key expression the user gave, checked (`hexapod/paper`, `hexapod/*`).
pub fn key_expr(expr: &str) -> Result<zenoh::key_expr::KeyExpr<'static>, RemoteError> {
    zenoh::key_expr::KeyExpr::try_from(expr.to_string()).map_err(|e| RemoteError::KeyExpr { expr: expr.to_string(), reason: e.to_string() })
}

/// A peer session with exactly these endpoints (no multicast scouting: a rig's telemetry goes
/// where it is pointed). Connecting fails within `connect_timeout` if no endpoint answers.
pub fn open_session(endpoints: &Endpoints, connect_timeout: Duration) -> Result<zenoh::Session, RemoteError> {
    for e in endpoints.listen.iter().chain(&endpoints.connect) {
        e.parse::<zenoh::config::EndPoint>().map_err(|err| RemoteError::Endpoint { endpoint: e.clone(), reason: err.to_string() })?;
    }
    let session_error = |reason: String| RemoteError::Session { listen: endpoints.listen.clone(), connect: endpoints.connect.clone(), reason };
    let mut config = zenoh::Config::default();
    let set = |config: &mut zenoh::Config, key: &str, value: String| config.insert_json5(key, &value).map_err(|e| session_error(format!("config {key}: {e}")));
    set(&mut config, "mode", "\"peer\"".into())?;
    set(&mut config, "scouting/multicast/enabled", "false".into())?;
    set(&mut config, "listen/endpoints", serde_json::to_string(&endpoints.listen).unwrap())?;
    set(&mut config, "connect/endpoints", serde_json::to_string(&endpoints.connect).unwrap())?;
    if !endpoints.connect.is_empty() {
        // The first connection must succeed (an unreachable endpoint is an error, not a wait);
        // once up, a lost link is retried (a restarted relay is found again).
        let ms = connect_timeout.as_millis();
        set(&mut config, "connect/timeout_ms", format!("{{ router: {ms}, peer: {ms}, client: {ms} }}"))?;
        set(&mut config, "connect/exit_on_failure", "{ router: true, peer: true, client: true }".into())?;
        set(&mut config, "connect/retry", "{ period_init_ms: 200, period_max_ms: 1000, period_increase_factor: 2.0 }".into())?;
    }
    zenoh::open(config).wait().map_err(|e| session_error(e.to_string()))
}

#[derive(Debug, Clone)]
pub struct RelayOptions {
    /// The rig's telemetry prefix: the iceoryx2 services' and the Zenoh keys' (`hexapod/paper`).
    pub prefix: String,
    pub endpoints: Endpoints,
    /// Samples per batch at most, and the longest a sample waits for its batch.
    pub batch: usize,
    pub flush_after: Duration,
    pub duration: Option<Duration>,
}

/// One stream's counts at the relay.
#[derive(Debug, Clone, Copy, Default)]
pub struct Relayed {
    pub samples: u64,
    pub batches: u64,
    /// What the relay itself lost (iceoryx2 overwrote it before the relay read it).
    pub gaps: GapCounter,
}

#[derive(Debug, Clone, Copy, Default)]
pub struct RelayOutcome {
    pub controller: Relayed,
    pub plant: Relayed,
    pub reports: u64,
}

struct Stream<T: wire::WireSample> {
    key: String,
    publisher: zenoh::pubsub::Publisher<'static>,
    pending: Vec<T>,
    first_at: Option<Instant>,
    relayed: Relayed,
    buffer: Vec<u8>,
}

impl<T: wire::WireSample> Stream<T> {
    fn new(session: &zenoh::Session, key: String, batch: usize) -> Result<Stream<T>, RemoteError> {
        let publisher = session
            .declare_publisher(key.clone())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .map_err(|e| RemoteError::Declare { what: "publisher", key: key.clone(), reason: e.to_string() })?;
        Ok(Stream { key, publisher, pending: Vec::with_capacity(batch), first_at: None, relayed: Relayed::default(), buffer: Vec::new() })
    }

    fn push(&mut self, s: T, index: u64, batch: usize) -> Result<(), RemoteError> {
        self.relayed.gaps.see(index);
        self.first_at.get_or_insert_with(Instant::now);
        self.pending.push(s);
        if self.pending.len() >= batch {
            self.flush()?;
        }
        Ok(())
    }

    fn flush_if_old(&mut self, after: Duration) -> Result<(), RemoteError> {
        if self.first_at.is_some_and(|t| t.elapsed() >= after) {
            self.flush()?;
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<(), RemoteError> {
        if self.pending.is_empty() {
            return Ok(());
        }
        wire::encode_batch(&self.pending, self.relayed.gaps.lost, &mut self.buffer);
        // The encoded batch goes to Zenoh whole; the next one starts a fresh buffer.
        self.publisher.put(std::mem::take(&mut self.buffer)).wait().map_err(|e| RemoteError::Put { key: self.key.clone(), reason: e.to_string() })?;
        self.relayed.samples += self.pending.len() as u64;
        self.relayed.batches += 1;
        self.pending.clear();
        self.first_at = None;
        Ok(())
    }
}

/// Runs the relay until `stop`, the duration, or an error.
pub fn run_relay(opts: &RelayOptions, stop: &AtomicBool) -> Result<RelayOutcome, RemoteError> {
    key_expr(&opts.prefix)?;
    let (controller_name, plant_name) = bridge::telemetry::service_names(&opts.prefix);
    let controller = TelemetrySubscriber::<ControllerSample>::create(&controller_name)?;
    let plant = TelemetrySubscriber::<PlantSample>::create(&plant_name)?;
    let report = TelemetrySubscriber::<ReportBlob>::create(&bridge::telemetry::report_service_name(&opts.prefix))?;
    let session = open_session(&opts.endpoints, Duration::from_secs(5))?;
    let batch = opts.batch.max(1);
    let mut c = Stream::<ControllerSample>::new(&session, format!("{}/controller", opts.prefix), batch)?;
    let mut p = Stream::<PlantSample>::new(&session, format!("{}/plant", opts.prefix), batch)?;
    let report_key = format!("{}/report", opts.prefix);
    let report_publisher = session
        .declare_publisher(report_key.clone())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(|e| RemoteError::Declare { what: "publisher", key: report_key.clone(), reason: e.to_string() })?;
    let mut reports = 0;
    let start = Instant::now();
    while !stop.load(Ordering::Relaxed) && !opts.duration.is_some_and(|d| start.elapsed() >= d) {
        let mut got = false;
        while let Some(s) = controller.receive()? {
            got = true;
            let is_final = s.flags & bridge::telemetry::flag::FINAL != 0;
            c.push(s, s.cycle, batch)?;
            if is_final {
                // The verdict goes out at once, not after the flush delay.
                c.flush()?;
            }
        }
        while let Some(s) = plant.receive()? {
            got = true;
            p.push(s, s.sync, batch)?;
        }
        if let Some(bytes) = report.receive_with(|b| b.batch().to_vec())? {
            got = true;
            c.flush()?;
            report_publisher.put(bytes).wait().map_err(|e| RemoteError::Put { key: report_key.clone(), reason: e.to_string() })?;
            reports += 1;
        }
        c.flush_if_old(opts.flush_after)?;
        p.flush_if_old(opts.flush_after)?;
        if !got {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    c.flush()?;
    p.flush()?;
    let _ = session.close().wait();
    Ok(RelayOutcome { controller: c.relayed, plant: p.relayed, reports })
}

/// Why the remote monitor stopped: the Zenoh side, or what any monitor can meet (a record or
/// report it cannot write).
#[derive(Debug, thiserror::Error)]
pub enum RemoteMonitorError {
    #[error(transparent)]
    Remote(#[from] RemoteError),
    #[error(transparent)]
    Monitor(#[from] hil_report::monitor::MonitorError),
}

#[derive(Debug, Clone)]
pub struct RemoteMonitorOptions {
    /// A rig's prefix or a pattern of several (`hexapod/*`).
    pub pattern: String,
    pub endpoints: Endpoints,
    pub duration: Option<Duration>,
    /// With one rig, these paths; with a pattern, `<path>.<rig>` (the rig's prefix with `/` → `_`).
    pub record: Option<PathBuf>,
    pub report: Option<PathBuf>,
    /// An MCAP recording per rig (named as `record`), the platform drawn with `rig`.
    pub mcap: Option<PathBuf>,
    /// One rig's channels served live here (from its first sample on).
    pub live: Option<std::net::SocketAddr>,
    pub rig: bridge::Rig,
    pub idle_timeout: Duration,
    pub status: bool,
    /// How long to wait for the controller's report after a rig's final sample.
    pub report_wait: Duration,
}

fn per_rig(path: &Option<PathBuf>, pattern: &str, rig: &str) -> Option<PathBuf> {
    let p = path.as_ref()?;
    if pattern.contains('*') {
        let mut s = p.as_os_str().to_owned();
        s.push(format!(".{}", rig.replace('/', "_")));
        Some(PathBuf::from(s))
    } else {
        Some(p.clone())
    }
}

/// The monitor on another host: one `RigMonitor` per rig heard, until every rig heard has
/// finished (and its report came, or `report_wait` passed), the idle timeout, or the duration.
pub fn run_remote_monitor(opts: &RemoteMonitorOptions, stop: &AtomicBool) -> Result<Vec<(String, MonitorOutcome)>, RemoteMonitorError> {
    key_expr(&opts.pattern)?;
    let session = open_session(&opts.endpoints, Duration::from_secs(5))?;
    let key = format!("{}/*", opts.pattern);
    let subscriber = session
        .declare_subscriber(key_expr(&key)?)
        .wait()
        .map_err(|e| RemoteError::Declare { what: "subscriber", key: key.clone(), reason: e.to_string() })?;
    let mut rigs: BTreeMap<String, RigMonitor> = BTreeMap::new();
    let (mut controller, mut plant) = (Vec::new(), Vec::new());
    let start = Instant::now();
    let mut next_status = start + Duration::from_secs(1);
    let mut status_lines = 0;
    loop {
        if stop.load(Ordering::Relaxed) || opts.duration.is_some_and(|d| start.elapsed() >= d) {
            break;
        }
        let all_done = !rigs.is_empty() && rigs.values().all(|r| r.final_at.is_some_and(|t| r.out.controller_report.is_some() || t.elapsed() >= opts.report_wait));
        let idle = rigs.values().filter_map(|r| r.last_sample).max().is_some_and(|t| t.elapsed() > opts.idle_timeout);
        if all_done || idle {
            break;
        }
        let sample = match subscriber.recv_timeout(Duration::from_millis(50)) {
            Ok(s) => s,
            Err(_) => break,
        };
        if let Some(sample) = sample {
            let received = bridge::telemetry::unix_now_ns();
            let key = sample.key_expr().as_str().to_string();
            let Some((rig_prefix, stream)) = key.rsplit_once('/') else { continue };
            if !rigs.contains_key(rig_prefix) {
                let mut rig = RigMonitor::new(rig_prefix, per_rig(&opts.record, &opts.pattern, rig_prefix), opts.report.is_some())?;
                let mcap = per_rig(&opts.mcap, &opts.pattern, rig_prefix);
                // One live server serves one rig's channels: with a pattern, the first rig heard.
                let live = if rigs.is_empty() { opts.live } else { None };
                rig = rig.with_channels(&hil_report::recording::Outputs { mcap: mcap.as_deref(), live }, &opts.rig, "hil-bridge monitor", &bridge::canopen::BusConfig::default_six())?;
                rigs.insert(rig_prefix.to_string(), rig);
            }
            let rig = rigs.get_mut(rig_prefix).unwrap();
            let bytes = sample.payload().to_bytes();
            match stream {
                "controller" => {
                    controller.clear();
                    match wire::decode_samples::<ControllerSample>(&bytes, &mut controller) {
                        Ok(h) => {
                            rig.out.relay_lost = h.relay_lost;
                            for s in &controller {
                                rig.controller(s, Some(received))?;
                            }
                        }
                        Err(_) => rig.out.bad_batches += 1,
                    }
                }
                "plant" => {
                    plant.clear();
                    match wire::decode_samples::<PlantSample>(&bytes, &mut plant) {
                        Ok(_) => {
                            for p in &plant {
                                rig.plant(p)?;
                            }
                        }
                        Err(_) => rig.out.bad_batches += 1,
                    }
                }
                "report" => match wire::decode_report(&bytes) {
                    Ok(r) => rig.out.controller_report = Some(r),
                    Err(_) => rig.out.bad_batches += 1,
                },
                _ => rig.out.bad_batches += 1,
            }
        }
        if Instant::now() >= next_status {
            if opts.status && !rigs.is_empty() {
                let elapsed = start.elapsed().as_secs_f64();
                let mut err = std::io::stderr();
                if status_lines > 0 {
                    let _ = write!(err, "\x1b[{status_lines}A");
                }
                for (name, rig) in rigs.iter_mut() {
                    let _ = writeln!(err, "\r{name}: {}\x1b[K", rig.status_line(elapsed, opts.duration));
                }
                status_lines = rigs.len();
            }
            next_status += Duration::from_secs(1);
        }
    }
    let _ = session.close().wait();
    let mut out = Vec::new();
    for (name, rig) in rigs {
        let dir = per_rig(&opts.report, &opts.pattern, &name);
        out.push((name, rig.finish(dir.as_deref(), "hil-bridge monitor --zenoh-connect")?));
    }
    Ok(out)
}
