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
    let mut c = ControlCycle::new(Rig::paper(), Law::new(kind, &Gains::paper(), &Rig::paper()), PaperTrajectory::new(None), 1e-3, 1.0).with_trace(cycles as usize);
    sim::run(&mut c, SimOptions::default(), cycles).unwrap();
    c
}

fn lockstep_equals_sim(bus: &str, kind: LawKind, cycles: u64) {
    lockstep_equals_sim_from(bus, kind, cycles, None)
}

/// `power_up_mapping`: what the drives carry before the controller's boot configures them.
fn lockstep_equals_sim_from(bus: &str, kind: LawKind, cycles: u64, power_up_mapping: Option<bridge::canopen::PdoMapping>) {
    let cfg = plant_emulator::emulator::EmulatorConfig { power_up_mapping, ..emulator_config(&[1, 2, 3, 4, 5, 6], true) };
    let (emulator, _) = spawn_emulator(bus, cfg);
    let mut t = BusSpec::parse(bus).unwrap().open().unwrap();
    let never = AtomicBool::new(false);
    let mut opts = controller::bus_port::RunOptions { lockstep: true, ..Default::default() };
    if bus.starts_with("socketcan:") {
        // In the guest kernel under software emulation the controller has three times seen no
        // drive heartbeat for ~350 ms while the same emulator kept answering every SYNC (held at
        // most 3.3 ms): not diagnosed yet (see the README). This test is about equality, so its
        // heartbeat timeout there is generous; the heartbeat rule has its own tests.
        opts.drive_heartbeat_timeout = Duration::from_secs(10);
    }
    let prefix = format!("hexapod/test-{}-{}", std::process::id(), kind.name());
    let (over_bus, outcome) = run_controller_with(t.as_mut(), kind, cycles, &opts, &never, &prefix, |f| f()).unwrap();
    // The safe stop ends the emulator too: its side of the story goes with any failure.
    let report = emulator.join().unwrap();
    let emulator_said = match &report {
        Ok(r) => format!("emulator: {} SYNCs, held at most {:?} past a wake-up", r.syncs, r.max_held),
        Err(e) => format!("emulator failed: {e}"),
    };
    assert_eq!(outcome.stop_reason(), None, "{emulator_said}");
    assert_eq!((outcome.cycles_run, outcome.counts.missed_feedback), (cycles, 0), "{emulator_said}");
    let report = report.unwrap();
    assert_eq!(report.syncs, cycles, "one SYNC per cycle");
    let offline = sim_trace(kind, cycles);
    assert_eq!(over_bus.trace().len(), offline.trace().len());
    for (a, b) in over_bus.trace().iter().zip(offline.trace()) {
        // Bit for bit: the same quantisation, the same plant steps, the same law.
        assert_eq!(a, b, "cycle {}", a.cycle);
    }
    assert_eq!(over_bus.metrics, offline.metrics);
}

#[test]
fn lockstep_run_over_udp_reproduces_controller_sim_exactly() {
    lockstep_equals_sim(&private_udp_bus(1), LawKind::Ftsm, 1500);
}

/// Drives out of the box (CiA 402's predefined mappings: RPDO1 = controlword, TPDO1 =
/// statusword): the boot writes the controller's mapping into each by CiA 301's sequence, the
/// drives run what they were given, and the run is still `controller sim` to the bit.
#[test]
fn drives_with_cia402_predefined_mappings_are_configured_at_boot_and_reproduce_controller_sim() {
    lockstep_equals_sim_from(&private_udp_bus(9), LawKind::Ftsm, 500, Some(plant_emulator::dictionary::cia402_predefined_mapping()));
}

#[test]
#[ignore = "needs vcan0: run by scripts/vcan-tests.sh in a guest kernel"]
fn lockstep_run_over_vcan_reproduces_controller_sim_exactly() {
    lockstep_equals_sim("socketcan:vcan0", LawKind::Ftsm, 1500);
}

#[test]
fn a_drive_that_never_answers_is_named_within_the_boot_timeout() {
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
    let bus = private_udp_bus(3);
    let (emulator, _) = spawn_emulator(&bus, emulator_config(&[1, 2, 3, 4, 5, 6], true));
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let stopper = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(300));
        flag.store(true, Ordering::Relaxed);
    });
    let (_, outcome) = run_controller(t.as_mut(), LawKind::Ftsm, 60_000, true, &stop).unwrap();
    stopper.join().unwrap();
    assert_eq!(outcome.stop_cause(), Some(controller::supervisor::StopCause::Signal));
    assert!(outcome.cycles_run > 100 && outcome.cycles_run < 60_000);
    // The safe stop ends with NMT stop, on which the emulator exits by itself.
    let report = emulator.join().unwrap().unwrap();
    assert!(report.syncs >= outcome.cycles_run);
}
