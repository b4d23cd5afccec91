//! `hil-bridge`: bus tools — dump and record traffic, send a frame, compute the bus load.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant, UNIX_EPOCH};

use bridge::busload;
use bridge::canopen::{BusConfig, DecodeCounters, PdoMapping};
use bridge::frame::Frame;
use bridge::transport::BusSpec;
use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};

#[derive(Parser)]
#[command(name = "hil-bridge", version, about = "CAN tools of the hexapod HIL bridge")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print (and record) bus traffic in candump's log format.
    Dump {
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
    },
    /// Send one frame, cansend syntax: 123#DEADBEEF, 12345678#00, 123##1AABB (FD), 123#R.
    Send {
        #[command(flatten)]
        bus: bridge::cli::BusArgs,
        frame: String,
    },
    /// Subscribe to the controller's and the emulator's telemetry: live status, record, report.
    /// Locally (iceoryx2), or from a relay on another host (--zenoh-connect).
    Monitor {
        /// Telemetry service prefix (hexapod/<rig name>; the paper's rig is "paper"); with
        /// --zenoh-connect also a pattern of several rigs, e.g. 'hexapod/*'.
        #[arg(long, default_value = "hexapod/paper")]
        telemetry: String,
        /// Watch a relay's stream on another host instead of this host's shared memory
        /// (e.g. tcp/rig-host:7447; repeatable).
        #[arg(long)]
        zenoh_connect: Vec<String>,
        /// Stop after this many seconds (default: when the run ends).
        #[arg(long, value_parser = bridge::cli::seconds_value)]
        duration: Option<f64>,
        /// Record every controller sample to this file (binary; `hil-bridge csv FILE` exports it).
        #[arg(long)]
        record: Option<PathBuf>,
        /// Write the latency report (summary.json, latency.hlog, report.md, plots) here.
        #[arg(long)]
        report: Option<PathBuf>,
        /// Write an MCAP recording (Foxglove, Lichtblick, PlotJuggler): /controller, /plant,
        /// /log, /platform, the summary and the latency report.
        #[arg(long)]
        mcap: Option<PathBuf>,
        /// The rig file whose geometry /platform draws (default: the paper's rig).
        #[arg(long)]
        rig: Option<PathBuf>,
        /// Stop when samples stop for this many seconds.
        #[arg(long, default_value_t = 5.0, value_parser = bridge::cli::seconds_value)]
        idle_timeout: f64,
    },
    /// Republish this host's telemetry (controller, plant, end-of-run report) on Zenoh keys
    /// <telemetry>/controller, /plant, /report for monitors on other hosts.
    Relay {
        #[arg(long, default_value = "hexapod/paper")]
        telemetry: String,
        /// Listen for monitors here (default tcp/0.0.0.0:7447 unless --zenoh-connect is given).
        #[arg(long)]
        zenoh_listen: Vec<String>,
        /// Or connect to a monitor or a Zenoh router.
        #[arg(long)]
        zenoh_connect: Vec<String>,
        /// Samples per batch at most.
        #[arg(long, default_value_t = 50)]
        batch: usize,
        /// The longest a sample waits for its batch (ms).
        #[arg(long, default_value_t = 10.0, value_parser = bridge::cli::positive_number)]
        flush_ms: f64,
        /// Stop after this many seconds (default: until a signal).
        #[arg(long, value_parser = bridge::cli::seconds_value)]
        duration: Option<f64>,
    },
    /// Export a monitor record file as CSV (to stdout, or --out FILE).
    Csv {
        file: PathBuf,
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Write the protocol file `dbc` (cyclic frames with scaling); the emulated drive's EDS is
    /// `plant-emulator eds`.
    Export {
        /// dbc
        what: String,
        /// Output file (stdout when absent).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Bit times and load of one control cycle of the PDO mapping.
    Busload {
        #[arg(long, default_value_t = 1_000_000.0, value_parser = bridge::cli::positive_number)]
        bitrate: f64,
        /// CAN FD data-phase bit rate (PDOs as FD frames with bit rate switch).
        #[arg(long, value_parser = bridge::cli::positive_number)]
        data_bitrate: Option<f64>,
        /// Control rate (Hz).
        #[arg(long, default_value_t = 1000.0, value_parser = bridge::cli::rate_hz)]
        rate: f64,
        #[arg(long, default_value_t = 6, value_parser = clap::value_parser!(u64).range(1..=127))]
        drives: u64,
        #[arg(long)]
        json: bool,
    },
    /// Read or write one object of one node by SDO (expedited or segmented), e.g.
    /// `hil-bridge sdo --bus udp read --node 3 0x1008:0`, `... write --node 3 0x1017:0 250 --type u16`.
    Sdo {
        #[command(flatten)]
        bus: bridge::cli::BusArgs,
        /// read or write
        op: String,
        /// INDEX:SUBINDEX, e.g. 0x6041:0
        object: String,
        /// The value to write (numbers decimal or 0x-hex).
        value: Option<String>,
        #[arg(long, value_parser = node_id)]
        node: bridge::canopen::NodeId,
        /// How to write the value, or show the read one (read: numbers up to 4 bytes, text beyond).
        #[arg(long, value_enum)]
        r#type: Option<SdoType>,
        /// How long to wait for each answer (ms).
        #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(1..=60_000))]
        timeout_ms: u64,
    },
    /// The control cycle on a modelled bus (exact frame lengths, arbitration), cycle after cycle:
    /// which drives' feedback misses the deadline, bus round trip, bus load.
    BusTimeline {
        /// classic:<bitrate>, fd:<nominal>:<data> or two-bus:classic:<bitrate>.
        #[arg(long)]
        bus_model: String,
        /// Control rate (Hz).
        #[arg(long, default_value_t = 1000.0, value_parser = bridge::cli::rate_hz)]
        rate: f64,
        /// Feedback deadline as a fraction of the period.
        #[arg(long, default_value_t = 0.8, value_parser = bridge::cli::fraction_below_one)]
        feedback_deadline: f64,
        #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..=100_000))]
        cycles: u64,
        #[arg(long)]
        json: bool,
        /// Write every frame in candump's log format (virtual end-of-frame times) to this file.
        #[arg(long)]
        bus_log: Option<PathBuf>,
        /// Write every frame as a pcap capture (SocketCAN link type, virtual end-of-frame ns).
        #[arg(long)]
        bus_pcap: Option<PathBuf>,
        /// Write every frame as CSV (queued, start, end, id, dlc, data, bits, node, fd, brs).
        #[arg(long)]
        bus_csv: Option<PathBuf>,
    },
}

/// How long `hil-bridge dump` holds a frame to write every output in time-stamp order (the
/// largest crossing seen here was 911 ns; a host stall can hold one CPU's frames for milliseconds).
const DUMP_REORDER_NS: u64 = 50_000_000;

/// clap value parser of `--node`.
fn node_id(text: &str) -> Result<bridge::canopen::NodeId, String> {
    let n: u8 = text.parse().map_err(|_| format!("{text:?} is not a node id"))?;
    bridge::canopen::NodeId::new(n).map_err(|e| e.to_string())
}

/// The type an SDO value is read or written as.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum SdoType {
    U8,
    U16,
    U32,
    I8,
    I16,
    I32,
    String,
}

/// `0x6041:0` (index hex, with or without 0x; sub-index decimal or 0x-hex).
fn parse_object(text: &str) -> Result<(u16, u8), String> {
    let bad = || format!("object {text:?}: expected INDEX:SUBINDEX, e.g. 0x6041:0");
    let (index, sub) = text.split_once(':').ok_or_else(bad)?;
    let index = u16::from_str_radix(index.trim_start_matches("0x").trim_start_matches("0X"), 16).map_err(|_| bad())?;
    let sub = match sub.strip_prefix("0x").or_else(|| sub.strip_prefix("0X")) {
        Some(h) => u8::from_str_radix(h, 16),
        None => sub.parse::<u8>(),
    }
    .map_err(|_| bad())?;
    Ok((index, sub))
}

/// The bytes of `value` as `kind` (little-endian), range-checked.
fn encode_value(value: &str, kind: SdoType) -> Result<Vec<u8>, String> {
    let number = |lo: i64, hi: i64| -> Result<i64, String> {
        let v = match value.strip_prefix("0x").or_else(|| value.strip_prefix("0X")) {
            Some(h) => i64::from_str_radix(h, 16),
            None => value.parse::<i64>(),
        }
        .map_err(|_| format!("value {value:?}: not a number"))?;
        if v < lo || v > hi {
            return Err(format!("value {value}: outside {lo}..={hi} for {kind:?}"));
        }
        Ok(v)
    };
    Ok(match kind {
        SdoType::U8 => vec![number(0, 0xFF)? as u8],
        SdoType::U16 => (number(0, 0xFFFF)? as u16).to_le_bytes().to_vec(),
        SdoType::U32 => (number(0, 0xFFFF_FFFF)? as u32).to_le_bytes().to_vec(),
        SdoType::I8 => vec![number(-128, 127)? as i8 as u8],
        SdoType::I16 => (number(-32768, 32767)? as i16).to_le_bytes().to_vec(),
        SdoType::I32 => (number(i32::MIN as i64, i32::MAX as i64)? as i32).to_le_bytes().to_vec(),
        SdoType::String => value.as_bytes().to_vec(),
    })
}

/// An uploaded value in words: the number (hex and decimal, signed when asked) or the text.
fn describe_value(data: &[u8], kind: Option<SdoType>) -> String {
    let is_text = matches!(kind, Some(SdoType::String)) || (kind.is_none() && data.len() > 4);
    if is_text {
        return format!("{:?} ({} bytes)", String::from_utf8_lossy(data), data.len());
    }
    let mut b = [0u8; 4];
    b[..data.len().min(4)].copy_from_slice(&data[..data.len().min(4)]);
    let unsigned = u32::from_le_bytes(b);
    let signed = match kind {
        Some(SdoType::I8) => Some(unsigned as u8 as i8 as i64),
        Some(SdoType::I16) => Some(unsigned as u16 as i16 as i64),
        Some(SdoType::I32) => Some(unsigned as i32 as i64),
        _ => None,
    };
    let width = data.len().max(1) * 2;
    match signed {
        Some(v) => format!("{v} (0x{unsigned:0width$X}, {} bytes)", data.len()),
        None => format!("0x{unsigned:0width$X} ({unsigned}, {} bytes)", data.len()),
    }
}

fn open_bus(bus: &bridge::cli::BusArgs) -> Result<Box<dyn bridge::transport::Transport + Send>, String> {
    if let Some(why) = &bus.bus.auto {
        eprintln!("{why}");
    }
    bus.bus.spec.open().map_err(|e| e.to_string())
}


fn run(cli: Cli) -> Result<(), String> {
    match cli.command {
        Command::Dump { bus, log, pcap, decode, count, duration } => {
            let duration = duration.map(Duration::from_secs_f64);
            let mut transport = open_bus(&bus)?;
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
        }
        Command::Sdo { bus, op, object, value, node, r#type, timeout_ms } => {
            let node_id = node;
            let (index, subindex) = parse_object(&object)?;
            let write = match (op.as_str(), &value) {
                ("read", None) => None,
                ("read", Some(v)) => return Err(format!("read takes no value (got {v:?})")),
                ("write", Some(v)) => Some(encode_value(v, r#type.ok_or("write: give --type (u8, u16, u32, i8, i16, i32 or string)")?)?),
                ("write", None) => return Err("write: give the value to write".into()),
                (other, _) => return Err(format!("{other:?}: expected read or write")),
            };
            let config = BusConfig::new(vec![node_id], &PdoMapping::default()).map_err(|e| e.to_string())?;
            let mut transport = open_bus(&bus)?;
            let mut client = bridge::sdo_client::SdoClient::new(&config, Duration::from_millis(timeout_ms));
            match write {
                None => {
                    let data = client.upload_bytes(transport.as_mut(), node_id, index, subindex).map_err(|e| e.to_string())?;
                    println!("node {} {index:#06x}:{subindex} = {}", node.get(), describe_value(&data, r#type));
                }
                Some(data) => {
                    client.download(transport.as_mut(), node_id, index, subindex, &data).map_err(|e| e.to_string())?;
                    println!("node {} {index:#06x}:{subindex} written ({} bytes)", node.get(), data.len());
                }
            }
        }
        Command::Send { bus, frame } => {
            let f = Frame::parse_candump(&frame).map_err(|e| e.to_string())?;
            let mut transport = open_bus(&bus)?;
            transport.send(&f).map_err(|e| e.to_string())?;
        }
        Command::Monitor { telemetry, zenoh_connect, duration, record, report, mcap, rig, idle_timeout } if !zenoh_connect.is_empty() => {
            let rig = bridge::Rig::load_or_paper(rig.as_deref()).map_err(|e| e.to_string())?;
            let opts = hil_remote::RemoteMonitorOptions {
                pattern: telemetry,
                endpoints: hil_remote::Endpoints { listen: Vec::new(), connect: zenoh_connect },
                duration: duration.map(Duration::from_secs_f64),
                record,
                report: report.clone(),
                mcap,
                rig,
                idle_timeout: Duration::from_secs_f64(idle_timeout),
                status: true,
                report_wait: Duration::from_secs(2),
            };
            let stop = bridge::signals::stop_flag();
            let rigs = hil_remote::run_remote_monitor(&opts, &stop).map_err(|e| e.to_string())?;
            if rigs.is_empty() {
                return Err(format!("no telemetry under {:?} arrived", opts.pattern));
            }
            for (rig, out) in rigs {
                let latency = out.latency_us.map(|(p50, p99, max)| format!(", publish → here p50 {p50:.0} µs p99 {p99:.0} µs max {max:.0} µs")).unwrap_or_default();
                println!(
                    "{rig}: controller samples {} (lost {}, gaps {}; the relay lost {}), plant samples {} (lost {}), {} unreadable batches{latency}{}",
                    out.controller.received,
                    out.controller.lost,
                    out.controller.gaps,
                    out.relay_lost,
                    out.plant.received,
                    out.plant.lost,
                    out.bad_batches,
                    if out.saw_final { ", run finished" } else { "" }
                );
                if let Some(r) = &out.controller_report {
                    println!("{rig}: the controller's report: completed {}, stop reason {}", r["summary"]["completed"], r["summary"]["stop_reason"]);
                }
                if let (Some(verdict), Some(dir)) = (out.loop_verdict, &report) {
                    println!("{rig}: report: {} (1 kHz loop {})", dir.display(), verdict.words());
                }
            }
        }
        Command::Monitor { telemetry, zenoh_connect: _, duration, record, report, mcap, rig, idle_timeout } => {
            let opts = hil_report::monitor::MonitorOptions {
                prefix: telemetry,
                duration: duration.map(Duration::from_secs_f64),
                record,
                report: report.clone(),
                idle_timeout: Duration::from_secs_f64(idle_timeout),
                status: true,
                mcap,
                rig: bridge::Rig::load_or_paper(rig.as_deref()).map_err(|e| e.to_string())?,
            };
            let stop = bridge::signals::stop_flag();
            let out = hil_report::monitor::run(&opts, &stop).map_err(|e| e.to_string())?;
            println!(
                "controller samples {} (lost {}, gaps {}), plant samples {} (lost {}){}",
                out.controller.received,
                out.controller.lost,
                out.controller.gaps,
                out.plant.received,
                out.plant.lost,
                if out.saw_final { ", run finished" } else { "" }
            );
            if let (Some(verdict), Some(dir)) = (out.loop_verdict, report) {
                println!("report: {} (1 kHz loop {})", dir.display(), verdict.words());
            }
        }
        Command::Relay { telemetry, zenoh_listen, zenoh_connect, batch, flush_ms, duration } => {
            let listen = if zenoh_listen.is_empty() && zenoh_connect.is_empty() { vec!["tcp/0.0.0.0:7447".to_string()] } else { zenoh_listen };
            let opts = hil_remote::RelayOptions {
                prefix: telemetry,
                endpoints: hil_remote::Endpoints { listen, connect: zenoh_connect },
                batch,
                flush_after: Duration::from_secs_f64(flush_ms / 1e3),
                duration: duration.map(Duration::from_secs_f64),
            };
            eprintln!("relay: {}/{{controller,plant,report}} on {:?}{:?}", opts.prefix, opts.endpoints.listen, opts.endpoints.connect);
            let stop = bridge::signals::stop_flag();
            let out = hil_remote::run_relay(&opts, &stop).map_err(|e| e.to_string())?;
            println!(
                "relay: controller samples {} in {} batches (lost before the relay {}), plant samples {} in {} batches (lost {}), reports {}",
                out.controller.samples, out.controller.batches, out.controller.gaps.lost, out.plant.samples, out.plant.batches, out.plant.gaps.lost, out.reports
            );
        }
        Command::Csv { file, out } => {
            let mut f = std::fs::File::open(&file).map_err(|e| format!("{}: {e}", file.display()))?;
            let samples = bridge::telemetry::read_records(&mut f).map_err(|e| format!("{}: {e}", file.display()))?;
            match out {
                Some(p) => {
                    let mut w = std::io::BufWriter::new(std::fs::File::create(&p).map_err(|e| format!("--out {}: {e}", p.display()))?);
                    bridge::telemetry::write_csv(&mut w, &samples).map_err(|e| format!("--out: {e}"))?;
                }
                None => bridge::telemetry::write_csv(&mut std::io::stdout().lock(), &samples).map_err(|e| e.to_string())?,
            }
        }
        Command::Export { what, out } => {
            let text = match what.as_str() {
                "dbc" => bridge::files::default_dbc(),
                "eds" => return Err("export eds: the emulated drive's EDS is `plant-emulator eds [--out FILE]`".into()),
                _ => return Err(format!("export: unknown file kind {what:?}: expected dbc")),
            };
            match out {
                Some(p) => std::fs::write(&p, text).map_err(|e| format!("--out {}: {e}", p.display()))?,
                None => print!("{text}"),
            }
        }
        Command::BusTimeline { bus_model, rate, feedback_deadline, cycles, json, bus_log, bus_pcap, bus_csv } => {
            use bridge::bus_timeline::{run_cycles, BusProfile, NodeTiming};
            let profile = BusProfile::parse(&bus_model).map_err(|e| e.to_string())?;
            let t = run_cycles(profile, &BusConfig::default_six(), NodeTiming::default(), 1.0 / rate, feedback_deadline, cycles).map_err(|e| e.to_string())?;
            if let Some(p) = &bus_log {
                std::fs::write(p, t.candump_log()).map_err(|e| format!("--bus-log {}: {e}", p.display()))?;
            }
            if let Some(p) = &bus_pcap {
                std::fs::write(p, bridge::bus_timeline::pcap(&t.frames)).map_err(|e| format!("--bus-pcap {}: {e}", p.display()))?;
            }
            if let Some(p) = &bus_csv {
                std::fs::write(p, t.frames_csv()).map_err(|e| format!("--bus-csv {}: {e}", p.display()))?;
            }
            let rtts: Vec<f64> = t.cycles.iter().filter_map(|c| c.bus_rtt_s).collect();
            let worst_rtt = rtts.iter().copied().fold(f64::NAN, f64::max);
            if json {
                println!("{}", serde_json::json!({
                    "bus_model": bus_model,
                    "timing": t.timing,
                    "period_s": t.period_s,
                    "deadline_s": t.deadline_s,
                    "cycles": cycles,
                    "missed_feedback_per_leg": t.missed_per_leg,
                    "bus_load": t.bus_load,
                    "bus_rtt_max_s": if worst_rtt.is_finite() { Some(worst_rtt) } else { None },
                    "last_cycle": t.cycles.last(),
                }));
            } else {
                let last = t.cycles.last().expect("at least one cycle");
                println!("{cycles} cycles at {rate} Hz on {bus_model} (deadline {:.0} µs after t_k):", t.deadline_s * 1e6);
                println!("  bus load (busy time over the run's time; above 100 %: the queue grows): {}", t.bus_load.iter().map(|l| format!("{:.1} %", l * 100.0)).collect::<Vec<_>>().join(", "));
                println!("  feedback missed, per leg: {:?} of {cycles}", t.missed_per_leg);
                let us = |v: &Option<f64>| v.map_or("-".to_string(), |x| format!("{:.1}", x * 1e6));
                println!("  last cycle, feedback in (µs after t_k): {}", last.feedback_in_s.iter().map(us).collect::<Vec<_>>().join(", "));
                println!("  last cycle, force acts (µs after t_k):  {}", last.force_in_s.iter().map(us).collect::<Vec<_>>().join(", "));
                println!("  bus round trip (SYNC start → sixth TPDO1 end): max {}", if worst_rtt.is_finite() { format!("{:.1} µs", worst_rtt * 1e6) } else { "- (never all six)".into() });
            }
        }
        Command::Busload { bitrate, data_bitrate, rate, drives, json } => {
            let drives = drives as usize;
            let layout = PdoMapping::default().layout().map_err(|e| e.to_string())?;
            let load = busload::cycle_load(&layout, drives, bitrate, data_bitrate, rate);
            if json {
                println!("{}", serde_json::to_string(&load).map_err(|e| e.to_string())?);
            } else {
                println!(
                    "one cycle at {rate} Hz on {:.3} Mbit/s{}:",
                    bitrate / 1e6,
                    data_bitrate.map(|d| format!(" (FD data phase {:.3} Mbit/s)", d / 1e6)).unwrap_or_default()
                );
                for f in &load.frames {
                    println!("  {:>2} x {:<6} {} bytes: {} bits worst case, {} unstuffed", f.count, f.name, f.bytes, f.worst_bits, f.unstuffed_bits);
                }
                println!(
                    "cycle: {:.1} µs worst case, {:.1} µs unstuffed, period {:.1} µs: load {:.1} % worst case, {:.1} % unstuffed",
                    load.cycle_worst_us, load.cycle_unstuffed_us, load.period_us, load.load_worst_percent, load.load_unstuffed_percent
                );
                if load.fits {
                    println!("fits: yes");
                } else {
                    println!("WARNING: one cycle does not fit its period. What would fit:");
                    for s in &load.suggestions {
                        println!("  - {s}");
                    }
                }
            }
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let parse_only = bridge::cli::parse_only();
    if parse_only {
        Cli::command().debug_assert();
    }
    let matches = Cli::command().get_matches();
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    if parse_only {
        println!("{}", bridge::cli::parsed_line(&Cli::command(), &matches));
        return ExitCode::SUCCESS;
    }
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("hil-bridge: error: {e}");
            ExitCode::FAILURE
        }
    }
}

