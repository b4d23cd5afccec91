//! Drives as they are in the field: every vendor behaviour of the emulated drives
//! (`plant_emulator::quirks`) against the controller's boot, 200 cycles of the paper's law and
//! the safe stop, on the modelled bus in virtual time (deterministic: no attempt is repeated and
//! no host stall decides an outcome). Each case either runs and ends in the safe state, or is
//! refused before anything moves with an error naming the drive, the object and the remedy —
//! and then, where a bus-file field is the remedy, runs with that field set.
//!
//! The drives power up with CiA 402's predefined mappings, as they come out of the box, so the
//! boot remaps every PDO (where the remapping rules differ between vendors).

use bridge::bus_file::BusSetup;
use bridge::bus_timeline::BusProfile;
use bridge::canopen::{BusConfig, NmtState, PdoMapping};
use bridge::cia402::State;
use bridge::Rig;
use controller::bus_port::RunOptions;
use controller::cycle::ControlCycle;
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use controller_cli::modelled_run::{run_modelled, ModelledOutcome, ModelledRig, ModelledRunError};
use hil_tests::paper_start_pose;
use plant_emulator::emulator::EmulatorReport;
use plant_emulator::quirks::{parse_list, DriveProfile, QUIRKS};

const CYCLES: u64 = 200;

/// What a case must end in.
enum Expect {
    /// 200 cycles, then every drive in the safe state.
    Runs,
    /// Refused at boot, the error holding each of these; no leg ever released.
    Refused(&'static [&'static str]),
}

struct Case {
    quirks: &'static str,
    /// TOML lines added to the default bus file's `[drive]` (or `[bus]` when they start with `bus.`).
    bus_file: &'static [&'static str],
    expect: Expect,
}

const fn runs(quirks: &'static str, bus_file: &'static [&'static str]) -> Case {
    Case { quirks, bus_file, expect: Expect::Runs }
}

const fn refused(quirks: &'static str, bus_file: &'static [&'static str], says: &'static [&'static str]) -> Case {
    Case { quirks, bus_file, expect: Expect::Refused(says) }
}

/// Every behaviour at least once; where the default bus file cannot cope, the refusal and then
/// the run with the field it names.
const CASES: &[Case] = &[
    runs("", &[]),
    runs("fault-at-boot", &[]),
    runs("fault-at-boot,fault-reset-delay:300", &[]),
    refused("fault-at-boot,fault-reset-delay:5000", &[], &["node 1", "still in Fault after 3 fault reset", "0x603F 0x3220 (DC link under-voltage)", "fault_reset_timeout_ms"]),
    runs("fault-at-boot,fault-reset-delay:5000", &["fault_reset_timeout_ms = 6000"]),
    runs("quick-stop-option:0", &[]),
    runs("quick-stop-option:2", &[]),
    runs("quick-stop-option:5", &[]),
    runs("slow-mode-switch:3000", &[]),
    // Every drive is slow: the one whose poll first finds its deadline passed is named, and
    // which that is depends on the boot-ups' order on the bus.
    refused("slow-mode-switch:8000", &[], &["0x6061 is -1", "raise mode_switch_timeout_ms for node "]),
    runs("slow-mode-switch:8000", &["mode_switch_timeout_ms = 10000"]),
    runs("halt-blocks-mode-change", &[]),
    runs("mode-before-enable", &[]),
    runs("count-zero-first", &[]),
    refused("fixed-tpdo-mapping", &[], &["node 1", "TPDO1 mapping 0x1a00 is fixed", "set pdo.tpdo1 to the drive's mapping"]),
    runs("slow-sdo:25", &[]),
    refused("slow-sdo:400", &[], &["node 1", "no answer within 300 ms", "raise sdo_timeout_ms"]),
    runs("slow-sdo:400", &["sdo_timeout_ms = 600"]),
    refused("identity-revision:0x20000", &["revision = 0x10000"], &["node 1", "0x1018:3 (revision) is 0x20000", "set revision = 0x20000"]),
    runs("identity-revision:0x20000", &["revision = 0x20000"]),
    runs("late-boot:1500", &[]),
    refused("late-boot:8000", &[], &["node(s) 1, 2, 3, 4, 5, 6", "bus.boot_timeout_ms"]),
    runs("late-boot:8000", &["bus.boot_timeout_ms = 10000"]),
    runs("no-boot-up", &[]),
    runs("slow-reset:400", &[]),
    // Every drive has it: which is refused first depends on their boot-ups' order on the bus.
    refused("guarding-only", &[], &["0x1017 absent", "set supervision = \"guarding\" for node "]),
    runs("guarding-only", &["supervision = \"guarding\""]),
    runs("guarding-only,no-boot-up", &["supervision = \"guarding\"", "guard_time_ms = 50", "life_time_factor = 4"]),
    runs("", &["supervision = \"guarding\""]),
    runs("sync-alarm:2", &[]),
    runs("rpdo-on-receipt", &[]),
    runs("rpdo-on-receipt", &["bus.rpdo1_transmission = 1"]),
    runs("lss-spread:0", &[]),
    // Several at once, as a real drive has them.
    runs("fault-at-boot,fault-reset-delay:200,quick-stop-option:2,slow-mode-switch:1500,halt-blocks-mode-change,mode-before-enable,count-zero-first,slow-sdo:20,no-boot-up,sync-alarm:2", &[]),
];

/// The default bus file with the case's fields.
fn bus_file(lines: &[&str]) -> BusSetup {
    let mut text = bridge::bus_file::DEFAULT_BUS_TOML.to_string();
    for line in lines {
        text = match line.strip_prefix("bus.") {
            Some("rpdo1_transmission = 1") => text.replacen("rpdo1_transmission = 255", "rpdo1_transmission = 1", 1),
            Some(l) => text.replacen("\n[bus]\n", &format!("\n[bus]\n{l}\n"), 1),
            None => text.replacen("\n[drive]", &format!("\n[drive]\n{line}"), 1),
        };
    }
    BusSetup::from_toml_str(&text, "case.toml").unwrap_or_else(|e| panic!("{lines:?}: {e}"))
}

fn run(case: &Case) -> Result<ModelledOutcome, ModelledRunError> {
    let setup = bus_file(case.bus_file);
    let rig = ModelledRig {
        quirks: DriveProfile::every_drive(parse_list(case.quirks).unwrap()),
        power_up_mapping: Some(plant_emulator::dictionary::cia402_predefined_mapping()),
        bus: BusConfig::default_six(),
        mapping: PdoMapping::default(),
        setup: Some(setup.clone()),
        ..ModelledRig::defaults(BusProfile::parse("fd:1000000:5000000").unwrap(), paper_start_pose())
    };
    let opts = RunOptions { commands_act_at_sync: setup.transmission.rpdo1 <= 240, ..RunOptions::default() };
    let mut cycle = ControlCycle::new(Rig::paper(), Law::new(LawKind::Ftsm, &Gains::paper(), &Rig::paper()), controller::trajectory::PaperTrajectory::new(None), 1e-3, 1.0);
    run_modelled(&Rig::paper(), &rig, &mut cycle, &opts, CYCLES, &mut |_| {})
}

/// Every drive braked, none in a state that applies force, every node stopped by NMT.
fn in_safe_state(e: &EmulatorReport) -> Result<(), String> {
    if !e.brakes_engaged.iter().all(|b| *b) {
        return Err(format!("brakes {:?}", e.brakes_engaged));
    }
    for (leg, (state, nmt)) in e.final_states.iter().enumerate() {
        if state.applies_force() || *nmt != NmtState::Stopped {
            return Err(format!("leg {}: {state:?}, NMT {nmt:?}", leg + 1));
        }
    }
    Ok(())
}

#[test]
fn every_drive_behaviour_boots_runs_and_stops_safely_or_is_refused_naming_drive_object_and_remedy() {
    let _beside = hil_tests::beside_other_tests();
    let mut failures = Vec::new();
    let mut table = Vec::new();
    for case in CASES {
        let label = format!("{:?} {:?}", case.quirks, case.bus_file);
        let wall = std::time::Instant::now();
        let result = run(case);
        let wall_s = wall.elapsed().as_secs_f64();
        let verdict = match (&case.expect, result) {
            (Expect::Runs, Ok(out)) => {
                let ran = out.outcome.cycles_run;
                match (ran == CYCLES && out.outcome.stop_cause().is_none(), in_safe_state(&out.emulator)) {
                    (true, Ok(())) => Ok(format!("ran {ran} cycles, boot {:.2} s, safe stop", out.startup_s)),
                    (false, _) => Err(format!("ran {ran} cycles, stopped: {:?}", out.outcome.stop_reason())),
                    (true, Err(e)) => Err(format!("not in the safe state after the stop: {e}")),
                }
            }
            (Expect::Runs, Err(e)) => Err(format!("refused: {e}")),
            (Expect::Refused(says), Err(ModelledRunError::StartUp { source, emulator, .. })) => {
                let text = source.to_string();
                let missing: Vec<&&str> = says.iter().filter(|s| !text.contains(**s)).collect();
                if !missing.is_empty() {
                    Err(format!("refusal lacks {missing:?}: {text}"))
                } else if emulator.ever_enabled.iter().any(|e| *e) || emulator.commands > 0 {
                    Err(format!("refused after a leg moved ({} commands): {text}", emulator.commands))
                } else if let Err(e) = in_safe_state_or_never_started(&emulator) {
                    Err(format!("refused, but {e}"))
                } else {
                    Ok(format!("refused: {text}"))
                }
            }
            (Expect::Refused(_), Err(e)) => Err(format!("failed otherwise: {e}")),
            (Expect::Refused(_), Ok(out)) => Err(format!("ran {} cycles: the boot should have refused", out.outcome.cycles_run)),
        };
        match verdict {
            Ok(v) => table.push(format!("{label}: {v} ({wall_s:.2} s here)")),
            Err(e) => failures.push(format!("{label}: {e}")),
        }
    }
    println!("{}", table.join("\n"));
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// A refused boot leaves every leg braked and no drive able to apply force.
fn in_safe_state_or_never_started(e: &EmulatorReport) -> Result<(), String> {
    if !e.brakes_engaged.iter().all(|b| *b) {
        return Err(format!("brakes {:?}", e.brakes_engaged));
    }
    match e.final_states.iter().position(|(s, _)| *s == State::OperationEnabled) {
        Some(leg) => Err(format!("leg {} in Operation enabled", leg + 1)),
        None => Ok(()),
    }
}

#[test]
fn the_matrix_covers_every_named_behaviour() {
    let _beside = hil_tests::beside_other_tests();
    for (name, _, _) in QUIRKS {
        assert!(CASES.iter().any(|c| c.quirks.split(',').any(|q| q.split(':').next() == Some(name))), "no case for {name}");
    }
}

/// A sample over UDP (lockstep: a host stall cannot decide it, and the drives' own watchdogs are
/// off), each node a different vendor: the boot, 200 cycles and the safe stop through all of
/// them, drives out of the box; then a drive of another revision is refused before anything moves.
#[test]
fn over_udp_six_different_drives_boot_run_and_stop_and_a_wrong_revision_is_refused() {
    let _beside = hil_tests::beside_other_tests();
    let profile = DriveProfile::from_toml_str(
        r#"
        quirks = ["no-boot-up"]
        [node.1]
        quirks = ["fault-at-boot", "fault-reset-delay:100"]
        [node.2]
        quirks = ["quick-stop-option:2", "count-zero-first"]
        [node.3]
        quirks = ["slow-mode-switch:300"]
        [node.4]
        quirks = ["halt-blocks-mode-change", "mode-before-enable"]
        [node.5]
        quirks = ["slow-sdo:15"]
        [node.6]
        quirks = ["quick-stop-option:0", "rpdo-on-receipt"]
        "#,
        "sample.toml",
    )
    .unwrap();
    let bus = hil_tests::private_udp_bus(40);
    let cfg = plant_emulator::emulator::EmulatorConfig { quirks: profile.clone(), power_up_mapping: Some(plant_emulator::dictionary::cia402_predefined_mapping()), ..hil_tests::emulator_config(&[1, 2, 3, 4, 5, 6], true) };
    let (emulator, _) = hil_tests::spawn_emulator(&bus, cfg);
    let mut t = bridge::transport::BusSpec::parse(&bus).unwrap().open().unwrap();
    let opts = RunOptions { lockstep: true, ..RunOptions::default() };
    let stop = std::sync::atomic::AtomicBool::new(false);
    let (_, outcome, _) = hil_tests::run_controller_opts(t.as_mut(), LawKind::Ftsm, 1e-3, CYCLES, &opts, &stop, true).unwrap();
    assert_eq!((outcome.cycles_run, outcome.stop_cause()), (CYCLES, None), "{:?}", outcome.stop_reason());
    // The safe stop ends with NMT stop, on which the emulator exits by itself.
    let report = emulator.join().unwrap().unwrap();
    in_safe_state(&report).unwrap();
    println!("over udp: six different drives booted, ran {CYCLES} cycles and stopped safely");

    let bus = hil_tests::private_udp_bus(41);
    let cfg = plant_emulator::emulator::EmulatorConfig { quirks: DriveProfile::from_toml_str("[node.4]\nquirks = [\"identity-revision:0x20000\"]\n", "r.toml").unwrap(), ..hil_tests::emulator_config(&[1, 2, 3, 4, 5, 6], true) };
    let (emulator, stop_emulator) = hil_tests::spawn_emulator(&bus, cfg);
    let mut t = bridge::transport::BusSpec::parse(&bus).unwrap().open().unwrap();
    let setup = bus_file(&["revision = 0x10000"]);
    let e = match controller::session::BusSession::start(t.as_mut(), &setup, Rig::paper().max_force_n, 1e-3, &opts) {
        Ok(_) => panic!("a drive of another revision was started"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("node 4") && e.contains("0x1018:3") && e.contains("set revision = 0x20000"), "{e}");
    stop_emulator.store(true, std::sync::atomic::Ordering::Relaxed);
    let report = emulator.join().unwrap().unwrap();
    assert_eq!(report.commands, 0, "nothing moved");
    in_safe_state_or_never_started(&report).unwrap();
}

/// A guarding-only rig (no heartbeats anywhere): guard time 100 ms, life time factor 3.
fn guarded_rig(cycles_law: LawKind) -> (ModelledRig, RunOptions, ControlCycle) {
    let setup = bus_file(&["supervision = \"guarding\"", "guard_time_ms = 100", "life_time_factor = 3"]);
    let rig = ModelledRig {
        quirks: DriveProfile::every_drive(parse_list("guarding-only").unwrap()),
        setup: Some(setup),
        keep_frames: true,
        ..ModelledRig::defaults(BusProfile::parse("fd:1000000:5000000").unwrap(), paper_start_pose())
    };
    let cycle = ControlCycle::new(Rig::paper(), Law::new(cycles_law, &Gains::paper(), &Rig::paper()), controller::trajectory::PaperTrajectory::new(None), 1e-3, 1.0);
    (rig, RunOptions::default(), cycle)
}

/// The guard requests the controller sent to `node` (remote frames on 0x700 + node), and the
/// drive's answers, as (time of EOF in s).
fn guarding_frames(out: &ModelledOutcome, node: u32) -> (Vec<f64>, Vec<f64>) {
    let of = |remote: bool| out.frames.iter().map(|(_, d)| d).filter(|d| d.frame.id == 0x700 + node && d.frame.remote == remote && d.bit_error_at.is_none() && !(remote == false && d.frame.data() == [0])).map(|d| d.received_s).collect();
    (of(true), of(false))
}

#[test]
fn a_guarding_only_rig_runs_the_papers_scenario_guarded_every_half_guard_time() {
    let _beside = hil_tests::beside_other_tests();
    let (rig, opts, mut cycle) = guarded_rig(LawKind::Ftsm);
    let out = run_modelled(&Rig::paper(), &rig, &mut cycle, &opts, 6000, &mut |_| {}).unwrap();
    assert_eq!((out.outcome.cycles_run, out.outcome.stop_cause()), (6000, None), "{:?}", out.outcome.stop_reason());
    in_safe_state(&out.emulator).unwrap();
    for node in 1..=6 {
        let (asked, answered) = guarding_frames(&out, node);
        let cyclic: Vec<f64> = asked.iter().copied().filter(|&t| t >= out.first_cycle_s).collect();
        // 6 s at one request per 50 ms, each answered.
        assert!((119..=121).contains(&cyclic.len()), "node {node}: {} requests", cyclic.len());
        // Every request answered (the last may be cut by the stop), and nothing else sent on
        // 0x700 + id but the boot-up: no heartbeat.
        assert!(answered.len() >= asked.len() - 1 && answered.len() <= asked.len(), "node {node}: {} frames on 0x700+id to {} requests", answered.len(), asked.len());
        assert!(cyclic.windows(2).all(|w| (w[1] - w[0] - 0.05).abs() < 0.0015), "node {node}: requests every 50 ms");
    }
    println!("guarding-only: 6000 cycles, every drive guarded every 50 ms, safe stop");
}

/// The controller killed: with the drives' SYNC and RPDO watchdogs set out of the way (1000
/// periods), life guarding alone brakes every drive, within its life time (300 ms) of the last
/// request it answered, to the judgement's quarter period.
#[test]
fn a_killed_controller_leaves_every_guarded_drive_braked_by_life_guarding_within_its_life_time() {
    let _beside = hil_tests::beside_other_tests();
    let (mut rig, opts, mut cycle) = guarded_rig(LawKind::Ftsm);
    rig.watchdog_periods = 1000;
    rig.after_stop_s = 0.5;
    rig.faults = Some(bridge::faults::FaultSpec::parse("burst=3000+1000000000").unwrap());
    let out = run_modelled(&Rig::paper(), &rig, &mut cycle, &opts, 1500, &mut |_| {}).unwrap();
    let log = &out.emulator.fault_log;
    assert_eq!(log.len(), 6, "{log:?}");
    for f in log {
        assert_eq!(f.code, plant_emulator::emulator::emcy_code::HEARTBEAT_LOST, "{f:?}");
        let (asked, _) = guarding_frames(&out, f.leg as u32 + 1);
        let last = asked.iter().copied().filter(|&t| t * 1e9 <= f.at_ns as f64).fold(f64::NEG_INFINITY, f64::max);
        let after_s = f.at_ns as f64 * 1e-9 - last;
        assert!(after_s > 0.3 && after_s <= 0.3 + 0.001, "leg {}: braked {:.2} ms after its last request", f.leg + 1, after_s * 1e3);
    }
    assert!(out.emulator.brakes_engaged.iter().all(|b| *b));
}

/// A drive that stops answering node guarding (its answers or the requests lost) stops the
/// controller within its guard time of the last answer; a drive without power, within it too.
#[test]
fn a_guarded_drive_lost_stops_the_controller_within_its_guard_time() {
    let _beside = hil_tests::beside_other_tests();
    let (mut rig, opts, mut cycle) = guarded_rig(LawKind::Ftsm);
    rig.faults = Some(bridge::faults::FaultSpec::parse("burst=20+1000000000,only=heartbeat").unwrap());
    let out = run_modelled(&Rig::paper(), &rig, &mut cycle, &opts, 3000, &mut |_| {}).unwrap();
    assert_eq!(out.outcome.stop_cause(), Some(controller::supervisor::StopCause::GuardingLost), "{:?}", out.outcome.stop_reason());
    let stop_s = out.first_cycle_s + out.outcome.cycles_run as f64 * 1e-3;
    let last_answer = (1..=6).flat_map(|n| guarding_frames(&out, n).1).filter(|&t| t < stop_s).fold(f64::NEG_INFINITY, f64::max);
    assert!(stop_s - last_answer <= 0.1 + 0.002, "stopped {:.1} ms after the last answer", (stop_s - last_answer) * 1e3);
    println!("guard requests lost: {}", out.outcome.stop_reason().unwrap());

    let (mut rig, opts, mut cycle) = guarded_rig(LawKind::Ftsm);
    rig.drives_power_off_at_s = Some(1.0);
    let out = run_modelled(&Rig::paper(), &rig, &mut cycle, &opts, 3000, &mut |_| {}).unwrap();
    let stop_s = out.first_cycle_s + out.outcome.cycles_run as f64 * 1e-3;
    assert!(out.outcome.stop_cause().is_some() && stop_s - 1.0 <= 0.1, "{:?} at {stop_s:.3} s", out.outcome.stop_reason());
}

/// `controller check` sees what a dry run can: the quick stop option, a drive with node guarding
/// only, a slow SDO server, an identity the bus file does not expect — and writes nothing.
#[test]
fn the_dry_run_reports_the_behaviours_it_can_see_without_moving_anything() {
    let _beside = hil_tests::beside_other_tests();
    let profile = DriveProfile::from_toml_str(
        "[node.2]\nquirks = [\"quick-stop-option:2\"]\n[node.3]\nquirks = [\"guarding-only\"]\n[node.5]\nquirks = [\"slow-sdo:40\"]\n[node.6]\nquirks = [\"identity-revision:0x20000\"]\n",
        "check.toml",
    )
    .unwrap();
    let bus = hil_tests::private_udp_bus(42);
    let cfg = plant_emulator::emulator::EmulatorConfig { quirks: profile, ..hil_tests::emulator_config(&[1, 2, 3, 4, 5, 6], false) };
    // The controller listens before the drives boot: the guarding-only node sends no heartbeat,
    // so its boot-up is all a dry run hears of it (a survey of drives already up would have to
    // guard it, which this bus file does not ask for).
    let mut t = bridge::transport::BusSpec::parse(&bus).unwrap().open().unwrap();
    let (emulator, stop) = hil_tests::spawn_emulator(&bus, cfg);
    let setup = bus_file(&["revision = 0x10000", "sdo_timeout_ms = 60"]);
    let drives = controller::startup::survey(t.as_mut(), &setup, &RunOptions::default()).unwrap();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let report = emulator.join().unwrap().unwrap();
    assert_eq!((report.syncs, report.commands), (0, 0), "the dry run started nothing");
    let text = controller::startup::describe_survey(&setup, &drives);
    let lines = format!("\n{text}");
    let node = |n: usize| lines.split("\nnode ").find(|s| s.starts_with(&format!("{n} (leg"))).unwrap_or_else(|| panic!("node {n} missing:\n{text}")).to_string();
    assert!(node(1).contains("0x605A 6: a quick stop stays in Quick stop active"), "{text}");
    assert!(node(2).contains("0x605A 2: a quick stop ends in Switch on disabled by itself"), "{text}");
    assert!(node(3).contains("0x1017 absent") && node(3).contains("set supervision = \"guarding\""), "{text}");
    assert!(node(5).contains("more than half its sdo_timeout_ms") && drives[4].slowest_sdo_answer_ms >= 40.0, "{text}");
    assert!(drives[0].slowest_sdo_answer_ms < 40.0);
    assert!(node(6).contains("revision is 0x20000, the bus file expects 0x10000"), "{text}");
    assert!(node(1).contains("cyclic synchronous torque supported"), "{text}");
    println!("{text}");
}

/// Six drives out of the box without node ids on the modelled bus, and the bus file that names
/// each leg's drive by its serial (nodes 11..16: not the drives' placeholders).
fn unconfigured_rig() -> (bridge::transport::ModelledBus<plant_emulator::emulator::Emulator>, BusSetup) {
    unconfigured_rig_answering(None, 0)
}

/// As `unconfigured_rig`, each drive answering LSS after its own delay up to `spread_ms` (None:
/// the emulator's default spread), drawn from `seed`.
fn unconfigured_rig_answering(spread_ms: Option<u32>, seed: u64) -> (bridge::transport::ModelledBus<plant_emulator::emulator::Emulator>, BusSetup) {
    let mut text = bridge::bus_file::DEFAULT_BUS_TOML.replacen("nodes = [1, 2, 3, 4, 5, 6]", "nodes = [11, 12, 13, 14, 15, 16]", 1);
    for leg in 0..6 {
        text.push_str(&format!("\n[node.{}]\nserial = {:#x}\n", 11 + leg, 0x1001 + leg));
    }
    let setup = BusSetup::from_toml_str(&text, "commission.toml").unwrap();
    let quirks = DriveProfile::every_drive(spread_ms.map(|ms| parse_list(&format!("lss-spread:{ms}")).unwrap()).unwrap_or_default());
    let cfg = plant_emulator::emulator::EmulatorConfig { unconfigured: true, serials: (0..6).map(|k| 0x1001 + k).collect(), lockstep: false, exit_on_nmt_stop: false, quirks, lss_answer_seed: seed, ..hil_tests::emulator_config(&[1, 2, 3, 4, 5, 6], false) };
    let options = bridge::transport::ModelledBusOptions {
        profile: BusProfile::parse("classic:1000000").unwrap(),
        drive_nodes: vec![1, 2, 3, 4, 5, 6],
        drive_response: bridge::latency_model::LatencyModel::fixed_s(50e-6),
        tx_queue_frames: 32,
        drive_tx_order: bridge::bus_model::TxOrder::ByIdentifier,
        keep_frames: false,
        bit_errors: None,
    };
    (bridge::transport::ModelledBus::new(options, plant_emulator::emulator::Emulator::new(cfg)).unwrap(), setup)
}

#[test]
fn six_drives_out_of_the_box_are_commissioned_by_lss_then_found_at_their_node_ids_and_a_second_run_changes_nothing() {
    let _beside = hil_tests::beside_other_tests();
    use controller::commission::{commission, CommissionOptions};
    let (mut world, setup) = unconfigured_rig();
    let opts = CommissionOptions { store: true, bitrate: Some(1_000_000), ..CommissionOptions::default() };
    // Nothing answers at the bus file's node ids yet.
    assert!(controller::startup::survey(&mut world, &setup, &RunOptions { boot_timeout: std::time::Duration::from_millis(300), ..RunOptions::default() }).is_err());
    let done = commission(&mut world, &setup, &opts).unwrap();
    println!("{}", controller::commission::describe(&done));
    assert_eq!(done.drives.iter().map(|c| (c.leg, c.node, c.serial, c.assigned)).collect::<Vec<_>>(), (0..6).map(|k| (k, 11 + k as u8, 0x1001 + k as u32, true)).collect::<Vec<_>>());
    let drives = controller::startup::survey(&mut world, &setup, &RunOptions::default()).unwrap();
    assert_eq!(drives.iter().map(|d| (d.identity.node, d.identity.serial)).collect::<Vec<_>>(), (0..6).map(|k| (11 + k as u8, 0x1001 + k as u32)).collect::<Vec<_>>());
    let again = commission(&mut world, &setup, &opts).unwrap();
    assert!(again.drives.iter().all(|c| !c.assigned) && again.drives.len() == 6, "{again:?}");
    assert_eq!(world.agent_mut().finish().node_ids, vec![11, 12, 13, 14, 15, 16]);
}

/// Real drives answer LSS each in its own time (CANopenNode slaves spread their answers over
/// milliseconds): twenty rigs, each drive's answers spread over up to 5 ms by its own seeded
/// draw, all commissioned to the bus file's node ids, each within 10 s on the bus's clock; and
/// answers spread over nearly the whole window (45 of 50 ms) still count for their own step.
#[test]
fn six_drives_answering_lss_each_in_its_own_time_are_commissioned_every_time() {
    use controller::commission::{commission, CommissionOptions};
    let expected: Vec<_> = (0..6).map(|k| (k, 11 + k as u8, 0x1001 + k as u32, true)).collect();
    for (spread_ms, seeds) in [(5, 0..20u64), (45, 100..103)] {
        for seed in seeds {
            let (mut world, setup) = unconfigured_rig_answering(Some(spread_ms), seed);
            let done = commission(&mut world, &setup, &CommissionOptions { store: true, ..CommissionOptions::default() }).unwrap_or_else(|e| panic!("spread {spread_ms} ms, seed {seed}: {e}"));
            let took_s = bridge::transport::Transport::now_ns(&world) as f64 * 1e-9;
            assert_eq!(done.drives.iter().map(|c| (c.leg, c.node, c.serial, c.assigned)).collect::<Vec<_>>(), expected, "spread {spread_ms} ms, seed {seed}");
            assert!(took_s < 10.0, "spread {spread_ms} ms, seed {seed}: {took_s:.2} s on the bus's clock");
            println!("spread {spread_ms} ms, seed {seed}: commissioned in {took_s:.2} s (bus clock); {} LSS requests, {} answers after their window", done.lss_requests, done.late_answers);
            assert_eq!(world.agent_mut().finish().node_ids, vec![11, 12, 13, 14, 15, 16]);
        }
    }
}

#[test]
fn commissioning_names_a_drive_the_bus_file_lacks_and_a_node_without_a_serial() {
    let _beside = hil_tests::beside_other_tests();
    use controller::commission::{commission, CommissionOptions};
    let (mut world, setup) = unconfigured_rig();
    let mut wrong = setup.clone();
    wrong.drives[2].serial = Some(0x2000);
    let e = commission(&mut world, &wrong, &CommissionOptions::default()).unwrap_err().to_string();
    assert!(e.contains("serial 0x1003") && e.contains("not in the bus file"), "{e}");
    let mut none = setup.clone();
    none.drives[4].serial = None;
    let e = commission(&mut world, &none, &CommissionOptions::default()).unwrap_err().to_string();
    assert!(e.contains("node 15 has no serial"), "{e}");
}

/// One run of the paper's scenario over UDP against guarding-only drives, the controller
/// guarding them (guard time 100 ms); returns the outcome and the drives' report.
fn guarded_over_udp(salt: u16, lockstep: bool, cycles: u64) -> (controller::control_loop::LoopOutcome, EmulatorReport) {
    let bus = hil_tests::private_udp_bus(salt);
    let mut cfg = plant_emulator::emulator::EmulatorConfig { quirks: DriveProfile::every_drive(parse_list("guarding-only").unwrap()), ..hil_tests::emulator_config(&[1, 2, 3, 4, 5, 6], lockstep) };
    // Real time on this VM: the drives' SYNC and RPDO watchdogs ride out its stalls (the subject
    // is guarding); the controller's feedback limit likewise.
    cfg.watchdog_periods = 30;
    let (emulator, _) = hil_tests::spawn_emulator(&bus, cfg);
    let mut t = bridge::transport::BusSpec::parse(&bus).unwrap().open().unwrap();
    let setup = bus_file(&["supervision = \"guarding\"", "guard_time_ms = 100", "life_time_factor = 3"]);
    let opts = RunOptions { lockstep, max_missed_cycles: 30, ..RunOptions::default() };
    let rig = Rig::paper();
    let mut cycle = ControlCycle::new(rig.clone(), Law::new(LawKind::Ftsm, &Gains::paper(), &rig), controller::trajectory::PaperTrajectory::new(None), 1e-3, 1.0);
    let mut session = controller::session::BusSession::start(t.as_mut(), &setup, rig.max_force_n, 1e-3, &opts).unwrap();
    let mut outcome = controller::control_loop::LoopOutcome::new();
    session.cyclic(&mut cycle, &opts, cycles, &std::sync::atomic::AtomicBool::new(false), &mut outcome, &mut |_| {}).unwrap();
    session.safe_stop();
    (outcome, emulator.join().unwrap().unwrap())
}

#[test]
fn over_udp_a_guarding_only_rig_runs_the_papers_scenario_in_lockstep() {
    let _beside = hil_tests::beside_other_tests();
    let (outcome, report) = guarded_over_udp(43, true, 6000);
    assert_eq!((outcome.cycles_run, outcome.stop_cause()), (6000, None), "{:?}", outcome.stop_reason());
    in_safe_state(&report).unwrap();
}

/// Real time over UDP, the paper's 6 s: completes with every drive guarded. A run stopped while the host
/// stalled (the drives' loop held over 40 ms, or the controller's overruns) is repeated once,
/// and says so; a stop without such evidence fails.
#[test]
fn over_udp_a_guarding_only_rig_runs_in_real_time() {
    let _beside = hil_tests::beside_other_tests();
    const ATTEMPTS: usize = 3;
    for attempt in 1..=ATTEMPTS {
        let (outcome, report) = guarded_over_udp(44 + attempt as u16, false, 6000);
        if outcome.cycles_run == 6000 && outcome.stop_cause().is_none() {
            in_safe_state(&report).unwrap();
            return;
        }
        // The host's stalls that can move the plant by a held force alone (5 periods and more),
        // measured apart from the stop: the controller's longest period, the drives' loop held
        // past a wake-up, a frame waiting in the emulator's socket, a drive without a command.
        let longest_period_s = outcome.latencies.period.max() as f64 * 1e-9;
        let queued_s = hil_tests::emulator_queue_wait_s(&report);
        let held_s = report.max_held.as_secs_f64();
        let gap_s = report.max_command_gap_us * 1e-6;
        let stall = longest_period_s.max(queued_s).max(held_s).max(gap_s) > 0.005;
        let evidence = format!("stopped at cycle {} ({:?}); the controller's longest period {:.1} ms, drives held up to {:.1} ms, a frame queued up to {:.1} ms, a drive's longest command gap {:.1} ms", outcome.cycles_run, outcome.stop_reason(), longest_period_s * 1e3, held_s * 1e3, queued_s * 1e3, gap_s * 1e3);
        assert!(stall, "{evidence}");
        hil_tests::log_retry("over_udp_a_guarding_only_rig_runs_in_real_time", attempt, &evidence);
    }
    hil_tests::not_judged("over_udp_a_guarding_only_rig_runs_in_real_time", ATTEMPTS);
}

/// Two drives answering at one node id (two rigs' drives on one bus, all configured): the
/// commissioning's check at the node ids names the node and both serials.
#[test]
fn commissioning_names_two_drives_answering_at_one_node_id() {
    let _beside = hil_tests::beside_other_tests();
    let bus = hil_tests::private_udp_bus(48);
    let serials = |first: u32| (0..6).map(|k| first + k).collect::<Vec<u32>>();
    let spawn = |first: u32| hil_tests::spawn_emulator(&bus, plant_emulator::emulator::EmulatorConfig { serials: serials(first), exit_on_nmt_stop: false, ..hil_tests::emulator_config(&[1, 2, 3, 4, 5, 6], false) });
    let (a, stop_a) = spawn(0x1001);
    let (b, stop_b) = spawn(0x2001);
    let mut text = bridge::bus_file::DEFAULT_BUS_TOML.to_string();
    for (k, s) in serials(0x1001).iter().enumerate() {
        text.push_str(&format!("\n[node.{}]\nserial = {s:#x}\n", k + 1));
    }
    let setup = BusSetup::from_toml_str(&text, "two.toml").unwrap();
    let mut t = bridge::transport::BusSpec::parse(&bus).unwrap().open().unwrap();
    let e = controller::commission::commission(t.as_mut(), &setup, &controller::commission::CommissionOptions { timeout: std::time::Duration::from_millis(100), ..Default::default() }).unwrap_err().to_string();
    for stop in [stop_a, stop_b] {
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
    }
    a.join().unwrap().unwrap();
    b.join().unwrap().unwrap();
    assert!(e.contains("two drives answer at node 1") && e.contains("0x1001") && e.contains("0x2001"), "{e}");
}
