//! `hil-bridge bus-timeline`: the control cycle on a modelled bus, cycle after cycle: which
//! drives' feedback misses the deadline, the bus round trip, the bus load.

use std::path::PathBuf;

use bridge::bus_timeline::{run_cycles, BusProfile, NodeTiming};
use bridge::canopen::BusConfig;

use super::Outcome;

#[derive(clap::Args)]
pub struct Args {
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
}

pub fn main(a: Args) -> Outcome {
    let (bus_model, rate, cycles) = (&a.bus_model, a.rate, a.cycles);
    let profile = BusProfile::parse(bus_model).map_err(|e| e.to_string())?;
    let t = run_cycles(profile, &BusConfig::default_six(), NodeTiming::default(), 1.0 / rate, a.feedback_deadline, cycles).map_err(|e| e.to_string())?;
    if let Some(p) = &a.bus_log {
        std::fs::write(p, t.candump_log()).map_err(|e| format!("--bus-log {}: {e}", p.display()))?;
    }
    if let Some(p) = &a.bus_pcap {
        std::fs::write(p, bridge::bus_timeline::pcap(&t.frames)).map_err(|e| format!("--bus-pcap {}: {e}", p.display()))?;
    }
    if let Some(p) = &a.bus_csv {
        std::fs::write(p, t.frames_csv()).map_err(|e| format!("--bus-csv {}: {e}", p.display()))?;
    }
    let rtts: Vec<f64> = t.cycles.iter().filter_map(|c| c.bus_rtt_s).collect();
    let worst_rtt = rtts.iter().copied().fold(f64::NAN, f64::max);
    if a.json {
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
    Ok(())
}
