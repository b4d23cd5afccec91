//! `hil-bridge dump`: bus traffic in candump's log format, optionally named by its CANopen
//! meaning, and recorded (candump log, pcap).

use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant, UNIX_EPOCH};

use bridge::canopen::{BusConfig, DecodeCounters};
use bridge::transport::BusSpec;

use super::Outcome;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    bus: bridge::cli::BusArgs,
    /// Also append every frame to this file (candump -l format).
    #[arg(long)]
    log: Option<PathBuf>,
    /// Also write every frame to this pcap capture (Wireshark: SocketCAN link type, ns stamps).
    #[arg(long)]
    pcap: Option<PathBuf>,
    /// Name each frame by its CANopen meaning.
    #[arg(long)]
    decode: bool,
    /// Stop after this many frames.
    #[arg(long)]
    count: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long, value_parser = bridge::cli::seconds_value)]
    duration: Option<f64>,
}

/// How long `hil-bridge dump` holds a frame to write every output in time-stamp order (the
/// largest crossing seen here was 911 ns; a host stall can hold one CPU's frames for milliseconds).
const DUMP_REORDER_NS: u64 = 50_000_000;

pub fn main(a: Args) -> Outcome {
    let Args { bus, log, pcap, decode, count, duration } = a;
    let duration = duration.map(Duration::from_secs_f64);
    let mut transport = super::open_bus(&bus)?;
    let channel = match &bus.bus.spec {
        BusSpec::SocketCan { interface } => interface.clone(),
        BusSpec::Udp { .. } => "udp".to_string(),
    };
    let mut log = match &log {
        Some(p) => Some(std::fs::OpenOptions::new().create(true).append(true).open(p).map_err(|e| format!("--log {}: {e}", p.display()))?),
        None => None,
    };
    let mut pcap = match &pcap {
        Some(p) => {
            let mut w = std::io::BufWriter::new(std::fs::File::create(p).map_err(|e| format!("--pcap {}: {e}", p.display()))?);
            w.write_all(&bridge::pcap::file_header()).map_err(|e| format!("--pcap {}: {e}", p.display()))?;
            Some((p, w, Vec::new()))
        }
        None => None,
    };
    let stop = bridge::signals::stop_flag();
    let config = BusConfig::default_six();
    let mut counters = DecodeCounters::default();
    let deadline = duration.map(|d| Instant::now() + d);
    let mut seen = 0u64;
    let stdout = std::io::stdout();
    // Every output in time-stamp order (the kernel's stamps of two CPUs' frames can cross).
    let mut order = bridge::transport::TimeOrdered::new(DUMP_REORDER_NS);
    let mut ready: Vec<bridge::transport::Received> = Vec::new();
    let wall_ns = |r: &bridge::transport::Received| r.timestamp.duration_since(UNIX_EPOCH).unwrap_or_default().as_nanos() as u64;
    // One frame to every output; None: a quiet bus, what is written so far goes to disk.
    let mut emit = |rx: Option<&bridge::transport::Received>| -> Result<(), String> {
        let Some(rx) = rx else {
            if let Some((p, w, _)) = pcap.as_mut() {
                w.flush().map_err(|e| format!("--pcap {}: {e}", p.display()))?;
            }
            return Ok(());
        };
        let t = rx.timestamp.duration_since(UNIX_EPOCH).unwrap_or_default();
        if let Some((p, w, record)) = pcap.as_mut() {
            record.clear();
            bridge::pcap::append_record(record, t.as_nanos() as u64, &rx.frame);
            w.write_all(record).map_err(|e| format!("--pcap {}: {e}", p.display()))?;
        }
        let line = format!("({}.{:06}) {channel} {}", t.as_secs(), t.subsec_micros(), rx.frame.to_candump());
        if let Some(f) = log.as_mut() {
            writeln!(f, "{line}").map_err(|e| format!("--log: {e}"))?;
        }
        let mut out = stdout.lock();
        if decode {
            if let Err(e) = config.decode(&rx.frame) {
                counters.count(&e);
            }
            let _ = writeln!(out, "{line}  {}", config.describe(&rx.frame));
        } else {
            let _ = writeln!(out, "{line}");
        }
        Ok(())
    };
    while !stop.load(Ordering::Relaxed) && count.is_none_or(|c| seen < c) && deadline.is_none_or(|d| Instant::now() < d) {
        match transport.recv(Duration::from_millis(100)).map_err(|e| e.to_string())? {
            Some(rx) => {
                seen += 1;
                order.push(wall_ns(&rx), rx, |r| ready.push(r));
            }
            // A quiet bus: what is held is let go, and goes to disk.
            None => {
                order.flush_older_than(bridge::timing::wall_now_ns().saturating_sub(DUMP_REORDER_NS), |r| ready.push(r));
                ready.drain(..).try_for_each(|rx| emit(Some(&rx)))?;
                emit(None)?;
            }
        }
        ready.drain(..).try_for_each(|rx| emit(Some(&rx)))?;
    }
    order.flush_older_than(u64::MAX, |r| ready.push(r));
    ready.drain(..).try_for_each(|rx| emit(Some(&rx)))?;
    drop(emit);
    if let Some((p, mut w, _)) = pcap {
        w.flush().map_err(|e| format!("--pcap {}: {e}", p.display()))?;
    }
    if order.late > 0 {
        eprintln!("hil-bridge dump: {} frames came more than {} ms after later-stamped ones: written out of time order", order.late, DUMP_REORDER_NS / 1_000_000);
    }
    if decode {
        eprintln!("{seen} frames, {} not decoded", counters.total());
    }
    Ok(())
}
