//! Faults: injected on the bus, or a process gone. Each test injects the fault and measures the
//! reaction in periods; the README's table comes from these measurements.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use bridge::transport::BusSpec;
use controller::laws::LawKind;
use controller::run::{RunOptions, StopCause};
use hil_tests::*;
use plant_emulator::emulator::emcy_code;

const PERIOD: f64 = 1e-3;

#[test]
fn one_percent_of_drive_frames_dropped_the_scenario_completes_and_every_drop_is_counted() {
    let bus = private_udp_bus(31);
    let (emulator, _) = spawn_faulty_emulator(&bus, emulator_config(&[1, 2, 3, 4, 5, 6], true), "drop=0.01,seed=42");
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    // Lockstep, so the count is exact and the run cannot be cut short by scheduling; a dropped
    // TPDO1 is declared missing after 20 ms.
    let opts = RunOptions { cycles: 6000, lockstep: true, lockstep_feedback_timeout: Duration::from_millis(20), ..RunOptions::default() };
    let (cycle, outcome, _) = run_controller_opts(t.as_mut(), LawKind::Ftsm, &opts, &AtomicBool::new(false), true).unwrap();
    let (report, dropped) = emulator.join().unwrap().unwrap();
    assert_eq!(outcome.stop_reason, None);
    assert_eq!(outcome.cycles_run, 6000);
    let tpdo1_dropped = dropped[0x180 >> 7];
    assert!(tpdo1_dropped > 250 && tpdo1_dropped < 500, "about 1 % of 36 000 TPDO1: {tpdo1_dropped}");
    assert_eq!(outcome.missed_feedback, tpdo1_dropped, "every dropped TPDO1 is counted as missed feedback");
    assert_eq!(report.syncs, 6000);
    // Held feedback for one cycle costs little: the tracking stays within Table 3's range.
    let worst = cycle.metrics.max_abs_joint_error_m.iter().copied().fold(0.0, f64::max);
    assert!(worst < 0.006, "worst joint error {worst}");
}

#[test]
fn a_burst_of_dropped_controller_frames_trips_the_drive_watchdogs_within_n_plus_one_periods() {
    let bus = private_udp_bus(32);
    let mut cfg = emulator_config(&[1, 2, 3, 4, 5, 6], false);
    cfg.watchdog_periods = 3;
    let (emulator, stop_emulator) = spawn_emulator(&bus, cfg);
    let inner = BusSpec::parse(&bus).unwrap().open().unwrap();
    // The controller sends about 8 frames a cycle: drop 400 consecutive ones mid-run (~50 periods).
    let mut t = bridge::faults::FaultyTransport::new(inner, bridge::faults::FaultSpec::parse("burst=3000+400,only=sync").unwrap());
    let opts = RunOptions { cycles: 3000, max_missed_cycles: 1000, ..RunOptions::default() };
    let never = AtomicBool::new(false);
    let (_, outcome, _) = run_controller_opts(&mut t, LawKind::Ftsm, &opts, &never, true).unwrap();
    stop_emulator.store(true, Ordering::Relaxed);
    let report = emulator.join().unwrap().unwrap();
    // Every drive faulted for the missing SYNC, told the controller by EMCY, and the run stopped.
    let sync_faults: Vec<_> = report.fault_log.iter().filter(|f| f.2 == emcy_code::SYNC_TIMEOUT).collect();
    assert_eq!(sync_faults.len(), 6, "{:?} {:?} after {} cycles", report.fault_log, outcome.stop_reason, outcome.cycles_run);
    assert_eq!(outcome.stop_cause, Some(StopCause::Emcy), "{:?}", outcome.stop_reason);
    assert!(outcome.stop_reason.as_deref().unwrap().contains("0x8100"));
}

#[test]
fn a_killed_emulator_is_noticed_within_m_plus_one_periods_and_a_new_one_is_taken_up() {
    let bus = private_udp_bus(33);
    let (emulator, stop_emulator) = spawn_emulator(&bus, emulator_config(&[1, 2, 3, 4, 5, 6], false));
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    let opts = RunOptions { cycles: 20_000, max_missed_cycles: 3, ..RunOptions::default() };
    let killer = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(800));
        stop_emulator.store(true, Ordering::Relaxed);
        Instant::now()
    });
    let (_, outcome, ended) = run_controller_opts(t.as_mut(), LawKind::Ftsm, &opts, &AtomicBool::new(false), true).unwrap();
    let killed = killer.join().unwrap();
    emulator.join().unwrap().unwrap();
    assert_eq!(outcome.stop_cause, Some(StopCause::FeedbackMissing), "{:?}", outcome.stop_reason);
    let periods = ended.duration_since(killed).as_secs_f64() / PERIOD;
    println!("emulator killed: controller in the safe state after {periods:.1} periods");
    assert!(periods <= (opts.max_missed_cycles + 1) as f64 + 1.0, "{periods:.1} periods");
    // A new emulator: the same controller (transport, process) starts it up and runs.
    let (emulator, _) = spawn_emulator(&bus, emulator_config(&[1, 2, 3, 4, 5, 6], true));
    let opts = RunOptions { cycles: 300, lockstep: true, ..RunOptions::default() };
    let (_, outcome, _) = run_controller_opts(t.as_mut(), LawKind::Ftsm, &opts, &AtomicBool::new(false), true).unwrap();
    assert_eq!((outcome.stop_reason, outcome.cycles_run), (None, 300));
    emulator.join().unwrap().unwrap();
}

#[test]
fn a_killed_controller_leaves_every_drive_braked_within_n_plus_one_periods_and_a_new_one_recovers_them() {
    let bus = private_udp_bus(34);
    let mut cfg = emulator_config(&[1, 2, 3, 4, 5, 6], false);
    cfg.watchdog_periods = 3;
    cfg.exit_on_nmt_stop = true;
    let (emulator, _) = spawn_emulator(&bus, cfg);
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    let opts = RunOptions { cycles: 500, ..RunOptions::default() };
    // "Killed": the cyclic phase ends and nothing more is sent — no quick stop, no NMT stop.
    let (_, outcome, gone) = run_controller_opts(t.as_mut(), LawKind::Ftsm, &opts, &AtomicBool::new(false), false).unwrap();
    assert!(outcome.cycles_run > 100, "{:?}", outcome.stop_reason);
    std::thread::sleep(Duration::from_millis(100));
    // A new controller finds the drives in Fault, resets them and runs.
    let opts2 = RunOptions { cycles: 300, ..RunOptions::default() };
    let (_, outcome2, _) = run_controller_opts(t.as_mut(), LawKind::Ftsm, &opts2, &AtomicBool::new(false), true).unwrap();
    let report = emulator.join().unwrap().unwrap();
    let faults: Vec<_> = report.fault_log.iter().filter(|f| f.1 > gone && f.1 < gone + Duration::from_millis(90)).collect();
    assert_eq!(faults.len(), 6, "every drive faulted: {:?}", report.fault_log);
    let worst = faults.iter().map(|f| f.1.duration_since(gone).as_secs_f64() / PERIOD).fold(0.0, f64::max);
    println!("controller killed: every drive braked after at most {worst:.1} periods");
    assert!(worst <= 3.0 + 1.0 + 1.0, "{worst:.1} periods");
    assert!(faults.iter().all(|f| f.2 == emcy_code::SYNC_TIMEOUT));
    assert!(outcome2.cycles_run > 0, "the second controller ran: {:?}", outcome2.stop_reason);
}
