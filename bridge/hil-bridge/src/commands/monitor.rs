//! `hil-bridge monitor`: the controller's and the emulator's telemetry, live status, record,
//! report; from this host's shared memory (iceoryx2) or from a relay on another (Zenoh).

use std::path::PathBuf;
use std::time::Duration;

use super::Outcome;

#[derive(clap::Args)]
pub struct Args {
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
    /// Serve the same channels live over Foxglove's WebSocket protocol (Foxglove, Lichtblick:
    /// Open connection → Foxglove WebSocket) on this address (default 127.0.0.1:8765; another
    /// host's view needs e.g. 0.0.0.0:8765, announced with a warning).
    #[arg(long, num_args = 0..=1, default_missing_value = hil_report::live::DEFAULT_ADDR, value_name = "ADDR")]
    live: Option<String>,
    /// With --mcap or --live, also listen to this bus (udp, socketcan:can0, ...): its frames on
    /// /can, the boot and the drives' state changes on /log.
    #[arg(long, value_name = "SPEC", conflicts_with = "zenoh_connect")]
    bus: Option<String>,
    /// The rig file whose geometry /platform draws (default: the paper's rig).
    #[arg(long)]
    rig: Option<PathBuf>,
    /// Stop when samples stop for this many seconds.
    #[arg(long, default_value_t = 5.0, value_parser = bridge::cli::seconds_value)]
    idle_timeout: f64,
}

fn live_addr(a: &Args) -> Result<Option<std::net::SocketAddr>, String> {
    a.live.as_deref().map(hil_report::live::parse_addr).transpose().map_err(|e| e.to_string())
}

pub fn main(a: Args) -> Outcome {
    if a.zenoh_connect.is_empty() {
        local(a)
    } else {
        remote(a)
    }
}

/// This host's rig, over iceoryx2.
fn local(a: Args) -> Outcome {
    let live = live_addr(&a)?;
    if a.bus.is_some() && a.mcap.is_none() && live.is_none() {
        return Err(bridge::cli::FlagError::new("--bus", "its frames go on /can of --mcap or --live: give one".into()).into());
    }
    let opts = hil_report::monitor::MonitorOptions {
        prefix: a.telemetry,
        duration: a.duration.map(Duration::from_secs_f64),
        record: a.record,
        report: a.report.clone(),
        idle_timeout: Duration::from_secs_f64(a.idle_timeout),
        status: true,
        live,
        live_wait: None,
        node: "hil-bridge monitor".into(),
        bus: a.bus.clone().map(|spec| hil_report::monitor::BusListen { spec, config: bridge::canopen::BusConfig::default_six() }),
        mcap: a.mcap,
        rig: bridge::Rig::load_or_paper(a.rig.as_deref()).map_err(|e| e.to_string())?,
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
    if let (Some(verdict), Some(dir)) = (out.loop_verdict, a.report) {
        println!("report: {} (1 kHz loop {})", dir.display(), verdict.words());
    }
    Ok(())
}

/// One rig or several, from a relay over Zenoh.
fn remote(a: Args) -> Outcome {
    let live = live_addr(&a)?;
    let rig = bridge::Rig::load_or_paper(a.rig.as_deref()).map_err(|e| e.to_string())?;
    let opts = hil_remote::RemoteMonitorOptions {
        pattern: a.telemetry,
        endpoints: hil_remote::Endpoints { listen: Vec::new(), connect: a.zenoh_connect },
        duration: a.duration.map(Duration::from_secs_f64),
        record: a.record,
        report: a.report.clone(),
        live,
        mcap: a.mcap,
        rig,
        idle_timeout: Duration::from_secs_f64(a.idle_timeout),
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
        if let (Some(verdict), Some(dir)) = (out.loop_verdict, &a.report) {
            println!("{rig}: report: {} (1 kHz loop {})", dir.display(), verdict.words());
        }
    }
    Ok(())
}
