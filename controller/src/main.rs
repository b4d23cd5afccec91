//! `controller`: the paper's control laws offline (`sim`) and on a bus against real or emulated
//! CiA 402 drives (`run`).

use std::path::PathBuf;
use std::process::ExitCode;

use bridge::Rig;
use bridge::cli::{positive, rate, seconds};
use clap::{Parser, Subcommand};
use controller::cycle::ControlCycle;
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use controller::sim::{self, SimOptions};
use controller::trajectory::PaperTrajectory;
use serde_json::json;

#[derive(Parser)]
#[command(name = "controller", version, about = "Synchronised FTSM control of the 6-SPS platform")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The controller's timing loop alone (absolute sleeps + the law), no bus: what the OS gives it.
    LoopBench {
        #[arg(long, default_value_t = 20_000)]
        cycles: u64,
        /// Period in µs.
        #[arg(long, default_value_t = 1000)]
        interval_us: u64,
        #[arg(long, default_value_t = 80)]
        priority: i32,
        #[arg(long)]
        cpu: Option<usize>,
        #[arg(long)]
        json: bool,
    },
    /// Print the Table 3 analogue and latency percentiles of `run --json` or `sim --json` summaries.
    Report {
        /// Summary files (JSON).
        files: Vec<PathBuf>,
    },
    /// The 1 kHz loop on a bus against six CiA 402 drives (emulated or real).
    Run(RunArgs),
    /// A dry run for the first contact with a rig: find the nodes, identify each, print its
    /// mappings and what the boot would write. Reads only: no SDO download, no NMT command.
    Check {
        /// socketcan:<iface>, udp, udp:<group>:<port>, or auto.
        #[arg(long, default_value = "auto")]
        bus: String,
        /// Bus configuration file; the emulator's six drives when absent.
        #[arg(long)]
        bus_config: Option<PathBuf>,
        #[arg(long)]
        rig: Option<PathBuf>,
        /// Seconds to wait for every node's heartbeat or boot-up.
        #[arg(long, default_value_t = 5.0)]
        boot_timeout: f64,
        #[arg(long)]
        json: bool,
    },
    /// Offline closed loop at 1 kHz against the simulated plant (the paper's section 4).
    Sim {
        /// ftsm, ftsm-dc, asstc, pid, or all.
        #[arg(long, default_value = "ftsm")]
        law: String,
        #[arg(long, default_value_t = 6.0)]
        duration: f64,
        /// Control rate (Hz).
        #[arg(long, default_value_t = 1000.0)]
        rate: f64,
        /// Rig file (TOML); the paper's rig when absent.
        #[arg(long)]
        rig: Option<PathBuf>,
        /// Gains file (TOML); Table 2 when absent.
        #[arg(long)]
        gains: Option<PathBuf>,
        /// Feedback reaches the law this many periods late (fractions allowed: 0.3).
        #[arg(long, default_value_t = 0.0)]
        feedback_delay_cycles: f64,
        /// Do not quantise feedback and forces as the PDOs do.
        #[arg(long)]
        no_quantise: bool,
        /// Scale the plant's masses and inertias (platform and legs) by this; the laws' model keeps the rig's.
        #[arg(long, default_value_t = 1.0)]
        plant_mass_scale: f64,
        /// Blend the trajectory's corners over this many seconds (sharp corners when absent).
        #[arg(long)]
        smooth_corners: Option<f64>,
        /// RK4 step of the plant (s).
        #[arg(long, default_value_t = 1e-4)]
        plant_step: f64,
        /// Table 3 maxima are taken over t >= this (s).
        #[arg(long, default_value_t = 1.0)]
        after: f64,
        #[arg(long)]
        json: bool,
        /// Write plots (SVG and PNG) of errors and forces to this directory.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Record every cycle to this CSV file (one law only).
        #[arg(long)]
        trace: Option<PathBuf>,
        #[command(flatten)]
        bus: ModelledBusArgs,
    },
    /// The offline loop over a grid: laws × feedback delays × plant mass scales, on all cores.
    Sweep {
        /// Laws, comma-separated (or all).
        #[arg(long, default_value = "all")]
        laws: String,
        /// Feedback delays (periods, fractions allowed), comma-separated.
        #[arg(long, default_value = "0,0.5,1,1.5,2")]
        delays: String,
        /// Plant mass and inertia scales (the laws keep the rig file's), comma-separated.
        #[arg(long, default_value = "0.8,1,1.2")]
        mass_scales: String,
        #[arg(long, default_value_t = 6.0)]
        duration: f64,
        #[arg(long)]
        rig: Option<PathBuf>,
        #[arg(long)]
        gains: Option<PathBuf>,
        /// Write one row per grid point to this CSV file.
        #[arg(long)]
        csv: Option<PathBuf>,
        /// Write sweep.svg and sweep.png to this directory.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Worker threads (all cores when absent).
        #[arg(long)]
        jobs: Option<usize>,
        /// Print the grid's points, one per line with its index, and run nothing.
        #[arg(long, conflicts_with_all = ["point", "merge"])]
        list: bool,
        /// Run only the grid point with this index (0-based, as --list numbers them): one task
        /// of a sweep spread over machines (scripts/sweep-hq.py).
        #[arg(long, conflicts_with = "merge")]
        point: Option<usize>,
        /// Merge the CSV files of such tasks (in the order given) into --csv, --plot and the
        /// table, running nothing.
        #[arg(long, num_args = 1..)]
        merge: Vec<PathBuf>,
    },
}

/// A comma-separated list of numbers, each checked by `check`.
fn number_list(flag: &str, text: &str, check: &dyn Fn(f64) -> Result<(), String>) -> Result<Vec<f64>, String> {
    let mut out = Vec::new();
    for item in text.split(',').map(str::trim) {
        let v: f64 = item.parse().map_err(|_| format!("{flag}: {item:?} is not a number"))?;
        check(v).map_err(|e| format!("{flag}: {e}"))?;
        out.push(v);
    }
    if out.is_empty() {
        return Err(format!("{flag}: give at least one value"));
    }
    Ok(out)
}

#[allow(clippy::too_many_arguments)]
fn sweep(laws: &str, delays: &str, mass_scales: &str, duration: f64, rig: Option<PathBuf>, gains: Option<PathBuf>, csv: Option<PathBuf>, plot: Option<PathBuf>, jobs: Option<usize>, list: bool, point: Option<usize>) -> Result<(), String> {
    use controller::sweep;
    let kinds = if laws == "all" { LawKind::ALL.to_vec() } else { laws.split(',').map(|l| LawKind::parse(l.trim()).map_err(|e| format!("--laws: {e}"))).collect::<Result<Vec<_>, _>>()? };
    let max_delay = sim::MAX_FEEDBACK_DELAY_CYCLES as f64;
    let delays = number_list("--delays", delays, &|d| if d.is_finite() && (0.0..=max_delay).contains(&d) { Ok(()) } else { Err(format!("a delay between 0 and {max_delay} periods, got {d}")) })?;
    let (lo, hi) = sim::PLANT_MASS_SCALE_RANGE;
    let scales = number_list("--mass-scales", mass_scales, &|m| if m.is_finite() && (lo..=hi).contains(&m) { Ok(()) } else { Err(format!("a scale between {lo} and {hi}, got {m}")) })?;
    if jobs == Some(0) {
        return Err("--jobs: at least one".into());
    }
    let rig = Rig::load_or_paper(rig.as_deref()).map_err(|e| e.to_string())?;
    let gains = Gains::load_or_paper(gains.as_deref()).map_err(|e| e.to_string())?;
    let scenario = sweep::Scenario { duration_s: seconds("--duration", duration)?.as_secs_f64(), ..sweep::Scenario::default() };
    let mut points = sweep::grid(&kinds, &delays, &scales);
    if list {
        for (k, p) in points.iter().enumerate() {
            println!("{k} {} {} {}", p.law.name(), p.delay_cycles, p.plant_mass_scale);
        }
        return Ok(());
    }
    if let Some(k) = point {
        let n = points.len();
        points = vec![*points.get(k).ok_or_else(|| format!("--point {k}: the grid has {n} points (0..{})", n.saturating_sub(1)))?];
    }
    let results = sweep::run_grid(&rig, &gains, &scenario, &points, jobs)?;
    let rows: Vec<sweep::SweepRow> = results.iter().map(sweep::SweepRow::from).collect();
    sweep_outputs(&rows, csv, plot)
}

fn sweep_outputs(rows: &[controller::sweep::SweepRow], csv: Option<PathBuf>, plot: Option<PathBuf>) -> Result<(), String> {
    use controller::sweep;
    print!("{}", sweep::table(rows));
    if let Some(p) = &csv {
        std::fs::write(p, sweep::csv(rows)).map_err(|e| format!("--csv {}: {e}", p.display()))?;
    }
    if let Some(dir) = &plot {
        sweep::write_plot(dir, rows).map_err(|e| format!("--plot {}: {e}", dir.display()))?;
        println!("plot written to {}", dir.join("sweep.svg").display());
    }
    Ok(())
}

/// The merge step: the tasks' rows into one CSV, plot and table.
fn sweep_merge(files: &[PathBuf], csv: Option<PathBuf>, plot: Option<PathBuf>) -> Result<(), String> {
    let texts = files.iter().map(|f| std::fs::read_to_string(f).map(|t| (f.display().to_string(), t)).map_err(|e| format!("--merge {}: {e}", f.display()))).collect::<Result<Vec<_>, _>>()?;
    let rows = controller::sweep::merge(&texts).map_err(|e| format!("--merge {e}"))?;
    sweep_outputs(&rows, csv, plot)
}

/// `controller sim --bus-model`: the whole protocol stack on a modelled CAN bus, in virtual time.
#[derive(clap::Args)]
struct ModelledBusArgs {
    /// classic:<bitrate>, fd:<nominal>:<data> or two-bus:classic:<bitrate> (none: no bus at all).
    #[arg(long)]
    bus_model: Option<String>,
    /// Write every frame in candump's log format, stamped with its end of EOF (one law only).
    #[arg(long)]
    bus_log: Option<PathBuf>,
    /// Write one row per frame: bus,queued_s,start_s,end_s,id,dlc,data,bits,node,fd,brs (one law only).
    #[arg(long)]
    bus_csv: Option<PathBuf>,
    /// Draw one cycle's frames as a Gantt chart (bus-cycle-K.svg and .png) in this directory.
    #[arg(long)]
    bus_gantt: Option<PathBuf>,
    /// The cycle --bus-gantt draws.
    #[arg(long, default_value_t = 1000)]
    gantt_cycle: u64,
    /// Feedback deadline as a fraction of the period after t_k.
    #[arg(long, default_value_t = 0.8)]
    feedback_deadline: f64,
    /// Consecutive cycles a drive's feedback may be missing before the safe stop.
    #[arg(long, default_value_t = 3)]
    max_missed: u32,
    /// The controller's wake-up latency (µs): its SYNC is queued this long after t_k.
    #[arg(long, default_value_t = 50.0)]
    wakeup_us: f64,
    /// The controller's compute time (µs): from the feedback in to the RPDO1s queued.
    #[arg(long, default_value_t = 10.0)]
    compute_us: f64,
    /// Draw the controller's wake-up latency and compute time from a recorded run's latency.hlog
    /// (`controller run --report DIR`), instead of --wakeup-us and --compute-us.
    #[arg(long)]
    timing_hlog: Option<PathBuf>,
    /// Seed of the draws from --timing-hlog.
    #[arg(long, default_value_t = 1)]
    timing_seed: u64,
    /// A drive's response latency (µs): from the end of a frame (SYNC) to its answer (TPDO1) queued.
    #[arg(long, default_value_t = 50.0)]
    drive_latency_us: f64,
    /// Frames a node's transmit queue holds; a send to a full queue fails.
    #[arg(long, default_value_t = 32)]
    tx_queue: usize,
    /// How a drive's transmit queue orders its frames: by-id (priority mailboxes) or fifo.
    #[arg(long, default_value = "by-id")]
    drive_tx_order: String,
    /// Inject faults into the frames the controller sends, e.g. drop=0.01,seed=7 (as `run --faults`).
    #[arg(long)]
    faults: Option<String>,
    /// Each bit on the wire is hit with this probability (error frame, retransmission, error counters).
    #[arg(long, default_value_t = 0.0)]
    bit_error_rate: f64,
    /// Seed of the bit errors.
    #[arg(long, default_value_t = 1)]
    bit_error_seed: u64,
}

/// Highest --bit-error-rate accepted (per bit): beyond it hardly a frame gets through.
const MAX_BIT_ERROR_RATE: f64 = 0.01;

/// Longest modelled node latency (µs): a second.
const MAX_MODELLED_LATENCY_US: f64 = 1e6;

fn latency_flag(flag: &str, us: f64) -> Result<bridge::latency_model::LatencyModel, String> {
    if !(us.is_finite() && (0.0..=MAX_MODELLED_LATENCY_US).contains(&us)) {
        return Err(format!("{flag}: must be between 0 and {MAX_MODELLED_LATENCY_US} µs, got {us}"));
    }
    Ok(bridge::latency_model::LatencyModel::fixed_s(us * 1e-6))
}

/// What `sim --bus-model` needs besides the law: checked before anything runs.
struct ModelledSetup {
    spec: String,
    rig: controller::modelled_run::ModelledRig,
    opts: controller::bus_port::RunOptions,
}

fn modelled_setup(a: &ModelledBusArgs, spec: &str, plant_step: f64, start_pose: nalgebra::Vector6<f64>) -> Result<ModelledSetup, String> {
    use controller::bus_port::{ControllerTiming, RunOptions};
    let profile = bridge::bus_timeline::BusProfile::parse(spec).map_err(|e| e.to_string())?;
    let fraction = positive("--feedback-deadline", a.feedback_deadline)?;
    if fraction >= 1.0 {
        return Err(format!("--feedback-deadline: must be below 1 (a fraction of the period), got {fraction}"));
    }
    if !(1..=4096).contains(&a.tx_queue) {
        return Err(format!("--tx-queue: must be between 1 and 4096 frames, got {}", a.tx_queue));
    }
    let drive_tx_order = match a.drive_tx_order.as_str() {
        "by-id" => bridge::bus_model::TxOrder::ByIdentifier,
        "fifo" => bridge::bus_model::TxOrder::Fifo,
        other => return Err(format!("--drive-tx-order: {other:?} is neither by-id nor fifo")),
    };
    let controller = match &a.timing_hlog {
        Some(path) => {
            let log = std::fs::read(path).map_err(|e| format!("--timing-hlog {}: {e}", path.display()))?;
            let draw = |tag: &str, seed: u64| -> Result<bridge::latency_model::LatencyModel, String> {
                let h = bridge::latency_model::histogram_from_hlog(&log, tag).map_err(|e| format!("--timing-hlog {}: {e}", path.display()))?;
                bridge::latency_model::LatencyModel::recorded(&h, seed).map_err(|e| format!("--timing-hlog {}: {tag}: {e}", path.display()))
            };
            ControllerTiming { wakeup: draw("wakeup", a.timing_seed)?, compute: draw("compute", a.timing_seed.wrapping_add(1))? }
        }
        None => ControllerTiming { wakeup: latency_flag("--wakeup-us", a.wakeup_us)?, compute: latency_flag("--compute-us", a.compute_us)? },
    };
    let rig = controller::modelled_run::ModelledRig {
        drive_response: latency_flag("--drive-latency-us", a.drive_latency_us)?,
        integrator_step_s: plant_step,
        tx_queue_frames: a.tx_queue,
        drive_tx_order,
        keep_frames: a.bus_log.is_some() || a.bus_csv.is_some() || a.bus_gantt.is_some(),
        faults: a.faults.as_deref().map(bridge::faults::FaultSpec::parse).transpose().map_err(|e| e.to_string())?,
        bit_errors: if a.bit_error_rate > 0.0 { Some(bridge::bus_model::BitErrors { per_bit: a.bit_error_rate, seed: a.bit_error_seed }) } else { None },
        ..controller::modelled_run::ModelledRig::defaults(profile, start_pose)
    };
    if !(a.bit_error_rate.is_finite() && (0.0..=MAX_BIT_ERROR_RATE).contains(&a.bit_error_rate)) {
        return Err(format!("--bit-error-rate: a probability per bit between 0 and {MAX_BIT_ERROR_RATE}, got {}", a.bit_error_rate));
    }
    let opts = RunOptions { feedback_deadline_fraction: fraction, max_missed_cycles: a.max_missed, modelled_controller: Some(controller), ..RunOptions::default() };
    Ok(ModelledSetup { spec: spec.to_string(), rig, opts })
}

/// One law's run on the modelled bus: its summary, with the bus files written.
fn sim_on_modelled_bus(setup: &ModelledSetup, a: &ModelledBusArgs, rig: &Rig, cycle: &mut ControlCycle, cycles: u64) -> Result<serde_json::Value, String> {
    let run = controller::modelled_run::run_modelled(rig, &setup.rig, cycle, &setup.opts, cycles, &mut |_| {}).map_err(|e| e.to_string())?;
    let out = &run.outcome;
    let lat = &out.latencies;
    let by_leg: Vec<serde_json::Value> = setup.rig.bus.nodes.iter().zip(out.counts.missed_feedback_by_leg).map(|(n, m)| json!({ "node": n.get(), "missed": m })).collect();
    let load = run.cyclic_load.iter().copied().fold(0.0, f64::max);
    let summary = json!({
        "bus_model": setup.spec,
        "bus_load": load,
        "bus_load_per_bus": run.cyclic_load,
        "frames_per_bus": run.counters.frames,
        "missed_feedback": out.counts.missed_feedback,
        "missed_feedback_by_node": by_leg,
        "late_feedback": out.counts.late_feedback,
        "feedback_deadline": setup.opts.feedback_deadline_fraction,
        "overruns": out.overruns,
        "completed": out.stop.is_none(),
        "stop_reason": out.stop_reason(),
        "stop_cause": out.stop_cause(),
        "emcy_received": out.counts.emcy_received,
        "undecoded_frames": run.undecoded.total(),
        "startup_s": run.startup_s,
        "drive_faults": run.emulator.faults,
        "drive_error": run.emulator_error,
        "drive_queue_full": run.counters.agent_queue_full,
        "shutdown_errors": run.shutdown_errors,
        "injected_faults": run.injected,
        "bit_errors": run.counters.bit_errors,
        "error_states": run.counters.error_states.iter().map(|(bus, node, state, t)| json!({ "bus": bus, "node": node, "state": state, "t_s": t })).collect::<Vec<_>>(),
        "cycles": out.cycles_run,
        "ended_at_s": out.cycles_run as f64 * cycle.period_s,
        "latency_us": controller::report::latencies_json(lat),
    });
    if let Some(p) = &a.bus_log {
        std::fs::write(p, bridge::bus_timeline::candump_log(&run.frames)).map_err(|e| format!("--bus-log {}: {e}", p.display()))?;
    }
    if let Some(p) = &a.bus_csv {
        std::fs::write(p, bridge::bus_timeline::frames_csv(&run.frames)).map_err(|e| format!("--bus-csv {}: {e}", p.display()))?;
    }
    if let Some(dir) = &a.bus_gantt {
        let k = a.gantt_cycle.min(out.cycles_run.saturating_sub(1));
        let gantt = controller::modelled_run::cycle_gantt(&run, k, cycle.period_s, setup.opts.feedback_deadline_fraction);
        bridge::plot::write_gantt(dir, &format!("bus-cycle-{k}"), &gantt).map_err(|e| format!("--bus-gantt {}: {e}", dir.display()))?;
    }
    Ok(summary)
}

#[derive(clap::Args)]
struct RunArgs {
    /// socketcan:<iface>, udp, udp:<group>:<port>, or auto.
    #[arg(long, default_value = "auto")]
    bus: String,
    /// ftsm, ftsm-dc, asstc or pid.
    #[arg(long, default_value = "ftsm")]
    law: String,
    #[arg(long, default_value_t = 6.0)]
    duration: f64,
    /// Control rate (Hz).
    #[arg(long, default_value_t = 1000.0)]
    rate: f64,
    /// The emulator advances one period per SYNC; feedback is awaited (up to 1 s) instead of a deadline.
    #[arg(long)]
    lockstep: bool,
    #[arg(long)]
    rig: Option<PathBuf>,
    #[arg(long)]
    gains: Option<PathBuf>,
    /// Node ids of the six drives, comma-separated (without --bus-config).
    #[arg(long, default_value = DEFAULT_NODES)]
    nodes: String,
    /// Bus configuration file (TOML, like protocol/bus-default.toml): the drives, their PDO
    /// mappings to write at boot and their scaling. Default: the emulator's six drives.
    #[arg(long)]
    bus_config: Option<PathBuf>,
    /// SCHED_FIFO priority (0 for normal scheduling).
    #[arg(long, default_value_t = 80)]
    priority: i32,
    /// Pin the control thread to this CPU.
    #[arg(long)]
    cpu: Option<usize>,
    /// Consecutive cycles a drive's feedback may be missing before the safe stop.
    #[arg(long, default_value_t = 3)]
    max_missed: u32,
    /// Feedback deadline as a fraction of the period after t_k.
    #[arg(long, default_value_t = 0.8)]
    feedback_deadline: f64,
    /// Seconds to wait for the drives' boot-up or heartbeat.
    #[arg(long, default_value_t = 5.0)]
    boot_timeout: f64,
    #[arg(long, default_value_t = 1.0)]
    after: f64,
    #[arg(long)]
    json: bool,
    /// Write plots of errors and forces to this directory.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Record every cycle (measured q, q̇, references, errors, forces) to this CSV file.
    #[arg(long)]
    trace: Option<PathBuf>,
    /// Write the latency report (summary.json, latency.hlog, report.md, plots) to this directory.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Telemetry service prefix (default hexapod/<rig name>): samples go to PREFIX/controller.
    #[arg(long)]
    telemetry: Option<String>,
    /// Publish no telemetry.
    #[arg(long)]
    no_telemetry: bool,
    /// PDO mapping file (TOML, like protocol/default-mapping.toml); the default mapping when absent.
    #[arg(long)]
    mapping: Option<PathBuf>,
    /// Inject faults into the frames the controller sends, e.g. drop=0.01,seed=7 (see README).
    #[arg(long)]
    faults: Option<String>,
    /// Fastest plausible leg speed (m/s): faster feedback is a fault.
    #[arg(long, default_value_t = 2.0)]
    max_leg_speed: f64,
    /// Run no stall probe beside the loop (it attributes each overrun burst to the host or to us).
    #[arg(long)]
    no_probe: bool,
    /// The RPDO1s' mean time from queued to received by their drives, less the SYNC's (µs), added
    /// to the latch-to-actuation lag the controller measures; the delay-aware law is told the
    /// sum. 0 suits UDP and vcan; on a real CAN bus e.g. 6 RPDO1 of 4 bytes at 1 Mbit/s:
    /// 79 µs × 3.5 − 47 µs ≈ 230 µs.
    #[arg(long, default_value_t = 0.0)]
    command_transit_us: f64,
}

const DEFAULT_NODES: &str = "1,2,3,4,5,6";

/// Bytes a per-cycle record of `what` may take in memory (trace, plots, report).
const MAX_RECORD_BYTES: u64 = 8 << 30;

fn check_record_memory(flag: &str, cycles: u64, bytes_per_cycle: usize) -> Result<(), String> {
    let need = cycles.saturating_mul(bytes_per_cycle as u64);
    if need > MAX_RECORD_BYTES {
        return Err(format!("{flag}: recording {cycles} cycles needs {:.1} GiB (at most {} GiB); shorten --duration", need as f64 / (1u64 << 30) as f64, MAX_RECORD_BYTES >> 30));
    }
    Ok(())
}

/// Control rates the loop accepts (Hz).
const RATE_RANGE: (f64, f64) = (1.0, 100_000.0);

fn run_on_bus(a: RunArgs) -> Result<(), String> {
    use controller::bus_port::{self, RunOptions};
    use controller::control_loop::LoopOutcome;
    use controller::startup;
    let kind = LawKind::parse(&a.law).map_err(|e| e.to_string())?;
    let rig = Rig::load_or_paper(a.rig.as_deref()).map_err(|e| e.to_string())?;
    let gains = Gains::load_or_paper(a.gains.as_deref()).map_err(|e| e.to_string())?;
    let duration = seconds("--duration", a.duration)?.as_secs_f64();
    let rate = rate("--rate", a.rate, RATE_RANGE.0, RATE_RANGE.1)?;
    let period = 1.0 / rate;
    let fraction = positive("--feedback-deadline", a.feedback_deadline)?;
    if fraction >= 1.0 {
        return Err(format!("--feedback-deadline: must be below 1 (a fraction of the period), got {fraction}"));
    }
    // The drives: a bus configuration file, or the emulator's drives on --nodes with --mapping.
    let bus_setup = match &a.bus_config {
        Some(path) => {
            if a.nodes != DEFAULT_NODES || a.mapping.is_some() {
                return Err("--bus-config: the file names the nodes and the mapping; drop --nodes and --mapping".into());
            }
            bridge::bus_file::BusSetup::load(path).map_err(|e| format!("--bus-config: {e}"))?
        }
        None => {
            let (bus, mapping) = bridge::cli::bus_from_flags(&a.nodes, a.mapping.as_deref())?;
            bridge::bus_file::BusSetup::linear(bus, mapping, rig.rated_force_n, 100)
        }
    };
    let bus = bus_setup.bus.clone();
    let sync_counter_overflow = bus_setup.sync_counter_overflow;
    let cycles = (duration / period).round() as u64;
    if a.plot.is_some() || a.trace.is_some() {
        check_record_memory(if a.plot.is_some() { "--plot" } else { "--trace" }, cycles, std::mem::size_of::<controller::cycle::CycleRecord>())?;
    }
    if a.report.is_some() {
        check_record_memory("--report", cycles, std::mem::size_of::<bridge::telemetry::ControllerSample>())?;
    }
    let trajectory = PaperTrajectory::new(None);
    let mut cycle = ControlCycle::new(rig.clone(), Law::new(kind, &gains, &rig), trajectory, period, a.after);
    if a.plot.is_some() || a.trace.is_some() {
        cycle = cycle.with_trace(cycles as usize);
    }
    let opts = RunOptions {
        lockstep: a.lockstep,
        feedback_deadline_fraction: fraction,
        max_missed_cycles: a.max_missed,
        max_leg_speed_m_s: positive("--max-leg-speed", a.max_leg_speed)?,
        boot_timeout: seconds("--boot-timeout", a.boot_timeout)?,
        command_transit_s: latency_flag("--command-transit-us", a.command_transit_us).map(|_| a.command_transit_us * 1e-6)?,
        sync_counter_overflow,
        commands_act_at_sync: bus_setup.transmission.rpdo1 <= 240,
        ..RunOptions::default()
    };
    let faults = a.faults.as_deref().map(bridge::faults::FaultSpec::parse).transpose().map_err(|e| e.to_string())?;
    // Everything that can be wrong with the inputs is found before anything moves.
    cycle.check_run(cycles).map_err(|e| e.to_string())?;
    let spec = bridge::transport::BusSpec::parse(&a.bus).map_err(|e| e.to_string())?;
    if a.bus == "auto" {
        eprintln!("controller: {}", bridge::transport::BusSpec::auto().1);
    }
    let mut transport = spec.open().map_err(|e| e.to_string())?;
    if let Some(f) = faults {
        transport = Box::new(bridge::faults::FaultyTransport::new(transport, f));
    }
    let bus_name = transport.name();
    let transport = transport.as_mut();
    let stop = bridge::signals::stop_flag();
    let setup = bridge::timing::setup(if a.priority > 0 { Some(a.priority) } else { None }, a.cpu);
    for w in &setup.warnings {
        eprintln!("controller: warning: {w}");
    }
    if let Err(e) = startup::start_up(transport, &bus_setup, rig.max_force_n, period, &opts) {
        startup::shut_down(transport, &bus, opts.sync_counter_overflow, 0);
        return Err(format!("start-up: {e}"));
    }
    let scaling = bus_setup.scaling();
    let mut outcome = LoopOutcome::new();
    let prefix = a.telemetry.clone().unwrap_or_else(|| bridge::telemetry::default_prefix(&rig.name));
    let mut relay = if a.no_telemetry {
        None
    } else {
        match bridge::telemetry::TelemetryRelay::<bridge::telemetry::ControllerSample>::start(&bridge::telemetry::service_names(&prefix).0) {
            Ok(p) => Some(p),
            Err(e) => {
                eprintln!("controller: warning: no telemetry: {e}");
                None
            }
        }
    };
    // The report's publisher exists from the start, so subscribers (relay, monitors) are
    // connected to it when the report comes: a publisher made and gone between two of their
    // polls would take its sample with it.
    let mut report_publisher = relay.as_ref().and_then(|_| match bridge::telemetry::TelemetryPublisher::<bridge::telemetry::ReportBlob>::create(&bridge::telemetry::report_service_name(&prefix)) {
        Ok(p) => Some(p),
        Err(e) => {
            eprintln!("controller: warning: the end-of-run report will not be published: {e}");
            None
        }
    });
    // Samples for the report, all allocated before the first cycle.
    let mut samples: Vec<bridge::telemetry::ControllerSample> = Vec::with_capacity(if a.report.is_some() { cycles as usize + 1 } else { 0 });
    let keep = a.report.is_some();
    // Stall probes: one per CPU, one priority above the loop, sharing nothing with it.
    let probes = if a.no_probe {
        Vec::new()
    } else {
        let priority = if a.priority > 0 { Some((a.priority + 1).min(99)) } else { None };
        bridge::stall_probe::start_on_every_cpu((period * 1e9) as u64, priority).unwrap_or_else(|e| {
            eprintln!("controller: warning: no stall probes: {e}");
            Vec::new()
        })
    };
    let cpu_before = bridge::stall_probe::CpuTimes::read();
    let cyclic_start = std::time::Instant::now();
    let undecoded = bus_port::cyclic(transport, &bus, &scaling, &mut cycle, &opts, cycles, &stop, &mut outcome, &mut |s| {
        if let Some(r) = relay.as_mut() {
            r.push(s);
        }
        if keep && s.flags & bridge::telemetry::flag::FINAL == 0 && samples.len() < samples.capacity() {
            samples.push(*s);
        }
    });
    let cyclic_s = cyclic_start.elapsed().as_secs_f64();
    let steal_percent = cpu_before.zip(bridge::stall_probe::CpuTimes::read()).and_then(|(a, b)| b.steal_percent_since(&a));
    let probes: Vec<bridge::stall_probe::ProbeRecord> = probes.into_iter().filter_map(|p| p.finish()).collect();
    let bursts = match outcome.first_scheduled_ns {
        Some(t0) if !probes.is_empty() => Some(bridge::stall_probe::attribute(&outcome.overrun_ranges, t0, (period * 1e9).round() as u64, &probes)),
        _ => None,
    };
    // A stop right after a stall: did a probe see the host hold a vCPU in the ten periods before?
    let stop_attribution = match (&outcome.stop, outcome.first_scheduled_ns) {
        (Some(_), Some(t0)) if !probes.is_empty() => {
            let period_ns = (period * 1e9).round() as u64;
            let at = t0 + outcome.cycles_run * period_ns;
            let held = probes.iter().filter_map(|p| p.held_during(at.saturating_sub(10 * period_ns), at + period_ns)).max();
            Some(match held {
                Some(ns) => format!("host: a stall probe was held {:.1} ms in the ten periods before the stop", ns as f64 / 1e6),
                None => "no probe on this host was held in the ten periods before the stop (the peer's host, or ours)".to_string(),
            })
        }
        _ => None,
    };
    let probe_json: Vec<serde_json::Value> = probes
        .iter()
        .map(|p| {
            for w in &p.warnings {
                eprintln!("controller: warning: {w}");
            }
            json!({
                "cpu": p.cpu,
                "priority": p.priority,
                "wakeup": bridge::timing::percentiles_us(&p.wakeup),
                "over_3ms": p.count_over(3_000_000),
                "stalls_over_0_5ms": p.stalls_total,
            })
        })
        .collect();
    // A cyclic phase that failed sent at most one SYNC per cycle run and one more.
    let syncs_sent = undecoded.as_ref().map_or(outcome.cycles_run, |end| end.syncs_sent);
    let shutdown_errors = startup::shut_down(transport, &bus, opts.sync_counter_overflow, syncs_sent);
    let end = undecoded.map_err(|e| e.to_string())?;
    let undecoded = end.undecoded;
    let telemetry = relay.map(|r| {
        let dropped = r.dropped;
        let (published, failed) = r.finish();
        json!({ "service": bridge::telemetry::service_names(&prefix).0, "published": published, "dropped": dropped, "failed": failed })
    });
    let mut summary = controller::report::metrics_json(kind.name(), duration, rate, outcome.cycles_run, &cycle.metrics);
    let lat = &outcome.latencies;
    let stop_reason = outcome.stop_reason();
    controller::report::extend(&mut summary, json!({
        "bus": bus_name,
        "lockstep": a.lockstep,
        "cyclic_wall_s": cyclic_s,
        "overruns": outcome.overruns,
        "overrun_cycles": outcome.overrun_cycles,
        "overrun_ranges": outcome.overrun_ranges,
        "missed_periods": outcome.missed_periods,
        "overrun_bursts": bursts,
        "probes": probe_json,
        "steal_percent": steal_percent,
        "stop_attribution": stop_attribution,
        "missed_feedback": outcome.counts.missed_feedback,
        "late_feedback": outcome.counts.late_feedback,
        "undecoded_frames": undecoded.total(),
        "completed": outcome.stop.is_none(),
        "stop_reason": stop_reason,
        "stop_cause": outcome.stop_cause(),
        "bus_errors": outcome.counts.bus_errors,
        "queue_full_waits": end.queue_full_waits,
        "emcy_received": outcome.counts.emcy_received,
        "telemetry": telemetry,
        "injected_faults": transport.fault_counters(),
        "realtime": setup,
        "latency_us": controller::report::latencies_json(lat),
    }));
    if let Some(dir) = &a.plot {
        controller::plots::write_run_plots(dir, &[(kind, cycle.trace().to_vec())]).map_err(|e| format!("--plot {}: {e}", dir.display()))?;
    }
    if let Some(p) = &a.trace {
        controller::cycle::write_trace_csv(p, cycle.trace()).map_err(|e| format!("--trace {}: {e}", p.display()))?;
    }
    if let Some(dir) = &a.report {
        let mut builder = bridge::report::ReportBuilder::new();
        for s in &samples {
            builder.add(s);
        }
        let met = builder.finish(dir, &summary).map_err(|e| format!("--report {}: {e}", dir.display()))?;
        if !a.json {
            let md = std::fs::read_to_string(dir.join("report.md")).unwrap_or_default();
            println!("{}", md.lines().find(|l| l.starts_with("**")).unwrap_or("").trim_matches('*'));
            println!("report: {} (loop {})", dir.display(), if met { "met" } else { "not met" });
        }
    }
    if let Some(publisher) = report_publisher.as_mut() {
        // The verdict for monitors elsewhere (hil-bridge relay carries it to Zenoh).
        let md = a.report.as_ref().and_then(|dir| std::fs::read_to_string(dir.join("report.md")).ok());
        if let Err(e) = publish_report(publisher, &summary, md.as_deref()) {
            eprintln!("controller: warning: the end-of-run report was not published: {e}");
        }
    }
    if a.json {
        println!("{summary}");
    } else {
        print!("{}", controller::report::table3(std::slice::from_ref(&summary)));
        print!("{}", controller::report::latency_table(std::slice::from_ref(&summary)));
    }
    for e in shutdown_errors {
        eprintln!("controller: safe stop: {e}");
    }
    match stop_reason {
        Some(r) => Err(format!("run ended early in the safe state: {r}{}", stop_attribution.map(|a| format!(" [{a}]")).unwrap_or_default())),
        None => Ok(()),
    }
}

/// Publishes the end-of-run report on `<prefix>/report` (iceoryx2), for the relay and monitors.
fn publish_report(publisher: &mut bridge::telemetry::TelemetryPublisher<bridge::telemetry::ReportBlob>, summary: &serde_json::Value, report_md: Option<&str>) -> Result<(), String> {
    use bridge::telemetry::{wire, ReportBlob};
    let batch = wire::encode_report(summary, report_md);
    let blob = match ReportBlob::new(&batch) {
        Some(b) => b,
        // Too long with report.md: the summary alone carries the verdict.
        None => ReportBlob::new(&wire::encode_report(summary, None)).ok_or_else(|| format!("the summary is {} bytes, more than {}", batch.len(), bridge::telemetry::REPORT_CAPACITY))?,
    };
    publisher.publish(&blob);
    if publisher.failed > 0 {
        return Err("iceoryx2 could not loan or send the sample".into());
    }
    Ok(())
}

fn laws_of(spec: &str) -> Result<Vec<LawKind>, String> {
    if spec == "all" {
        Ok(LawKind::ALL.to_vec())
    } else {
        Ok(vec![LawKind::parse(spec).map_err(|e| e.to_string())?])
    }
}


fn run(cli: Cli) -> Result<(), String> {
    match cli.command {
        Command::LoopBench { cycles, interval_us, priority, cpu, json } => {
            if cycles == 0 {
                return Err("--cycles: must be positive".into());
            }
            if !(10..=1_000_000).contains(&interval_us) {
                return Err(format!("--interval-us: must be between 10 and 1000000 µs, got {interval_us}"));
            }
            let period_s = interval_us as f64 * 1e-6;
            let mut cycle = ControlCycle::new(Rig::paper(), Law::new(LawKind::Ftsm, &Gains::paper(), &Rig::paper()), PaperTrajectory::new(None), period_s, 1.0);
            let setup = bridge::timing::setup(if priority > 0 { Some(priority) } else { None }, cpu);
            for w in &setup.warnings {
                eprintln!("controller: warning: {w}");
            }
            // The same loop as a run, on a port with no plant: the clock, the supervisor, the law.
            let scenario_cycles = (6.0 / period_s).round() as u64;
            let mut port = controller::port::NullPort::new(&cycle, scenario_cycles);
            let mut supervisor = controller::sim::supervisor_for(&cycle);
            let mut out = controller::control_loop::LoopOutcome::new();
            let initial = controller::bus_port::initial_measurement(&cycle);
            controller::control_loop::run_loop(&mut port, &mut cycle, &mut supervisor, initial, cycles, &bridge::signals::stop_flag(), &mut out, &mut |_| {});
            if let Some(stop) = &out.stop {
                return Err(format!("loop-bench stopped at cycle {}: {stop}", out.cycles_run));
            }
            let summary = json!({
                "cycles": cycles,
                "interval_us": interval_us,
                "realtime": setup,
                "overruns": out.overruns,
                "latency_us": {
                    "wakeup": bridge::timing::percentiles_us(&out.latencies.wakeup),
                    "compute": bridge::timing::percentiles_us(&out.latencies.compute),
                    "cycle": bridge::timing::percentiles_us(&out.latencies.cycle),
                },
            });
            if json {
                println!("{summary}");
            } else {
                println!("{cycles} cycles at {interval_us} µs: wake-up {}, compute {}", summary["latency_us"]["wakeup"], summary["latency_us"]["compute"]);
            }
        }
        Command::Report { files } => {
            let mut summaries = Vec::new();
            for f in &files {
                let text = std::fs::read_to_string(f).map_err(|e| format!("{}: {e}", f.display()))?;
                summaries.push(serde_json::from_str::<serde_json::Value>(&text).map_err(|e| format!("{}: not a summary: {e}", f.display()))?);
            }
            print!("{}", controller::report::table3(&summaries));
            print!("{}", controller::report::latency_table(&summaries));
        }
        Command::Run(a) => run_on_bus(a)?,
        Command::Check { bus, bus_config, rig, boot_timeout, json } => {
            let rig = Rig::load_or_paper(rig.as_deref()).map_err(|e| e.to_string())?;
            let setup = match &bus_config {
                Some(p) => bridge::bus_file::BusSetup::load(p).map_err(|e| format!("--bus-config: {e}"))?,
                None => bridge::bus_file::BusSetup::linear(bridge::canopen::BusConfig::default_six(), bridge::canopen::PdoMapping::default(), rig.rated_force_n, 100),
            };
            let opts = controller::bus_port::RunOptions { boot_timeout: seconds("--boot-timeout", boot_timeout)?, ..Default::default() };
            let spec = bridge::transport::BusSpec::parse(&bus).map_err(|e| e.to_string())?;
            let mut transport = spec.open().map_err(|e| e.to_string())?;
            let drives = controller::startup::survey(transport.as_mut(), &setup, &opts).map_err(|e| e.to_string())?;
            if json {
                println!("{}", serde_json::to_string(&drives).map_err(|e| e.to_string())?);
            } else {
                print!("{}", controller::startup::describe_survey(&setup, &drives));
            }
        }
        Command::Sweep { laws, delays, mass_scales, duration, rig, gains, csv, plot, jobs, list, point, merge } => {
            if merge.is_empty() {
                sweep(&laws, &delays, &mass_scales, duration, rig, gains, csv, plot, jobs, list, point)?
            } else {
                sweep_merge(&merge, csv, plot)?
            }
        }
        Command::Sim {
            law, duration, rate, rig, gains, feedback_delay_cycles, no_quantise, plant_mass_scale, smooth_corners, plant_step, after, json, plot, trace, bus,
        } => {
            let kinds = laws_of(&law)?;
            if trace.is_some() && kinds.len() != 1 {
                return Err("--trace: give one law, not all".into());
            }
            if bus.bus_model.is_none() {
                for (flag, given) in [("--bus-log", bus.bus_log.is_some()), ("--bus-csv", bus.bus_csv.is_some()), ("--bus-gantt", bus.bus_gantt.is_some())] {
                    if given {
                        return Err(format!("{flag}: needs --bus-model"));
                    }
                }
            } else if kinds.len() != 1 && (bus.bus_log.is_some() || bus.bus_csv.is_some() || bus.bus_gantt.is_some()) {
                return Err("--bus-log/--bus-csv/--bus-gantt: give one law, not all".into());
            }
            if bus.bus_model.is_some() && (feedback_delay_cycles != 0.0 || no_quantise) {
                return Err("--feedback-delay-cycles/--no-quantise: not with --bus-model (the modelled bus has its own delays and the PDOs quantise)".into());
            }
            let rig = Rig::load_or_paper(rig.as_deref()).map_err(|e| e.to_string())?;
            let gains = Gains::load_or_paper(gains.as_deref()).map_err(|e| e.to_string())?;
            let duration = seconds("--duration", duration)?.as_secs_f64();
            let rate = self::rate("--rate", rate, RATE_RANGE.0, RATE_RANGE.1)?;
            let period = 1.0 / rate;
            let plant_step = positive("--plant-step", plant_step)?;
            if plant_step > period {
                return Err(format!("--plant-step: {plant_step} s is longer than the period {period} s"));
            }
            if let Some(w) = smooth_corners {
                positive("--smooth-corners", w)?;
            }
            let cycles = (duration / period).round() as u64;
            if plot.is_some() || trace.is_some() {
                check_record_memory(if plot.is_some() { "--plot" } else { "--trace" }, cycles, std::mem::size_of::<controller::cycle::CycleRecord>())?;
            }
            if !(feedback_delay_cycles.is_finite() && (0.0..=sim::MAX_FEEDBACK_DELAY_CYCLES as f64).contains(&feedback_delay_cycles)) {
                return Err(format!("--feedback-delay-cycles: between 0 and {} periods, got {feedback_delay_cycles}", sim::MAX_FEEDBACK_DELAY_CYCLES));
            }
            let (lo, hi) = sim::PLANT_MASS_SCALE_RANGE;
            if !(plant_mass_scale.is_finite() && (lo..=hi).contains(&plant_mass_scale)) {
                return Err(format!("--plant-mass-scale: between {lo} and {hi}, got {plant_mass_scale}"));
            }
            if bus.bus_model.is_some() && plant_mass_scale != 1.0 {
                return Err("--plant-mass-scale: not with --bus-model (the emulated drives' plant is the rig's)".into());
            }
            let options = SimOptions { integrator_step_s: plant_step, feedback_delay_cycles, quantise: !no_quantise, plant_mass_scale };
            let modelled = match &bus.bus_model {
                Some(spec) => Some(modelled_setup(&bus, spec, plant_step, PaperTrajectory::new(smooth_corners).pose(0.0).pose)?),
                None => None,
            };
            let mut results = Vec::new();
            let mut traces = Vec::new();
            let mut stopped = Vec::new();
            for kind in kinds {
                let trajectory = PaperTrajectory::new(smooth_corners);
                let mut cycle = ControlCycle::new(rig.clone(), Law::new(kind, &gains, &rig), trajectory, period, after);
                if plot.is_some() || trace.is_some() {
                    cycle = cycle.with_trace(cycles as usize);
                }
                cycle.check_run(cycles).map_err(|e| e.to_string())?;
                let bus_summary = match &modelled {
                    Some(setup) => Some(sim_on_modelled_bus(setup, &bus, &rig, &mut cycle, cycles).map_err(|e| format!("{}: {e}", kind.name()))?),
                    None => {
                        sim::run(&mut cycle, options, cycles).map_err(|e| format!("{}: {e}", kind.name()))?;
                        None
                    }
                };
                let mut summary = controller::report::metrics_json(kind.name(), duration, rate, cycles, &cycle.metrics);
                controller::report::extend(&mut summary, json!({
                    "feedback_delay_cycles": feedback_delay_cycles,
                    "plant_mass_scale": plant_mass_scale,
                    "quantised": !no_quantise,
                    "smooth_corners_s": smooth_corners,
                }));
                if let Some(b) = bus_summary {
                    if let Some(r) = b.get("stop_reason").and_then(|r| r.as_str()) {
                        stopped.push(format!("{}: ended early in the safe state: {r}", kind.name()));
                    }
                    controller::report::extend(&mut summary, b);
                }
                results.push(summary);
                if let Some(p) = &trace {
                    controller::cycle::write_trace_csv(p, cycle.trace()).map_err(|e| format!("--trace {}: {e}", p.display()))?;
                }
                if plot.is_some() {
                    traces.push((kind, cycle.trace().to_vec()));
                }
            }
            if let Some(dir) = &plot {
                controller::plots::write_run_plots(dir, &traces).map_err(|e| format!("--plot {}: {e}", dir.display()))?;
            }
            if json {
                if results.len() == 1 {
                    println!("{}", results[0]);
                } else {
                    println!("{}", serde_json::Value::Array(results));
                }
            } else {
                print!("{}", controller::report::table3(&results));
                if modelled.is_some() {
                    print!("{}", controller::report::bus_table(&results));
                }
                if let Some(dir) = &plot {
                    println!("plots written to {}", dir.display());
                }
            }
            if !stopped.is_empty() {
                return Err(stopped.join("; "));
            }
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("controller: error: {e}");
            ExitCode::FAILURE
        }
    }
}
