//! `controller loop-bench`: the controller's timing loop alone (absolute sleeps and the law, no
//! bus): what the OS gives it.

use bridge::Rig;
use controller::control_loop::{run_loop, LoopBounds, LoopController, LoopOutcome};
use controller::cycle::ControlCycle;
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use controller::port::NullPort;
use controller::trajectory::PaperTrajectory;
use serde_json::json;

use super::{Failure, Outcome};

#[derive(clap::Args)]
pub struct Args {
    #[arg(long, default_value_t = 20_000, value_parser = clap::value_parser!(u64).range(1..))]
    cycles: u64,
    /// Period in µs.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(10..=1_000_000))]
    interval_us: u64,
    #[command(flatten)]
    realtime: bridge::cli::RealTimeArgs,
    #[arg(long)]
    json: bool,
}

pub fn main(a: Args) -> Outcome {
    let period_s = a.interval_us as f64 * 1e-6;
    let mut cycle = ControlCycle::new(Rig::paper(), Law::new(LawKind::Ftsm, &Gains::paper(), &Rig::paper()), PaperTrajectory::new(None), period_s, 1.0);
    let setup = bridge::timing::setup(a.realtime.fifo_priority(80), a.realtime.cpu);
    for w in &setup.warnings {
        eprintln!("controller: warning: {w}");
    }
    // The same loop as a run, on a port with no plant: the clock, the supervisor, the law.
    let scenario_cycles = (6.0 / period_s).round() as u64;
    let mut port = NullPort::new(&cycle, scenario_cycles);
    let mut supervisor = controller::sim::supervisor_for(&cycle);
    let mut out = LoopOutcome::new();
    let initial = controller::bus_port::initial_measurement(&cycle);
    let controller = LoopController { cycle: &mut cycle, supervisor: &mut supervisor, initial };
    run_loop(&mut port, controller, LoopBounds { cycles: a.cycles, stop: &bridge::signals::stop_flag() }, &mut out, &mut |_| {});
    if let Some(stop) = &out.stop {
        return Err(Failure::Run(format!("loop-bench stopped at cycle {}: {stop}", out.cycles_run)));
    }
    let summary = json!({
        "cycles": a.cycles,
        "interval_us": a.interval_us,
        "realtime": setup,
        "overruns": out.overruns,
        "latency_us": {
            "wakeup": bridge::timing::percentiles_us(&out.latencies.wakeup),
            "compute": bridge::timing::percentiles_us(&out.latencies.compute),
            "cycle": bridge::timing::percentiles_us(&out.latencies.cycle),
        },
    });
    if a.json {
        println!("{summary}");
    } else {
        println!("{} cycles at {} µs: wake-up {}, compute {}", a.cycles, a.interval_us, summary["latency_us"]["wakeup"], summary["latency_us"]["compute"]);
    }
    Ok(())
}
