//! `controller sim`: the offline closed loop at 1 kHz against the simulated plant (the paper's
//! section 4), or with `--bus-model` the whole protocol stack on a modelled CAN bus in virtual
//! time.

use std::path::PathBuf;

use bridge::bus_model::TxOrder;
use bridge::faults::FaultSpec;
use bridge::latency_model::LatencyModel;
use bridge::Rig;
use controller::bus_port::{ModelledControllerLatency, RunOptions};
use controller::cycle::{ControlCycle, CycleRecord};
use controller::gains::Gains;
use controller::laws::Law;
use controller_cli::modelled_run::{self, ModelledRig};
use controller::replay::{self, JitterSource, ReplayTiming};
use controller::sim::{self, SimOptions, MAX_FEEDBACK_DELAY_CYCLES, PLANT_MASS_SCALE_RANGE};
use controller::summary::{BusLoopSummary, ErrorStateChange, ModelledBusSummary, NodeCount, ReplayConditions, RunSummary, SimConditions};
use controller::trajectory::PaperTrajectory;

use super::{check_record_memory, latency_us, usage, Failure, Laws, Outcome};

fn feedback_delay(text: &str) -> Result<f64, String> {
    bridge::cli::number_in(0.0, MAX_FEEDBACK_DELAY_CYCLES as f64, " periods")(text)
}

fn mass_scale(text: &str) -> Result<f64, String> {
    bridge::cli::number_in(PLANT_MASS_SCALE_RANGE.0, PLANT_MASS_SCALE_RANGE.1, "")(text)
}

/// Highest --bit-error-rate accepted (per bit): beyond it hardly a frame gets through.
const MAX_BIT_ERROR_RATE: f64 = 0.01;

fn bit_error_rate(text: &str) -> Result<f64, String> {
    bridge::cli::number_in(0.0, MAX_BIT_ERROR_RATE, " per bit")(text)
}

#[derive(clap::Args)]
pub struct Args {
    /// Replay a run of a `controller campaign --out DIR`: its rows (every law of the campaign)
    /// printed as DIR/runs.csv has them.
    #[arg(long, value_name = "DIR", requires = "run", conflicts_with_all = ["law", "duration", "rate", "rig", "gains", "feedback_delay_cycles", "plant_mass_scale", "actuator", "bus_model", "replay_timing"])]
    campaign: Option<PathBuf>,
    /// The run to replay (0-based, the `run` column of runs.csv).
    #[arg(long, requires = "campaign")]
    run: Option<u64>,
    /// ftsm, ftsm-dc, asstc, pid, or all.
    #[arg(long, default_value = "ftsm", value_parser = super::laws_or_all)]
    law: Laws,
    #[arg(long, default_value_t = 6.0, value_parser = bridge::cli::seconds_value)]
    duration: f64,
    /// Control rate (Hz).
    #[arg(long, default_value_t = 1000.0, value_parser = bridge::cli::rate_hz)]
    rate: f64,
    /// Rig file (TOML); the paper's rig when absent.
    #[arg(long)]
    rig: Option<PathBuf>,
    /// Gains file (TOML); Table 2 when absent.
    #[arg(long)]
    gains: Option<PathBuf>,
    /// Feedback reaches the law this many periods late (fractions allowed: 0.3).
    #[arg(long, default_value_t = 0.0, value_parser = feedback_delay, conflicts_with = "bus_model")]
    feedback_delay_cycles: f64,
    #[command(flatten)]
    replay: ReplayArgs,
    /// Do not quantise feedback and forces as the PDOs do.
    #[arg(long, conflicts_with = "bus_model")]
    no_quantise: bool,
    /// Scale the plant's masses and inertias (platform and legs) by this; the laws' model keeps the rig's.
    #[arg(long, default_value_t = 1.0, value_parser = mass_scale)]
    plant_mass_scale: f64,
    /// Blend the trajectory's corners over this many seconds (sharp corners when absent).
    #[arg(long, value_parser = bridge::cli::positive_number)]
    smooth_corners: Option<f64>,
    /// An actuator behind each drive: a preset (ideal, ballscrew-servo: rigs/actuators/) or a
    /// file; ideal (force sources with exact sensors) when absent.
    #[arg(long, value_name = "NAME|FILE", conflicts_with = "replay_timing")]
    actuator: Option<String>,
    /// RK4 step of the plant (s); two per 1 ms period by default.
    #[arg(long, default_value_t = hexapod_plant::dynamics::DEFAULT_STEP_S, value_parser = bridge::cli::positive_number)]
    plant_step: f64,
    #[command(flatten)]
    out: super::OutputArgs,
    /// With --live: play the run to the viewers at this many times real time (1 when absent:
    /// as a rig would run it). The sim computes the run first, then serves it.
    #[arg(long, requires = "live", value_parser = bridge::cli::number_in(0.01, 100.0, ""))]
    pace: Option<f64>,
    #[command(flatten)]
    bus: ModelledBusArgs,
}

/// `controller sim --replay-timing`: a real-time run's timing, replayed offline.
#[derive(clap::Args)]
struct ReplayArgs {
    /// Replay the timing a `controller run --timing FILE` recorded: latch, actuation and the age
    /// told to the law, cycle by cycle.
    #[arg(long, conflicts_with_all = ["bus_model", "feedback_delay_cycles", "plant_mass_scale"])]
    replay_timing: Option<PathBuf>,
    /// The drives' latch and actuation instants of the same run (`plant-emulator --timing FILE`);
    /// without it the latch is the SYNC's send and the commands act when sent.
    #[arg(long, requires = "replay_timing")]
    drive_timing: Option<PathBuf>,
    /// Take these jitter sources out of the replay (comma-separated): told-age, age-error,
    /// latch, actuation, resolution, misses.
    #[arg(long, requires = "replay_timing", value_delimiter = ',', value_parser = JitterSource::parse)]
    replay_remove: Vec<JitterSource>,
}

/// The replayed timing, with the removed sources taken out.
fn replay_timing(a: &ReplayArgs) -> Result<Option<(ReplayTiming, ReplayConditions)>, Failure> {
    let Some(path) = &a.replay_timing else { return Ok(None) };
    let read = |flag: &str, p: &PathBuf| std::fs::read_to_string(p).map_err(|e| format!("{flag} {}: {e}", p.display()));
    let controller = bridge::loop_timing::ControllerTimingRecord::parse(&read("--replay-timing", path)?).map_err(|e| format!("--replay-timing {}: {e}", path.display()))?;
    let drives = match &a.drive_timing {
        Some(p) => Some(bridge::loop_timing::parse_drive_timing(&read("--drive-timing", p)?).map_err(|e| format!("--drive-timing {}: {e}", p.display()))?),
        None => None,
    };
    let timing = ReplayTiming::join(&controller, drives.as_deref()).map_err(|e| format!("--replay-timing {}: {e}", path.display()))?.without(&a.replay_remove);
    let conditions = ReplayConditions {
        timing_file: path.display().to_string(),
        drive_timing_file: a.drive_timing.as_ref().map(|p| p.display().to_string()),
        removed: a.replay_remove.iter().map(|s| s.name().to_string()).collect(),
        mean_told_age_s: timing.mean_told_age_s(),
        mean_true_age_s: timing.mean_true_age_s(),
    };
    Ok(Some((timing, conditions)))
}

/// `controller sim --bus-model`: the whole protocol stack on a modelled CAN bus, in virtual time.
#[derive(clap::Args)]
struct ModelledBusArgs {
    /// classic:<bitrate>, fd:<nominal>:<data> or two-bus:classic:<bitrate> (none: no bus at all).
    #[arg(long)]
    bus_model: Option<String>,
    /// Write every frame in candump's log format, stamped with its end of EOF (one law only).
    #[arg(long, requires = "bus_model")]
    bus_log: Option<PathBuf>,
    /// Write every frame as a pcap capture for Wireshark (SocketCAN link type, ns stamps at the
    /// end of EOF in virtual time; one law only).
    #[arg(long, requires = "bus_model")]
    bus_pcap: Option<PathBuf>,
    /// Write one row per frame: bus,queued_s,start_s,end_s,id,dlc,data,bits,node,fd,brs (one law only).
    #[arg(long, requires = "bus_model")]
    bus_csv: Option<PathBuf>,
    /// Draw one cycle's frames as a Gantt chart (bus-cycle-K.svg and .png) in this directory.
    #[arg(long, requires = "bus_model")]
    bus_gantt: Option<PathBuf>,
    /// The cycle --bus-gantt draws.
    #[arg(long, default_value_t = 1000)]
    gantt_cycle: u64,
    /// Feedback deadline as a fraction of the period after t_k.
    #[arg(long, default_value_t = 0.8, value_parser = bridge::cli::fraction_below_one)]
    feedback_deadline: f64,
    /// Consecutive cycles a drive's feedback may be missing before the safe stop.
    #[arg(long, default_value_t = 3)]
    max_missed: u32,
    /// The controller's wake-up latency (µs): its SYNC is queued this long after t_k.
    #[arg(long, default_value_t = 50.0, value_parser = latency_us)]
    wakeup_us: f64,
    /// The controller's compute time (µs): from the feedback in to the RPDO1s queued.
    #[arg(long, default_value_t = 10.0, value_parser = latency_us)]
    compute_us: f64,
    /// Draw the controller's wake-up latency and compute time from a recorded run's latency.hlog
    /// (`controller run --report DIR`), instead of --wakeup-us and --compute-us.
    #[arg(long)]
    timing_hlog: Option<PathBuf>,
    /// Seed of the draws from --timing-hlog.
    #[arg(long, default_value_t = 1)]
    timing_seed: u64,
    /// A drive's response latency (µs): from the end of a frame (SYNC) to its answer (TPDO1) queued.
    #[arg(long, default_value_t = 50.0, value_parser = latency_us)]
    drive_latency_us: f64,
    /// Frames a node's transmit queue holds; a send to a full queue fails.
    #[arg(long, default_value_t = 32, value_parser = clap::value_parser!(u64).range(1..=4096))]
    tx_queue: u64,
    /// How a drive's transmit queue orders its frames: by-id (priority mailboxes) or fifo.
    #[arg(long, value_enum, default_value_t = DriveTxOrder::ById)]
    drive_tx_order: DriveTxOrder,
    #[command(flatten)]
    faults: bridge::cli::FaultArgs,
    /// Each bit on the wire is hit with this probability (error frame, retransmission, error counters).
    #[arg(long, default_value_t = 0.0, value_parser = bit_error_rate)]
    bit_error_rate: f64,
    /// Seed of the bit errors.
    #[arg(long, default_value_t = 1)]
    bit_error_seed: u64,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum DriveTxOrder {
    /// Priority mailboxes: the lowest identifier first.
    ById,
    /// First in, first out.
    Fifo,
}

/// What `sim --bus-model` needs besides the law: checked before anything runs.
struct ModelledSetup {
    spec: String,
    rig: ModelledRig,
    opts: RunOptions,
}

fn modelled_setup(a: &ModelledBusArgs, spec: &str, plant_step: f64, start_pose: nalgebra::Vector6<f64>, faults: Option<FaultSpec>) -> Result<ModelledSetup, Failure> {
    let profile = bridge::bus_timeline::BusProfile::parse(spec).map_err(|e| Failure::Usage(e.to_string()))?;
    let controller = match &a.timing_hlog {
        Some(path) => {
            let log = std::fs::read(path).map_err(|e| format!("--timing-hlog {}: {e}", path.display()))?;
            let draw = |tag: &str, seed: u64| -> Result<LatencyModel, String> {
                let h = bridge::latency_model::histogram_from_hlog(&log, tag).map_err(|e| format!("--timing-hlog {}: {e}", path.display()))?;
                LatencyModel::recorded(&h, seed).map_err(|e| format!("--timing-hlog {}: {tag}: {e}", path.display()))
            };
            ModelledControllerLatency { wakeup: draw("wakeup", a.timing_seed)?, compute: draw("compute", a.timing_seed.wrapping_add(1))? }
        }
        None => ModelledControllerLatency { wakeup: LatencyModel::fixed_s(a.wakeup_us * 1e-6), compute: LatencyModel::fixed_s(a.compute_us * 1e-6) },
    };
    let rig = ModelledRig {
        drive_response: LatencyModel::fixed_s(a.drive_latency_us * 1e-6),
        integrator_step_s: plant_step,
        tx_queue_frames: a.tx_queue as usize,
        drive_tx_order: match a.drive_tx_order {
            DriveTxOrder::ById => TxOrder::ByIdentifier,
            DriveTxOrder::Fifo => TxOrder::Fifo,
        },
        keep_frames: a.bus_log.is_some() || a.bus_pcap.is_some() || a.bus_csv.is_some() || a.bus_gantt.is_some(),
        faults,
        bit_errors: (a.bit_error_rate > 0.0).then_some(bridge::bus_model::BitErrors { per_bit: a.bit_error_rate, seed: a.bit_error_seed }),
        ..ModelledRig::defaults(profile, start_pose)
    };
    let opts = RunOptions { feedback_deadline_fraction: a.feedback_deadline, max_missed_cycles: a.max_missed, modelled_controller: Some(controller), ..RunOptions::default() };
    Ok(ModelledSetup { spec: spec.to_string(), rig, opts })
}

/// What a run leaves for its MCAP recording beyond the trace: cycle 0's instant (ns), the plant's
/// truth and the frames, on the run's clock.
#[derive(Default)]
struct Recorded {
    t0_ns: u64,
    ground_truth: Vec<(u64, bridge::telemetry::PlantSample)>,
    frames: Vec<(u64, bridge::frame::Frame)>,
    /// Through actuators: each period's mean delivered forces.
    delivered: Option<Vec<nalgebra::Vector6<f64>>>,
}

/// One law's run on the modelled bus: the summary's bus parts, with the bus files written.
fn on_modelled_bus(setup: &ModelledSetup, a: &ModelledBusArgs, rig: &Rig, cycle: &mut ControlCycle, cycles: u64) -> Result<(u64, BusLoopSummary, ModelledBusSummary, Recorded), String> {
    let run = modelled_run::run_modelled(rig, &setup.rig, cycle, &setup.opts, cycles, &mut |_| {}).map_err(|e| e.to_string())?;
    let out = &run.outcome;
    let modelled = ModelledBusSummary {
        bus_model: setup.spec.clone(),
        bus_load: run.cyclic_load.iter().copied().fold(0.0, f64::max),
        bus_load_per_bus: run.cyclic_load.clone(),
        frames_per_bus: run.counters.frames.clone(),
        missed_feedback_by_node: setup.rig.bus.nodes.iter().zip(out.counts.missed_feedback_by_leg).map(|(n, missed)| NodeCount { node: n.get(), missed }).collect(),
        feedback_deadline: setup.opts.feedback_deadline_fraction,
        startup_s: run.startup_s,
        drive_faults: run.emulator.faults,
        drive_error: run.emulator_error.clone(),
        drive_queue_full: run.counters.agent_queue_full,
        bit_errors: run.counters.bit_errors.clone(),
        error_states: run.counters.error_states.iter().map(|&(bus, node, state, t_s)| ErrorStateChange { bus, node, state, t_s }).collect(),
    };
    if let Some(p) = &a.bus_log {
        std::fs::write(p, bridge::bus_timeline::candump_log(&run.frames)).map_err(|e| format!("--bus-log {}: {e}", p.display()))?;
    }
    if let Some(p) = &a.bus_pcap {
        std::fs::write(p, bridge::bus_timeline::pcap(&run.frames)).map_err(|e| format!("--bus-pcap {}: {e}", p.display()))?;
    }
    if let Some(p) = &a.bus_csv {
        std::fs::write(p, bridge::bus_timeline::frames_csv(&run.frames)).map_err(|e| format!("--bus-csv {}: {e}", p.display()))?;
    }
    if let Some(dir) = &a.bus_gantt {
        let k = a.gantt_cycle.min(out.cycles_run.saturating_sub(1));
        let gantt = modelled_run::cycle_gantt(&run, k, cycle.period_s, setup.opts.feedback_deadline_fraction);
        hil_report::plot::write_gantt(dir, &format!("bus-cycle-{k}"), &gantt).map_err(|e| format!("--bus-gantt {}: {e}", dir.display()))?;
    }
    let recorded = Recorded { t0_ns: (run.first_cycle_s * 1e9).round() as u64, ground_truth: run.ground_truth.clone(), frames: bridge::bus_timeline::delivered(&run.frames), delivered: None };
    Ok((out.cycles_run, BusLoopSummary::of(out, run.undecoded.total(), run.injected, run.shutdown_errors.clone()), modelled, recorded))
}

pub fn main(a: Args) -> Outcome {
    if let (Some(dir), Some(run)) = (&a.campaign, a.run) {
        return super::campaign::replay(dir, run, None);
    }
    let kinds = a.law.0;
    let one_law_only = [("--trace", a.out.trace.is_some()), ("--mcap", a.out.mcap.is_some()), ("--live", a.out.live.is_some()), ("--bus-log", a.bus.bus_log.is_some()), ("--bus-pcap", a.bus.bus_pcap.is_some()), ("--bus-csv", a.bus.bus_csv.is_some()), ("--bus-gantt", a.bus.bus_gantt.is_some())];
    if let Some((flag, _)) = one_law_only.iter().find(|(_, given)| *given).filter(|_| kinds.len() != 1) {
        return Err(usage(flag, "give one law, not all"));
    }
    if a.bus.bus_model.is_some() && a.plant_mass_scale != 1.0 {
        return Err(usage("--plant-mass-scale", "not with --bus-model (the emulated drives' plant is the rig's)"));
    }
    let rig = Rig::load_or_paper(a.rig.as_deref()).map_err(|e| e.to_string())?;
    let gains = Gains::load_or_paper(a.gains.as_deref()).map_err(|e| e.to_string())?;
    let period = 1.0 / a.rate;
    if a.plant_step > period {
        return Err(usage("--plant-step", format!("{} s is longer than the period {period} s", a.plant_step)));
    }
    let cycles = (a.duration / period).round() as u64;
    if let Some(flag) = a.out.recording_flag() {
        check_record_memory(flag, cycles, std::mem::size_of::<CycleRecord>())?;
    }
    let actuator = hexapod_plant::actuator_flag(a.actuator.as_deref())?;
    let live = a.out.live_addr()?;
    // The run's channels: a file, a live view, or both.
    let channels = a.out.mcap.is_some() || live.is_some();
    let options = SimOptions { integrator_step_s: a.plant_step, feedback_delay_cycles: a.feedback_delay_cycles, feedback_jitter_cycles: 0.0, quantise: !a.no_quantise, plant_mass_scale: a.plant_mass_scale, quantise_forces: !a.replay.replay_remove.contains(&JitterSource::Resolution), record_ground_truth: channels, actuator, sensor: Default::default(), payload: Default::default() };
    let replay = replay_timing(&a.replay)?;
    let modelled = match &a.bus.bus_model {
        Some(spec) => {
            let mut setup = modelled_setup(&a.bus, spec, a.plant_step, PaperTrajectory::new(a.smooth_corners).pose(0.0).pose, a.bus.faults.faults.clone())?;
            setup.rig.keep_frames |= channels;
            setup.rig.record_ground_truth = channels;
            setup.rig.actuator = actuator;
            Some(setup)
        }
        None => None,
    };
    let conditions = SimConditions { feedback_delay_cycles: a.feedback_delay_cycles, plant_mass_scale: a.plant_mass_scale, quantised: !a.no_quantise, smooth_corners_s: a.smooth_corners, replay: replay.as_ref().map(|(_, c)| c.clone()), actuator: a.actuator.clone().filter(|_| actuator.is_some()) };
    let mut results = Vec::new();
    let mut traces = Vec::new();
    for kind in kinds {
        let mut cycle = ControlCycle::new(rig.clone(), Law::new(kind, &gains, &rig), PaperTrajectory::new(a.smooth_corners), period, a.out.after);
        if a.out.recording_flag().is_some() {
            cycle = cycle.with_trace(cycles as usize);
        }
        cycle.check_run(cycles).map_err(|e| e.to_string())?;
        let (summary, recorded) = match &modelled {
            Some(setup) => {
                let (cycles_run, bus_loop, bus, recorded) = on_modelled_bus(setup, &a.bus, &rig, &mut cycle, cycles).map_err(|e| format!("{}: {e}", kind.name()))?;
                (RunSummary { conditions: Some(conditions.clone()), bus_loop: Some(bus_loop), modelled: Some(bus), ..RunSummary::new(kind.name(), a.duration, a.rate, cycles_run, &cycle.metrics) }, recorded)
            }
            None => {
                // A drive that tripped ends its law's run in the safe state: a result, as on the bus.
                let (ground_truth, delivered, stopped, at_limit) = match &replay {
                    Some((timing, _)) => replay::run(&mut cycle, options, timing.clone(), cycles).map(|_| (Vec::new(), None, None, None)).map_err(|e| e.to_string()),
                    None => sim::run_to_stop(&mut cycle, options, cycles).map(|(plant, stopped)| (plant.ground_truth().to_vec(), options.actuator.map(|_| plant.delivered_forces().to_vec()), stopped, plant.time_at_force_limit_s())).map_err(|e| e.to_string()),
                }
                .map_err(|e| format!("{}: {e}", kind.name()))?;
                let ran = stopped.as_ref().map_or(cycles, |(t_s, _)| (t_s * a.rate).round() as u64);
                let summary = RunSummary { conditions: Some(conditions.clone()), sim_stop_reason: stopped.map(|(t_s, stop)| format!("at t = {t_s:.3} s: {stop}")), time_at_force_limit_s: at_limit, ..RunSummary::new(kind.name(), a.duration, a.rate, ran, &cycle.metrics) };
                (summary, Recorded { ground_truth, delivered, ..Recorded::default() })
            }
        };
        // The trace and the recording are written side by side (two files, two cores).
        std::thread::scope(|scope| {
            let trace = a.out.trace.as_ref().map(|p| scope.spawn(|| controller::cycle::write_trace_csv(p, cycle.trace(), recorded.delivered.as_deref()).map_err(|e| format!("--trace {}: {e}", p.display()))));
            if channels {
                let bus = modelled.as_ref().map_or_else(bridge::canopen::BusConfig::default_six, |m| m.rig.bus.clone());
                let recording = controller::recording::RunRecording { cycle: &cycle, samples: None, t0_ns: recorded.t0_ns, ground_truth: &recorded.ground_truth, frames: &recorded.frames, bus: &bus, summary: &summary, latency: None };
                let outputs = hil_report::recording::Outputs { mcap: a.out.mcap.as_deref(), live };
                let pacing = live.map(|_| controller::recording::Pacing { pace: a.pace.unwrap_or(1.0), wait_for_viewer: a.out.live_wait.map(std::time::Duration::from_secs_f64) });
                let announce = |server: &hil_report::live::LiveServer| eprintln!("{}", server.announce());
                controller::recording::write_run(&outputs, &recording, pacing, announce).map_err(|e| e.to_string())?;
            }
            trace.map_or(Ok(()), |t| t.join().unwrap_or_else(|_| Err("--trace: the writer panicked".into())))
        })?;
        results.push(summary);
        if a.out.plot.is_some() {
            traces.push((kind, cycle.trace().to_vec()));
        }
    }
    if let Some(dir) = &a.out.plot {
        controller::plots::write_run_plots(dir, &traces).map_err(|e| format!("--plot {}: {e}", dir.display()))?;
    }
    if a.out.json {
        let text = if results.len() == 1 { serde_json::to_string(&results[0]) } else { serde_json::to_string(&results) };
        println!("{}", text.map_err(|e| e.to_string())?);
    } else {
        print!("{}", controller::report::table3(&results));
        if modelled.is_some() {
            print!("{}", controller::report::bus_table(&results));
        }
        if let Some((_, c)) = &replay {
            let removed = if c.removed.is_empty() { "nothing".to_string() } else { c.removed.join(", ") };
            println!("replayed {} (age told: mean {:.0} µs; true lag behind the latch: mean {:.0} µs; taken out: {removed})", c.timing_file, c.mean_told_age_s * 1e6, c.mean_true_age_s * 1e6);
            for s in &results {
                println!("{}: mean force step {:.0} N/cycle", s.law, s.tracking.mean_abs_force_step_n.unwrap_or(f64::NAN));
            }
        }
        if let Some(dir) = &a.out.plot {
            println!("plots written to {dir}", dir = dir.display());
        }
    }
    let stopped: Vec<String> = results.iter().filter_map(|s| s.stop_reason().map(|r| format!("{}: ended early in the safe state: {r}", s.law))).collect();
    if !stopped.is_empty() {
        return Err(Failure::Run(stopped.join("; ")));
    }
    Ok(())
}
