//! `plant-emulator`: six emulated CiA 402 drives and the platform on a bus (`--bus`), and the rig
//! engineer's calculator for the platform model (statics, ik, fk).

use std::path::PathBuf;
use std::process::ExitCode;

use bridge::cli::parse_six;
use bridge::kinematics;
use bridge::Rig;
use clap::{CommandFactory, Parser, Subcommand};
use plant_emulator::PlatformDynamics;
use serde_json::json;

#[derive(Parser)]
#[command(name = "plant-emulator", version, about = "Emulated 6-SPS Stewart platform: six CiA 402 drives on a bus, and model calculations")]
struct Cli {
    /// Rig file (TOML); the paper's rig when absent.
    #[arg(long, global = true)]
    rig: Option<PathBuf>,
    /// Run the six drives on this bus: socketcan:<iface>, udp, udp:<group>:<port>, udp-lan, auto.
    #[arg(long, value_parser = bridge::cli::bus_choice)]
    bus: Option<bridge::cli::BusChoice>,
    /// Simulated time advances exactly one period (0x1006) per SYNC.
    #[arg(long)]
    lockstep: bool,
    /// Initial pose X,Y,Z,α,β,γ (default: the paper trajectory's pose at t = 0).
    #[arg(long, allow_hyphen_values = true)]
    initial_pose: Option<String>,
    #[command(flatten)]
    drives: bridge::cli::DriveArgs,
    /// Heartbeat producer time (ms).
    #[arg(long, default_value_t = 100)]
    heartbeat_ms: u16,
    #[command(flatten)]
    realtime: bridge::cli::RealTimeArgs,
    #[command(flatten)]
    telemetry: bridge::cli::TelemetryArgs,
    #[command(flatten)]
    faults: bridge::cli::FaultArgs,
    /// A drive reacts (its abort connection option 0x6007: fault by default) after this many
    /// periods without SYNC or RPDO1, at the instant the limit passed; or faults after this many
    /// periods of over-force. A controller's RPDO1 event timer 0x1400:05 replaces the RPDO1 limit.
    #[arg(long, default_value_t = 3)]
    watchdog_periods: u32,
    /// Keep running after an NMT stop of all drives (default: exit cleanly).
    #[arg(long)]
    stay: bool,
    /// Power the drives up with CiA 402's predefined mappings (RPDO1 = controlword, TPDO1 =
    /// statusword), as drives come out of the box: the controller's boot must configure them.
    #[arg(long)]
    cia402_predefined: bool,
    /// Vendor behaviours of every drive, NAME[,NAME...] (e.g. fault-at-boot,slow-sdo:25; the
    /// list is in docs/drives.md); none: the ideal drive.
    #[arg(long, value_parser = quirk_list)]
    quirks: Option<Quirks>,
    /// A drive profile file: behaviours of every drive and per node (examples in protocol/drives/).
    #[arg(long)]
    drive_profile: Option<PathBuf>,
    /// An actuator behind each drive: a preset (ideal, ballscrew-servo: rigs/actuators/) or a
    /// file; ideal (force sources with exact sensors) when absent.
    #[arg(long, value_name = "NAME|FILE")]
    actuator: Option<String>,
    /// RK4 step of the plant (s), as `controller sim --plant-step`: a lockstep run equals the sim
    /// at the same step. At most a millisecond.
    #[arg(long, default_value_t = plant_emulator::dynamics::DEFAULT_STEP_S, value_parser = plant_step)]
    plant_step: f64,
    /// The drives power up without a node id and answer only LSS (CiA 305) until a master
    /// (`controller commission`) gives them one; serials 0x1001.. unless --serials.
    #[arg(long)]
    unconfigured: bool,
    /// Each drive's serial number 0x1018:4, in leg order (default: its node id, or 0x1001..
    /// with --unconfigured), e.g. 0x1001,0x1002,...
    #[arg(long, value_parser = serial_list)]
    serials: Option<Serials>,
    /// Where a drive latches its feedback at a SYNC and applies a command on the plant's
    /// timeline: `stamp` (the frame's kernel receive stamp, like a drive latching in hardware)
    /// or `handling` (when this process's thread gets to the frame: its scheduling then enters
    /// the plant's timeline).
    #[arg(long, default_value = "stamp")]
    latch_at: plant_emulator::emulator::LatchAt,
    /// Seeds the drives' LSS answer delays (each drive answers after its own, `lss-spread`):
    /// the same seed, the same delays.
    #[arg(long, default_value_t = 0)]
    lss_answer_seed: u64,
    /// Seconds of the host check before the drives start in real time: stall probes alone
    /// measure the wake-up latency and say whether the host is fit for a 1 ms period (0: none).
    #[arg(long, default_value_t = 1.0, value_parser = bridge::cli::seconds_or_zero)]
    preflight_s: f64,
    /// Write this file (the bus, one line) once the drives are on the bus, just before they boot:
    /// what a script waits for instead of a sleep (written whole: a rename).
    #[arg(long)]
    ready_file: Option<PathBuf>,
    /// Write the drives' own run figures (stamp-to-handling spread, connection aborts) as JSON here.
    #[arg(long)]
    report_json: Option<PathBuf>,
    /// Write each SYNC's latch and the instants its commands acted on the plant (real time) to
    /// this CSV file, for `controller sim --replay-timing` (up to --timing-max-syncs SYNCs).
    #[arg(long, conflicts_with = "lockstep")]
    timing: Option<PathBuf>,
    /// Room for this many SYNCs in --timing (reserved at the start, about 100 bytes each; the
    /// default is two minutes at 1 kHz). SYNCs beyond it are counted, not recorded.
    #[arg(long, default_value_t = 120_000, requires = "timing")]
    timing_max_syncs: usize,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Clone)]
enum Command {
    /// The six leg forces that hold the platform still at a pose (actuator sizing).
    Statics {
        /// X,Y,Z,α,β,γ in m and rad.
        #[arg(long, allow_hyphen_values = true)]
        pose: String,
        #[arg(long)]
        json: bool,
    },
    /// Leg lengths, strokes and the Jacobian's condition number at a pose.
    Ik {
        #[arg(long, allow_hyphen_values = true)]
        pose: String,
        #[arg(long)]
        json: bool,
    },
    /// Write the emulated drive's EDS (its object dictionary, for CANopen tools).
    Eds {
        /// Output file (stdout when absent).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The pose for six strokes q = l − L0 (m).
    Fk {
        #[arg(long, allow_hyphen_values = true)]
        q: String,
        /// Starting guess for Newton–Raphson (the rig's home pose by default).
        #[arg(long, allow_hyphen_values = true)]
        guess: Option<String>,
        #[arg(long)]
        json: bool,
    },
}

fn fmt6(v: &nalgebra::Vector6<f64>, digits: usize) -> String {
    v.iter().map(|x| format!("{x:.digits$}")).collect::<Vec<_>>().join(", ")
}

fn check_reach(rig: &Rig, strokes: &nalgebra::Vector6<f64>) -> Result<(), String> {
    for (i, q) in strokes.iter().enumerate() {
        if *q < rig.stroke_min_m || *q > rig.stroke_max_m {
            return Err(format!(
                "out of reach: leg {} stroke {q:.4} m is outside [{}, {}] m",
                i + 1,
                rig.stroke_min_m,
                rig.stroke_max_m
            ));
        }
    }
    Ok(())
}

/// Inverse kinematics of a pose that must be inside the strokes and away from singularity.
fn reachable_legs(rig: &Rig, pose: &nalgebra::Vector6<f64>) -> Result<(kinematics::LegGeometry, f64), String> {
    let legs = kinematics::inverse_kinematics(rig, pose).map_err(|e| e.to_string())?;
    check_reach(rig, &legs.strokes)?;
    let cond = kinematics::condition_number(&kinematics::jacobian_from_geometry(&legs, pose));
    if cond > kinematics::SINGULAR_CONDITION {
        return Err(format!("singular pose: Jacobian condition number {cond:.3e}"));
    }
    Ok((legs, cond))
}

/// The first serial number of `--unconfigured` drives (the next ones count up).
const DEFAULT_FIRST_SERIAL: u32 = 0x1001;

/// `--quirks`'s list, one value (a newtype: clap's derive reads an `Option<Vec<T>>` field as
/// many values of T, which a parser returning the whole list is not).
#[derive(Clone, Debug)]
struct Quirks(Vec<plant_emulator::quirks::Quirk>);

fn quirk_list(text: &str) -> Result<Quirks, String> {
    plant_emulator::quirks::quirk_list(text).map(Quirks)
}

/// `--serials`' list, one value (as `Quirks`).
#[derive(Clone, Debug)]
struct Serials(Vec<u32>);

/// `0x1001,0x1002,...` or decimal.
fn serial_list(text: &str) -> Result<Serials, String> {
    text.split(',')
        .map(|s| {
            let s = s.trim();
            match s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
                Some(hex) => u32::from_str_radix(hex, 16),
                None => s.parse(),
            }
            .map_err(|_| format!("{s:?} is not a serial number (decimal or 0x hex)"))
        })
        .collect::<Result<Vec<_>, _>>()
        .map(Serials)
}

/// Per node, the behaviours it has (for the start-up line).
fn describe_profile(p: &plant_emulator::quirks::DriveProfile, bus: &bridge::canopen::BusConfig) -> String {
    let mut out = Vec::new();
    for n in &bus.nodes {
        let mut list: Vec<String> = p.all.iter().map(|q| q.to_string()).collect();
        list.extend(p.nodes.get(&n.get()).into_iter().flatten().map(|q| q.to_string()));
        if !list.is_empty() {
            out.push(format!("node {}: {}", n.get(), list.join(",")));
        }
    }
    out.join("; ")
}

/// The paper trajectory's first pose (X 0.1, Y 0.1, Z 2.5, α β γ 0), where the controller's reference starts.
const PAPER_START_POSE: [f64; 6] = [0.1, 0.1, 2.5, 0.0, 0.0, 0.0];

/// The emulator's default SCHED_FIFO priority: below the controller's 80.
const PRIORITY: i32 = 70;

/// What the flags say the drives are: their behaviours, serial numbers and actuators, each
/// checked before anything opens.
fn drives_of(cli: &Cli, bus_config: &bridge::canopen::BusConfig) -> Result<(plant_emulator::quirks::DriveProfile, Vec<u32>, Option<hexapod_plant::LegActuators>), String> {
    let mut quirks = match &cli.drive_profile {
        Some(path) => plant_emulator::quirks::DriveProfile::load(path).map_err(|e| e.to_string())?,
        None => Default::default(),
    };
    if let Some(list) = &cli.quirks {
        quirks = quirks.merged(plant_emulator::quirks::DriveProfile::every_drive(list.0.clone()));
    }
    let serials = cli.serials.clone().map(|s| s.0).unwrap_or_else(|| if cli.unconfigured { (0..bus_config.nodes.len() as u32).map(|k| DEFAULT_FIRST_SERIAL + k).collect() } else { Vec::new() });
    if serials.len() > bus_config.nodes.len() || (!serials.is_empty() && serials.len() != bus_config.nodes.len()) {
        return Err(format!("--serials: {} serial numbers for {} drives", serials.len(), bus_config.nodes.len()));
    }
    let nodes: Vec<u8> = bus_config.nodes.iter().map(|n| n.get()).collect();
    let actuator = quirks.actuators(&nodes, cli.actuator.as_deref())?;
    Ok((quirks, serials, actuator))
}

fn run_emulator(cli: &Cli, rig: Rig, bus: &bridge::cli::BusChoice) -> Result<(), String> {
    use plant_emulator::emulator::{Emulator, EmulatorConfig};
    let (bus_config, mapping) = cli.drives.bus()?;
    let initial_pose = match &cli.initial_pose {
        Some(p) => parse_six(p, "--initial-pose")?,
        None => nalgebra::Vector6::from(PAPER_START_POSE),
    };
    reachable_legs(&rig, &initial_pose).map_err(|e| format!("--initial-pose: {e}"))?;
    if let Some(why) = &bus.auto {
        eprintln!("plant-emulator: {why}");
    }
    let (quirks, serials, actuator) = drives_of(cli, &bus_config)?;
    let mut transport = bus.spec.open().map_err(|e| e.to_string())?;
    if let Some(f) = cli.faults.faults.clone() {
        transport = Box::new(bridge::faults::FaultyTransport::new(transport, f));
    }
    if !quirks.is_ideal() {
        eprintln!("plant-emulator: drive behaviours: {}", describe_profile(&quirks, &bus_config));
    }
    if let Some(a) = &actuator {
        // Which nodes' actuators differ from the first drive's (a profile's [node.N.actuator]).
        let differing: Vec<String> = bus_config.nodes.iter().enumerate().skip(1).filter(|(i, _)| a.leg(*i) != a.leg(0)).map(|(_, n)| n.get().to_string()).collect();
        let which = if differing.is_empty() { "the same behind every drive".to_string() } else { format!("node(s) {} differing from node {}'s", differing.join(", "), bus_config.nodes[0].get()) };
        eprintln!("plant-emulator: actuators (two-mass, {:.0} kg reflected at node {}): {which}", a.leg(0).reflected_mass_kg(), bus_config.nodes[0].get());
    }
    let stop = bridge::signals::stop_flag();
    let mut setup = bridge::timing::setup(cli.realtime.fifo_priority(if cli.lockstep { 0 } else { PRIORITY }), cli.realtime.cpu);
    for w in &setup.warnings {
        eprintln!("plant-emulator: warning: {w}");
    }
    let (keep_awake, warnings) = bridge::timing::keep_awake_if(cli.realtime.keep_awake, &mut setup);
    for w in &warnings {
        eprintln!("plant-emulator: warning: {w}");
    }
    let preflight = if cli.lockstep || cli.preflight_s == 0.0 {
        None
    } else {
        match bridge::stall_probe::preflight(cli.preflight_s, 1_000_000, setup.fifo_priority.map(|p| (p + 1).min(99))) {
            Ok(p) => {
                eprintln!("plant-emulator: {}", p.verdict());
                Some(p)
            }
            Err(e) => {
                eprintln!("plant-emulator: warning: no host check: {e}");
                None
            }
        }
    };
    let cfg = EmulatorConfig {
        rig,
        bus: bus_config,
        mapping,
        lockstep: cli.lockstep,
        initial_pose,
        heartbeat_ms: cli.heartbeat_ms,
        integrator_step_s: cli.plant_step,
        exit_on_nmt_stop: !cli.stay,
        watchdog_periods: cli.watchdog_periods,
        power_up_mapping: cli.cia402_predefined.then(plant_emulator::dictionary::cia402_predefined_mapping),
        quirks,
        serials,
        unconfigured: cli.unconfigured,
        latch_at: cli.latch_at,
        lss_answer_seed: cli.lss_answer_seed,
        actuator,
    };
    let prefix = cli.telemetry.prefix(&cfg.rig.name);
    let mut emulator = Emulator::new(cfg);
    if cli.timing.is_some() {
        emulator = emulator.record_timing(cli.timing_max_syncs);
    }
    if let Some(prefix) = prefix {
        match bridge::telemetry::TelemetryPublisher::create(&bridge::telemetry::service_names(&prefix).1) {
            Ok(p) => emulator = emulator.with_telemetry(p),
            Err(e) => eprintln!("plant-emulator: warning: no telemetry: {e}"),
        }
    }
    // Stall probes beside the drives too (one priority above them): a hold of the drives' side
    // that the controller's probes, above the controller, cannot see shows here.
    let probes = if cli.lockstep {
        Vec::new()
    } else {
        bridge::stall_probe::start_on_every_cpu(1_000_000, setup.fifo_priority.map(|p| (p + 1).min(99))).unwrap_or_else(|e| {
            eprintln!("plant-emulator: warning: no stall probes: {e}");
            Vec::new()
        })
    };
    // Ready: everything of the drives' set-up done (telemetry, stall probes), their loop next.
    eprintln!("plant-emulator: {} {} ({})", plant_emulator::READY_LINE, transport.name(), if cli.lockstep { "lockstep" } else { "real time" });
    if let Some(path) = &cli.ready_file {
        bridge::cli::write_whole(path, &format!("{}\n", transport.name())).map_err(|e| format!("--ready-file {}: {e}", path.display()))?;
    }
    let (wall_before, cpu_before) = (bridge::timing::now_ns(), bridge::timing::thread_cpu_ns());
    let report = emulator.run(transport.as_mut(), &stop).map_err(|e| e.to_string());
    // How much of a CPU the drives need: in an hour the host runs code slower, headroom goes.
    let drives_cpu_percent = 100.0 * (bridge::timing::thread_cpu_ns() - cpu_before) as f64 / (bridge::timing::now_ns() - wall_before).max(1) as f64;
    drop(keep_awake);
    eprintln!("plant-emulator: the drives' thread used {drives_cpu_percent:.0} % of a CPU");
    let probes: Vec<bridge::stall_probe::ProbeRecord> = probes.into_iter().filter_map(|p| p.finish()).collect();
    // Written whatever the run's end: the timing of a run that failed is the one to look at.
    if let Some(path) = &cli.timing {
        std::fs::write(path, bridge::loop_timing::drive_timing_csv(emulator.timing())).map_err(|e| format!("--timing {}: {e}", path.display()))?;
        if emulator.timing_dropped() > 0 {
            eprintln!("plant-emulator: warning: --timing: {} SYNCs beyond --timing-max-syncs {} were not recorded", emulator.timing_dropped(), cli.timing_max_syncs);
        }
    }
    let report = report?;
    for w in probes.iter().flat_map(|p| &p.warnings) {
        eprintln!("plant-emulator: warning: {w}");
    }
    if !probes.is_empty() {
        let longest = probes.iter().flat_map(|p| &p.stalls).max_by_key(|s| s.late_ns);
        eprintln!(
            "plant-emulator: stall probes beside the drives: {} holds over 0.5 ms{}",
            probes.iter().map(|p| p.stalls_total).sum::<u64>(),
            longest.map_or(String::new(), |s| format!(", longest {:.1} ms", s.late_ns as f64 / 1e6))
        );
    }
    if let Some(c) = transport.fault_counters() {
        eprintln!("plant-emulator: injected faults: {c:?}");
    }
    eprintln!(
        "plant-emulator: stopped after {} SYNCs, {} commands, {} SDO requests, {} faults, {} undecoded frames, {:.3} s simulated; longest SYNC handling {:.0} µs (on the CPU {:.0} µs, the plant carried {:.0} µs), RPDO handling {:.0} µs ({:.0} µs)",
        report.syncs, report.commands, report.sdo_requests, report.faults, report.undecoded.total(), report.simulated_s, report.max_sync_handling_us, report.max_sync_handling_cpu_us, report.max_sync_handling_plant_us, report.max_command_handling_us, report.max_command_handling_plant_us
    );
    if !cli.lockstep {
        let p = report.max_sync_handling_phases_us;
        eprintln!("plant-emulator: the longest SYNC handling: actuation and plant {:.0} µs, latch {:.0} µs, TPDO1 burst {:.0} µs, ground truth {:.0} µs, status {:.0} µs", p[0], p[1], p[2], p[3], p[4]);
        let l = &report.stamp_lag;
        let p = |p: &bridge::timing::Percentiles| format!("p50 {:.1} / p99 {:.1} / max {:.1} µs", p.p50.unwrap_or(0.0), p.p99.unwrap_or(0.0), p.max.unwrap_or(0.0));
        eprintln!(
            "plant-emulator: receive stamp to handling: SYNC {} ({} frames), RPDO1 {} ({}); latched and actuated at the {}; {} frames acted later than their stamp (at most {:.0} µs)",
            p(&l.sync), l.sync.count, p(&l.rpdo), l.rpdo.count,
            match cli.latch_at { plant_emulator::emulator::LatchAt::Stamp => "receive stamps", plant_emulator::emulator::LatchAt::Handling => "handling instants" },
            l.behind_plant, l.max_behind_plant_us
        );
        if let Some(path) = &cli.report_json {
            let text = serde_json::to_string_pretty(&json!({ "realtime": setup, "drives_cpu_percent": drives_cpu_percent, "latch_at": format!("{:?}", cli.latch_at).to_lowercase(), "preflight": preflight, "stamp_lag_us": l, "probes": probes.iter().map(bridge::stall_probe::ProbeRecord::figures).collect::<Vec<_>>(), "probe_stalls": probes.iter().flat_map(|p| p.stalls.iter().rev().take(1000).map(move |st| json!({ "cpu": p.cpu, "at_ns": st.at_ns, "late_ns": st.late_ns }))).collect::<Vec<_>>(), "probe_slow": probes.iter().flat_map(|p| p.slow.iter().rev().take(1000).map(move |w| json!({ "cpu": p.cpu, "at_ns": w.at_ns, "took_ns": w.took_ns, "fastest_ns": w.fastest_ns }))).collect::<Vec<_>>(), "connection_aborts": report.connection_aborts, "max_command_gap_us": report.max_command_gap_us, "faults": report.faults, "syncs": report.syncs })).map_err(|e| e.to_string())?;
            std::fs::write(path, text).map_err(|e| format!("--report-json {}: {e}", path.display()))?;
        }
    }
    Ok(())
}

fn run(cli: Cli) -> Result<(), String> {
    let rig = Rig::load_or_paper(cli.rig.as_deref()).map_err(|e| e.to_string())?;
    let Some(command) = cli.command.clone() else {
        return match cli.bus.clone() {
            Some(bus) => run_emulator(&cli, rig, &bus),
            None => Err("nothing to do: give --bus SPEC to run the drives, or a command (statics, ik, fk; see --help)".into()),
        };
    };
    match command {
        Command::Eds { out } => {
            let text = plant_emulator::dictionary::default_eds();
            match out {
                Some(p) => std::fs::write(&p, text).map_err(|e| format!("--out {}: {e}", p.display()))?,
                None => print!("{text}"),
            }
        }
        Command::Statics { pose, json } => {
            let pose = parse_six(&pose, "--pose")?;
            let (_, cond) = reachable_legs(&rig, &pose)?;
            let forces = PlatformDynamics::new(rig.clone()).holding_forces(&pose).map_err(|e| e.to_string())?;
            if json {
                println!("{}", json!({ "pose": pose.as_slice(), "forces_n": forces.as_slice(), "jacobian_condition": cond }));
            } else {
                println!("holding forces (N): {}", fmt6(&forces, 1));
                let over = forces.iter().any(|f| f.abs() > rig.rated_force_n);
                println!(
                    "largest {:.1} N; rated {} N, maximum {} N{}",
                    forces.amax(),
                    rig.rated_force_n,
                    rig.max_force_n,
                    if over { " (above rated)" } else { "" }
                );
            }
        }
        Command::Ik { pose, json } => {
            let pose = parse_six(&pose, "--pose")?;
            let (legs, cond) = reachable_legs(&rig, &pose)?;
            if json {
                println!(
                    "{}",
                    json!({ "pose": pose.as_slice(), "leg_lengths_m": legs.lengths.as_slice(),
                            "q_m": legs.strokes.as_slice(), "jacobian_condition": cond })
                );
            } else {
                println!("leg lengths l (m): {}", fmt6(&legs.lengths, 6));
                println!("strokes q = l - L0 (m): {}", fmt6(&legs.strokes, 6));
                println!("Jacobian condition number: {cond:.2}");
            }
        }
        Command::Fk { q, guess, json } => {
            let strokes = parse_six(&q, "--q")?;
            check_reach(&rig, &strokes)?;
            let guess = match guess {
                Some(g) => parse_six(&g, "--guess")?,
                None => rig.home_pose,
            };
            let pose = kinematics::forward_kinematics(&rig, &strokes, &guess).map_err(|e| e.to_string())?;
            if json {
                println!("{}", json!({ "q_m": strokes.as_slice(), "pose": pose.as_slice() }));
            } else {
                println!("pose X,Y,Z (m), α,β,γ (rad): {}", fmt6(&pose, 9));
            }
        }
    }
    Ok(())
}

/// The flags of running the drives belong to that alone: beside a calculation (statics, ik, fk,
/// eds) one is refused with clap's usage error, not ignored. `--rig` (global) serves both.
fn refuse_drive_flags_beside_a_command(matches: &clap::ArgMatches) {
    let Some((command, _)) = matches.subcommand() else { return };
    let mut cli = Cli::command();
    let given = cli.get_arguments().filter(|a| !a.is_global_set()).map(|a| a.get_id().to_string()).find(|id| matches.value_source(id) == Some(clap::parser::ValueSource::CommandLine));
    if let Some(id) = given {
        let flag = format!("--{}", id.replace('_', "-"));
        cli.error(clap::error::ErrorKind::ArgumentConflict, format!("{flag} runs the drives; `{command}` is a calculation and takes no {flag}")).exit();
    }
}

fn main() -> ExitCode {
    let Some(cli) = bridge::cli::parse_command_line::<Cli>(refuse_drive_flags_beside_a_command) else { return ExitCode::SUCCESS };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("plant-emulator: error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// clap value parser for `--plant-step`: a positive step of at most 1 ms (a drive's period is no
/// shorter on the rigs this emulates).
fn plant_step(text: &str) -> Result<f64, String> {
    let v = bridge::cli::positive_number(text)?;
    if v > 1e-3 {
        return Err(format!("{v} s is longer than 1 ms"));
    }
    Ok(v)
}
