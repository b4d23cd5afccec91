//! The HIL loop over a real bus transport: lockstep reproduces `controller sim` exactly,
//! start-up names a silent drive, a stop ends in the safe state.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use bridge::transport::BusSpec;
use bridge::Rig;
use controller::cycle::ControlCycle;
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use controller::sim::{self, SimOptions};
use controller::trajectory::PaperTrajectory;
use hil_tests::*;

fn sim_trace(kind: LawKind, cycles: u64) -> ControlCycle {
    sim_trace_through(kind, cycles, None)
}

/// As `sim_trace`, with an actuator behind each drive.
fn sim_trace_through(kind: LawKind, cycles: u64, actuator: Option<hexapod_plant::LegActuators>) -> ControlCycle {
    let mut c = ControlCycle::new(Rig::paper(), Law::new(kind, &Gains::paper(), &Rig::paper()), PaperTrajectory::new(None), 1e-3, 1.0).with_trace(cycles as usize);
    sim::run(&mut c, SimOptions { actuator, ..SimOptions::default() }, cycles).unwrap();
    c
}

fn lockstep_equals_sim(bus: &str, kind: LawKind, cycles: u64) {
    lockstep_equals_sim_from(bus, bus, kind, cycles, None)
}

/// What the emulated drives are like: their power-up mappings (None: the controller's) and the
/// actuator behind each (None: ideal).
#[derive(Default)]
struct Drives {
    power_up_mapping: Option<bridge::canopen::PdoMapping>,
    actuator: Option<hexapod_plant::LegActuators>,
}

/// The controller on `bus`, the emulator on `emulator_bus` (the same bus, or the other
/// interface of one physical bus); `power_up_mapping`: what the drives carry before the
/// controller's boot configures them.
fn lockstep_equals_sim_from(bus: &str, emulator_bus: &str, kind: LawKind, cycles: u64, power_up_mapping: Option<bridge::canopen::PdoMapping>) {
    lockstep_equals_sim_with(bus, emulator_bus, kind, cycles, Drives { power_up_mapping, actuator: None })
}

fn lockstep_equals_sim_with(bus: &str, emulator_bus: &str, kind: LawKind, cycles: u64, drives: Drives) {
    let cfg = plant_emulator::emulator::EmulatorConfig { power_up_mapping: drives.power_up_mapping, actuator: drives.actuator, ..emulator_config(&[1, 2, 3, 4, 5, 6], true) };
    let (emulator, _) = spawn_emulator(emulator_bus, cfg);
    let mut t = BusSpec::parse(bus).unwrap().open().unwrap();
    let never = AtomicBool::new(false);
    let mut opts = controller::bus_port::RunOptions { lockstep: true, ..Default::default() };
    if bus.starts_with("socketcan:") {
        // In the guest kernel under software emulation the controller has three times seen no
        // drive heartbeat for ~350 ms while the same emulator kept answering every SYNC (held at
        // most 3.3 ms): not diagnosed yet (see docs/tests.md). This test is about equality, so its
        // heartbeat timeout there is generous; the heartbeat rule has its own tests.
        opts.drive_heartbeat_timeout = Duration::from_secs(10);
    }
    let prefix = format!("hexapod/test-{}-{}", std::process::id(), kind.name());
    let (over_bus, outcome) = run_controller_with(t.as_mut(), kind, cycles, &opts, &never, &prefix, |f| f()).unwrap();
    println!("{bus}: {} of the controller's sends found the transmit queue full and waited", t.queue_full_waits());
    // The safe stop ends the emulator too: its side of the story goes with any failure.
    let report = emulator.join().unwrap();
    let emulator_said = match &report {
        Ok(r) => format!("emulator: {} SYNCs, held at most {:?} past a wake-up", r.syncs, r.max_held),
        Err(e) => format!("emulator failed: {e}"),
    };
    assert_eq!(outcome.stop_reason(), None, "{emulator_said}");
    assert_eq!((outcome.cycles_run, outcome.counts.missed_feedback), (cycles, 0), "{emulator_said}");
    let report = report.unwrap();
    assert_eq!(report.syncs, cycles + 2, "one SYNC per cycle, and the safe stop's two");
    // Every cycle's six commands carried the plant before the next SYNC (off the SYNC's round
    // trip), and the trace below is still the sim's.
    assert_eq!(report.periods_stepped_ahead, cycles, "periods the plant was carried as the sixth command came");
    let offline = sim_trace_through(kind, cycles, drives.actuator);
    assert_eq!(over_bus.trace().len(), offline.trace().len());
    for (a, b) in over_bus.trace().iter().zip(offline.trace()) {
        // Bit for bit: the same quantisation, the same plant steps, the same law.
        assert_eq!(a, b, "cycle {}", a.cycle);
    }
    assert_eq!(over_bus.metrics, offline.metrics);
}

#[test]
fn lockstep_run_over_udp_reproduces_controller_sim_exactly() {
    let _beside = hil_tests::beside_other_tests();
    lockstep_equals_sim(&private_udp_bus(1), LawKind::Ftsm, 1500);
}

/// With the ball-screw actuator behind every emulated drive (`plant-emulator --actuator`), the
/// lockstep run is still `controller sim --actuator` to the bit: the one plant, the drives'
/// brakes opening with the holding force built up.
#[test]
fn lockstep_through_actuators_reproduces_controller_sim_through_them_exactly() {
    let _beside = hil_tests::beside_other_tests();
    let actuator = hexapod_plant::load_actuator("ballscrew-servo").unwrap();
    assert!(actuator.is_some());
    let bus = private_udp_bus(15);
    lockstep_equals_sim_with(&bus, &bus, LawKind::Asstc, 1500, Drives { actuator, ..Drives::default() });
}

/// One leg's actuator differing (a drive profile's `[node.3.actuator]`, `protocol/drives/worn-nut.toml`):
/// the emulated drives through it are `controller sim` through the same legs given by an actuator
/// file's `[leg.3]`, to the bit.
#[test]
fn one_legs_own_actuator_from_a_drive_profile_reproduces_controller_sim_with_that_leg() {
    let _beside = hil_tests::beside_other_tests();
    let profile = plant_emulator::quirks::DriveProfile::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../protocol/drives/worn-nut.toml")).unwrap();
    let from_profile = profile.actuators(&[1, 2, 3, 4, 5, 6], None).unwrap();
    let file = format!("{}\n[leg.3]\ncoulomb_n = 300.0\nbreakaway_n = 450.0\nscrew_stiffness_n_per_m = 0.9e8\n", hexapod_plant::actuator_file::PRESETS[1].1);
    let from_file = hexapod_plant::actuator_file::parse_actuator(&file, "worn-leg-3.toml").unwrap();
    assert_eq!(from_profile, from_file, "node 3 is leg 3 on the default bus");
    assert!(from_profile.is_some_and(|a| !a.is_uniform()));
    let bus = private_udp_bus(17);
    lockstep_equals_sim_with(&bus, &bus, LawKind::Asstc, 1500, Drives { actuator: from_profile, ..Drives::default() });
}

/// Drives out of the box (CiA 402's predefined mappings: RPDO1 = controlword, TPDO1 =
/// statusword): the boot writes the controller's mapping into each by CiA 301's sequence, the
/// drives run what they were given, and the run is still `controller sim` to the bit.
#[test]
fn drives_with_cia402_predefined_mappings_are_configured_at_boot_and_reproduce_controller_sim() {
    let _beside = hil_tests::beside_other_tests();
    let bus = private_udp_bus(9);
    lockstep_equals_sim_from(&bus, &bus, LawKind::Ftsm, 500, Some(plant_emulator::dictionary::cia402_predefined_mapping()));
}

#[test]
#[ignore = "needs vcan0: run by scripts/vcan-tests.sh in a guest kernel"]
fn lockstep_run_over_vcan_reproduces_controller_sim_exactly() {
    let _beside = hil_tests::beside_other_tests();
    lockstep_equals_sim("socketcan:vcan0", LawKind::Ftsm, 1500);
}

/// One real CAN controller driver each side: the controller on can0, the emulated drives on
/// can1, two SJA1000s on one (QEMU) CAN bus at 1 Mbit/s, booted from CiA 402's predefined
/// mappings.
#[test]
#[ignore = "needs can0 and can1 (emulated SJA1000s on one bus): run by scripts/vcan-tests.sh in a guest kernel"]
fn lockstep_run_between_two_sja1000_controllers_reproduces_controller_sim_exactly() {
    let _beside = hil_tests::beside_other_tests();
    lockstep_equals_sim_from("socketcan:can0", "socketcan:can1", LawKind::Ftsm, 1500, Some(plant_emulator::dictionary::cia402_predefined_mapping()));
}

#[test]
fn a_drive_that_never_answers_is_named_within_the_boot_timeout() {
    let _beside = hil_tests::beside_other_tests();
    let bus = private_udp_bus(2);
    // Only five drives on the bus: node 4 is missing.
    let (emulator, stop) = spawn_emulator(&bus, emulator_config(&[1, 2, 3, 5, 6], true));
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    let cfg = bridge::canopen::BusConfig::default_six();
    let start = Instant::now();
    let e = controller::startup::wait_for_nodes(t.as_mut(), &cfg, Duration::from_millis(500)).unwrap_err().to_string();
    let took = start.elapsed();
    assert!(e.contains("node(s) 4 ") || e.ends_with("node(s) 4 within 0.5 s"), "{e}");
    assert!(took >= Duration::from_millis(500) && took < Duration::from_secs(2), "{took:?}");
    stop.store(true, Ordering::Relaxed);
    emulator.join().unwrap().unwrap();
}

#[test]
fn a_stop_request_ends_the_run_in_the_safe_state_and_the_emulator_exits() {
    let _beside = hil_tests::beside_other_tests();
    let bus = private_udp_bus(3);
    let (emulator, _) = spawn_emulator(&bus, emulator_config(&[1, 2, 3, 4, 5, 6], true));
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    // The request comes 300 ms into the cyclic phase, however long the boot took.
    let opts = controller::bus_port::RunOptions { lockstep: true, ..Default::default() };
    let (_, outcome) = hil_tests::run_controller_with(t.as_mut(), LawKind::Ftsm, 60_000, &opts, &stop, &format!("hexapod/test-{}-stop", std::process::id()), |cyclic| {
        let stopper = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(300));
            flag.store(true, Ordering::Relaxed);
        });
        cyclic();
        stopper.join().unwrap();
    })
    .unwrap();
    assert_eq!(outcome.stop_cause(), Some(controller::supervisor::StopCause::Signal));
    assert!(outcome.cycles_run > 0 && outcome.cycles_run < 60_000, "{} cycles", outcome.cycles_run);
    // The safe stop ends with NMT stop, on which the emulator exits by itself.
    let report = emulator.join().unwrap().unwrap();
    assert!(report.syncs >= outcome.cycles_run);
}

/// `controller check` on drives out of the box: it names each, shows their CiA 402 predefined
/// mappings and what the boot would write, and touches nothing (a second look finds the same,
/// and no drive was started: no SYNC, command or NMT reached them).
#[test]
fn the_dry_run_reports_what_the_boot_would_write_and_writes_nothing() {
    let _beside = hil_tests::beside_other_tests();
    let bus = private_udp_bus(10);
    let cfg = plant_emulator::emulator::EmulatorConfig { power_up_mapping: Some(plant_emulator::dictionary::cia402_predefined_mapping()), ..emulator_config(&[1, 2, 3, 4, 5, 6], false) };
    let (emulator, stop) = spawn_emulator(&bus, cfg);
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    let setup = bridge::bus_file::BusSetup::default_six();
    let opts = controller::bus_port::RunOptions::default();
    let first = controller::startup::survey(t.as_mut(), &setup, &opts).unwrap();
    let second = controller::startup::survey(t.as_mut(), &setup, &opts).unwrap();
    stop.store(true, Ordering::Relaxed);
    let report = emulator.join().unwrap().unwrap();
    // What the drives hold is the same the second time (how fast they answered, and when each
    // was first heard, are measurements).
    let held = |s: &[controller::startup::DriveSurvey]| {
        s.iter()
            .map(|d| {
                let mut d = controller::startup::DriveSurvey { slowest_sdo_answer_ms: 0.0, done_after_ns: 0, ..d.clone() };
                d.steps.iter_mut().filter(|s| s.found.starts_with("heard after ")).for_each(|s| s.found = "heard".into());
                d
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(held(&first), held(&second), "the dry run changed something");
    assert_eq!(first.len(), 6);
    for d in &first {
        assert_eq!(d.identity.name.as_deref(), Some(plant_emulator::dictionary::DEVICE_NAME_TEXT));
        assert_eq!(d.pdos[0].mapped, vec![(0x6040, 0, 16)], "node {}", d.identity.node);
        assert_eq!(d.pdos[0].boot_writes, Some(vec![(0x6040, 0, 16), (0x6071, 0, 16)]));
        assert_eq!(d.pdos[1].boot_writes, Some(vec![(0x6064, 0, 32), (0x606C, 0, 32)]));
    }
    assert_eq!((report.syncs, report.commands), (0, 0), "the dry run started nothing");
    let text = controller::startup::describe_survey(&setup, &first);
    assert!(text.contains("boot would write [0x6040:0/16 0x6071:0/16]") && text.contains("nothing was written"), "{text}");
}

/// One lockstep run with its own bus setup and options: the outcome and the emulator's report.
fn lockstep_with(bus: &str, setup: &bridge::bus_file::BusSetup, opts: &controller::bus_port::RunOptions, cycles: u64) -> (controller::control_loop::LoopOutcome, plant_emulator::emulator::EmulatorReport) {
    let (outcome, report, _) = lockstep_traced(bus, setup, opts, cycles);
    (outcome, report)
}

fn lockstep_traced(bus: &str, setup: &bridge::bus_file::BusSetup, opts: &controller::bus_port::RunOptions, cycles: u64) -> (controller::control_loop::LoopOutcome, plant_emulator::emulator::EmulatorReport, ControlCycle) {
    let (emulator, _) = spawn_emulator(bus, emulator_config(&[1, 2, 3, 4, 5, 6], true));
    let mut t = BusSpec::parse(bus).unwrap().open().unwrap();
    let rig = Rig::paper();
    let mut cycle = ControlCycle::new(rig.clone(), Law::new(LawKind::Ftsm, &Gains::paper(), &rig), PaperTrajectory::new(None), 1e-3, 1.0).with_trace(cycles as usize);
    let mut session = controller::session::BusSession::start(t.as_mut(), setup, rig.max_force_n, 1e-3, opts).unwrap();
    let mut outcome = controller::control_loop::LoopOutcome::new();
    session.cyclic(&mut cycle, opts, cycles, &AtomicBool::new(false), &mut outcome, &mut |_| {}).unwrap();
    session.safe_stop();
    (outcome, emulator.join().unwrap().unwrap(), cycle)
}

/// A synchronous RPDO1 (transmission type 1): the boot walks the drives' state machines by SDO,
/// each command acts at the next SYNC, the safe stop's SYNCs make its commands act; lockstep
/// (no time of its own) is still `controller sim` to the bit.
#[test]
fn a_synchronous_rpdo1_boots_runs_and_stops_like_an_asynchronous_one() {
    let _beside = hil_tests::beside_other_tests();
    let mut setup = bridge::bus_file::BusSetup::default_six();
    setup.transmission.rpdo1 = 1;
    let opts = controller::bus_port::RunOptions { lockstep: true, commands_act_at_sync: true, ..Default::default() };
    let (outcome, report, over_bus) = lockstep_traced(&private_udp_bus(13), &setup, &opts, 400);
    assert_eq!(outcome.stop_reason(), None);
    assert_eq!(outcome.counts.missed_feedback, 0);
    // The 400 cycles' SYNCs and the safe stop's two.
    assert_eq!(report.syncs, 402);
    let offline = sim_trace(LawKind::Ftsm, 400);
    for (a, b) in over_bus.trace().iter().zip(offline.trace()) {
        assert_eq!(a, b, "cycle {}", a.cycle);
    }
    assert_eq!(over_bus.trace().len(), 400);
}

/// CiA 301 0x1019: with a counter configured at boot every SYNC carries it (1..=16, again from
/// 1) and the drives find none missing; drives told to expect a counter that the SYNCs do not
/// carry say so by EMCY 0x8240, which stops the run.
#[test]
fn a_sync_counter_configured_at_boot_is_carried_and_checked() {
    let _beside = hil_tests::beside_other_tests();
    let mut setup = bridge::bus_file::BusSetup::default_six();
    setup.sync_counter_overflow = 16;
    let opts = controller::bus_port::RunOptions { lockstep: true, sync_counter_overflow: 16, ..Default::default() };
    let (outcome, report) = lockstep_with(&private_udp_bus(11), &setup, &opts, 300);
    assert_eq!(outcome.stop_reason(), None);
    assert_eq!((report.syncs, report.sync_counter_gaps, report.sync_length_errors), (302, 0, 0));
    // The drives expect a counter; the controller sends none.
    let opts = controller::bus_port::RunOptions { sync_counter_overflow: 0, ..opts };
    let (outcome, report) = lockstep_with(&private_udp_bus(12), &setup, &opts, 300);
    let why = outcome.stop_reason().expect("the drives' EMCY stops the run");
    assert!(why.contains("0x8240") && why.contains("unexpected SYNC data length"), "{why}");
    assert!(report.sync_length_errors > 0);
}

/// Law (20) on the ball-screw actuators holds its drives at their peak until node 5's i²t trips
/// (offline at 3.25 s): over the bus in lockstep the drive faults with EMCY 0x2310, the
/// controller stops in the safe state, and every leg ends braked.
#[test]
fn an_actuator_whose_i2t_trips_faults_its_drive_with_emcy_0x2310_and_the_rig_stops_safely() {
    let _beside = hil_tests::beside_other_tests();
    let bus = private_udp_bus(16);
    let actuator = hexapod_plant::load_actuator("ballscrew-servo").unwrap();
    let cfg = plant_emulator::emulator::EmulatorConfig { actuator, ..emulator_config(&[1, 2, 3, 4, 5, 6], true) };
    let (emulator, _) = spawn_emulator(&bus, cfg);
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    let opts = controller::bus_port::RunOptions { lockstep: true, ..Default::default() };
    let prefix = format!("hexapod/test-{}-i2t", std::process::id());
    let (_, outcome) = run_controller_with(t.as_mut(), LawKind::Ftsm, 5000, &opts, &AtomicBool::new(false), &prefix, |f| f()).unwrap();
    let report = emulator.join().unwrap().unwrap();
    let reason = outcome.stop_reason().unwrap_or_default();
    println!("stopped at cycle {}: {reason}", outcome.cycles_run);
    assert!(reason.contains("EMCY error code 0x2310"), "{reason}");
    assert!(outcome.cycles_run > 2000 && outcome.cycles_run < 5000, "{}", outcome.cycles_run);
    assert!(report.fault_log.iter().any(|f| f.code == 0x2310), "{:?}", report.fault_log);
    assert!(report.brakes_engaged.iter().all(|b| *b), "brakes {:?}", report.brakes_engaged);
}
