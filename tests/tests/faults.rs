//! Faults: injected on the bus, or a process gone. Each test injects the fault and measures the
//! reaction in periods; the README's table comes from these measurements.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use bridge::transport::BusSpec;
use controller::laws::LawKind;
use controller::run::{RunOptions, StopCause};
use hil_tests::*;
use plant_emulator::emulator::emcy_code;

/// The real-time fault tests run at 250 Hz: the watchdogs count periods, so the reactions are
/// the same in periods, and a 4 ms period makes this shared VM's multi-millisecond stalls far less
/// likely to trip a watchdog before the injected fault does.
const PERIOD: f64 = 4e-3;

/// The real-time tests here measure reactions in periods: they run one at a time, so that they do
/// not take the two cores from each other.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

#[test]
fn one_percent_of_drive_frames_dropped_the_scenario_completes_and_every_drop_is_counted() {
    let _serial = serial();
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

/// This shared VM sometimes holds a thread for several periods, which trips the very watchdogs
/// these tests exercise before the injected fault does. An attempt disturbed that way (the run
/// ended before the fault was injected, or for another cause) is repeated, up to five times;
/// whenever the injected fault did happen, its reaction is asserted.
const ATTEMPTS: usize = 5;

#[test]
fn a_burst_of_dropped_controller_frames_trips_the_drive_watchdogs_within_n_plus_one_periods() {
    let _serial = serial();
    for attempt in 0..ATTEMPTS {
        let bus = private_udp_bus(32 + attempt as u16 * 10);
        let mut cfg = emulator_config(&[1, 2, 3, 4, 5, 6], false);
        cfg.watchdog_periods = 3;
        let (emulator, stop_emulator) = spawn_emulator(&bus, cfg);
        let inner = BusSpec::parse(&bus).unwrap().open().unwrap();
        // About 8 frames a cycle: SYNCs among frames 3000..3400 are dropped (~50 periods).
        let mut t = bridge::faults::FaultyTransport::new(inner, bridge::faults::FaultSpec::parse("burst=2000+400,only=sync").unwrap());
        let opts = RunOptions { period_s: PERIOD, cycles: 1000, max_missed_cycles: 1000, ..RunOptions::default() };
        let (_, outcome, _) = run_controller_opts(&mut t, LawKind::Ftsm, &opts, &AtomicBool::new(false), true).unwrap();
        stop_emulator.store(true, Ordering::Relaxed);
        let report = emulator.join().unwrap().unwrap();
        let burst_reached = t.counters.dropped > 0;
        let sync_faults: Vec<_> = report.fault_log.iter().filter(|f| f.2 == emcy_code::SYNC_TIMEOUT).collect();
        if !burst_reached || report.fault_log.iter().any(|f| f.2 != emcy_code::SYNC_TIMEOUT) {
            println!("attempt {attempt} disturbed: {:?}", outcome.stop_reason);
            continue;
        }
        // Every drive faulted for the missing SYNC within N+1 periods of its last SYNC, told the
        // controller by EMCY, and the run stopped in the safe state.
        assert_eq!(sync_faults.len(), 6, "{:?}", report.fault_log);
        let worst = sync_faults.iter().map(|f| f.3.as_secs_f64() / PERIOD).fold(0.0, f64::max);
        println!("SYNC burst: every drive faulted at most {worst:.2} periods after its last SYNC");
        assert!(worst <= 4.0, "{worst:.2} periods");
        assert_eq!(outcome.stop_cause, Some(StopCause::Emcy), "{:?}", outcome.stop_reason);
        assert!(outcome.stop_reason.as_deref().unwrap().contains("0x8100"));
        return;
    }
    panic!("every attempt was disturbed by the machine's scheduling");
}

#[test]
fn a_killed_emulator_is_noticed_within_m_plus_one_periods_and_a_new_one_is_taken_up() {
    let _serial = serial();
    for attempt in 0..ATTEMPTS {
        let bus = private_udp_bus(33 + attempt as u16 * 10);
        let (emulator, stop_emulator) = spawn_emulator(&bus, emulator_config(&[1, 2, 3, 4, 5, 6], false));
        let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
        let opts = RunOptions { period_s: PERIOD, cycles: 5000, max_missed_cycles: 3, ..RunOptions::default() };
        let killer = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(800));
            stop_emulator.store(true, Ordering::Relaxed);
            Instant::now()
        });
        let (_, outcome, ended) = run_controller_opts(t.as_mut(), LawKind::Ftsm, &opts, &AtomicBool::new(false), true).unwrap();
        let killed = killer.join().unwrap();
        emulator.join().unwrap().unwrap();
        if ended < killed || outcome.stop_cause != Some(StopCause::FeedbackMissing) {
            println!("attempt {attempt} disturbed: {:?}", outcome.stop_reason);
            continue;
        }
        // Reaction in periods of the protocol: from the last cycle with all feedback to the stop.
        // cycles_run is the index of the cycle that stopped (it did not complete).
        let periods = outcome.cycles_run - outcome.last_complete_cycle.unwrap();
        let wall = ended.duration_since(killed).as_secs_f64() / PERIOD;
        println!("emulator killed: safe state after {periods} cycles without feedback ({wall:.1} periods of wall time)");
        assert_eq!(periods, (opts.max_missed_cycles + 1) as u64, "stops on the (M+1)-th missing cycle");
        // A new emulator: the same controller (transport, process) starts it up and runs.
        let (emulator, _) = spawn_emulator(&bus, emulator_config(&[1, 2, 3, 4, 5, 6], true));
        let opts = RunOptions { cycles: 300, lockstep: true, ..RunOptions::default() };
        let (_, outcome, _) = run_controller_opts(t.as_mut(), LawKind::Ftsm, &opts, &AtomicBool::new(false), true).unwrap();
        assert_eq!((outcome.stop_reason, outcome.cycles_run), (None, 300));
        emulator.join().unwrap().unwrap();
        return;
    }
    panic!("every attempt was disturbed by the machine's scheduling");
}

#[test]
fn a_killed_controller_leaves_every_drive_braked_within_n_plus_one_periods_and_a_new_one_recovers_them() {
    let _serial = serial();
    for attempt in 0..ATTEMPTS {
        let bus = private_udp_bus(34 + attempt as u16 * 10);
        let mut cfg = emulator_config(&[1, 2, 3, 4, 5, 6], false);
        cfg.watchdog_periods = 3;
        let (emulator, stop_emulator) = spawn_emulator(&bus, cfg);
        let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
        let opts = RunOptions { period_s: PERIOD, cycles: 250, ..RunOptions::default() };
        // "Killed": the cyclic phase ends and nothing more is sent — no quick stop, no NMT stop.
        let (_, outcome, gone) = run_controller_opts(t.as_mut(), LawKind::Ftsm, &opts, &AtomicBool::new(false), false).unwrap();
        if outcome.stop_reason.is_some() {
            println!("attempt {attempt} disturbed: {:?}", outcome.stop_reason);
            stop_emulator.store(true, Ordering::Relaxed);
            emulator.join().unwrap().unwrap();
            continue;
        }
        std::thread::sleep(Duration::from_millis(100));
        // A new controller finds the drives in Fault, resets them and runs.
        let opts2 = RunOptions { period_s: PERIOD, cycles: 100, lockstep: false, max_missed_cycles: 1000, ..RunOptions::default() };
        let second = run_controller_opts(t.as_mut(), LawKind::Ftsm, &opts2, &AtomicBool::new(false), true);
        stop_emulator.store(true, Ordering::Relaxed);
        let report = emulator.join().unwrap().unwrap();
        let faults: Vec<_> = report.fault_log.iter().filter(|f| f.1 > gone && f.1 < gone + Duration::from_millis(100)).collect();
        assert_eq!(faults.len(), 6, "every drive faulted after the controller was gone: {:?}", report.fault_log);
        assert!(faults.iter().all(|f| f.2 == emcy_code::SYNC_TIMEOUT));
        // Reaction from the drive's own view: its last SYNC to its fault (and brake).
        let worst = faults.iter().map(|f| f.3.as_secs_f64() / PERIOD).fold(0.0, f64::max);
        let wall = faults.iter().map(|f| f.1.duration_since(gone).as_secs_f64() / PERIOD).fold(0.0, f64::max);
        println!("controller killed: every drive braked at most {worst:.2} periods after its last SYNC ({wall:.1} periods after the controller's last cycle)");
        assert!(worst <= 3.0 + 1.0, "{worst:.2} periods");
        let (_, outcome2, _) = second.expect("the second controller started the faulted drives up again");
        assert!(outcome2.cycles_run > 0, "{:?}", outcome2.stop_reason);
        return;
    }
    panic!("every attempt was disturbed by the machine's scheduling");
}

fn lockstep_opts(cycles: u64) -> RunOptions {
    RunOptions { cycles, lockstep: true, lockstep_feedback_timeout: Duration::from_millis(20), ..RunOptions::default() }
}

#[test]
fn lost_drive_heartbeats_end_the_run_in_the_safe_state() {
    let _serial = serial();
    let bus = private_udp_bus(61);
    // The drives' first heartbeats pass (start-up needs them); every later one is dropped.
    let (emulator, _) = spawn_faulty_emulator(&bus, emulator_config(&[1, 2, 3, 4, 5, 6], true), "burst=400+1000000000,only=heartbeat");
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    let (_, outcome, _) = run_controller_opts(t.as_mut(), LawKind::Ftsm, &lockstep_opts(3000), &AtomicBool::new(false), true).unwrap();
    emulator.join().unwrap().unwrap();
    assert_eq!(outcome.stop_cause, Some(StopCause::HeartbeatLost), "{:?}", outcome.stop_reason);
    assert!(outcome.stop_reason.unwrap().contains("heartbeat lost"));
}

#[test]
fn corrupted_feedback_is_caught_as_implausible_and_never_applied() {
    let _serial = serial();
    let bus = private_udp_bus(62);
    let (emulator, _) = spawn_faulty_emulator(&bus, emulator_config(&[1, 2, 3, 4, 5, 6], true), "corrupt=0.02,only=tpdo,seed=5");
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    let (cycle, outcome, _) = run_controller_opts(t.as_mut(), LawKind::Ftsm, &lockstep_opts(3000), &AtomicBool::new(false), true).unwrap();
    emulator.join().unwrap().unwrap();
    // Cut-short frames are counted as undecodable; a flipped high bit is a jump the rig cannot make.
    assert_eq!(outcome.stop_cause, Some(StopCause::FeedbackJump), "{:?}", outcome.stop_reason);
    // The implausible value never reached the law: the last recorded measurement is sane.
    let last = cycle.last.unwrap();
    assert!(last.joint_error.amax() < 0.01, "{}", last.joint_error);
}

#[test]
fn a_bus_off_error_frame_ends_the_run_in_the_safe_state() {
    let _serial = serial();
    let bus = private_udp_bus(63);
    let (emulator, _) = spawn_emulator(&bus, emulator_config(&[1, 2, 3, 4, 5, 6], true));
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    let mut other = BusSpec::parse(&bus).unwrap().open().unwrap();
    let injector = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(700));
        // What SocketCAN delivers when the controller goes bus-off (CAN_ERR_BUSOFF = 0x40).
        other.send(&bridge::frame::Frame::error_frame(0x40, &[0; 8])).unwrap();
    });
    let (_, outcome, _) = run_controller_opts(t.as_mut(), LawKind::Ftsm, &lockstep_opts(5000), &AtomicBool::new(false), true).unwrap();
    injector.join().unwrap();
    emulator.join().unwrap().unwrap();
    assert_eq!(outcome.stop_cause, Some(StopCause::BusOff), "{:?}", outcome.stop_reason);
    assert_eq!(outcome.bus_errors, 1);
}

#[test]
fn a_command_of_the_wrong_length_or_from_a_stranger_is_dropped_counted_and_not_applied() {
    let _serial = serial();
    let bus = private_udp_bus(64);
    let (emulator, stop) = spawn_emulator(&bus, emulator_config(&[1, 2, 3, 4, 5, 6], true));
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    // Wait for the drives, then send malformed commands before any run.
    controller::run::wait_for_nodes(t.as_mut(), &bridge::canopen::BusConfig::default_six(), Duration::from_secs(5)).unwrap();
    t.send(&bridge::frame::Frame::new(0x201, &[0x0F, 0x00, 0x10]).unwrap()).unwrap(); // RPDO1, 3 bytes
    t.send(&bridge::frame::Frame::new(0x209, &[0x0F, 0x00, 0x10, 0x00]).unwrap()).unwrap(); // node 9
    t.send(&bridge::frame::Frame::build(0x201, true, false, &[0x0F, 0x00, 0x10, 0x00]).unwrap()).unwrap(); // 29-bit
    std::thread::sleep(Duration::from_millis(100));
    stop.store(true, Ordering::Relaxed);
    let report = emulator.join().unwrap().unwrap();
    assert_eq!(report.undecoded.total(), 3, "{:?}", report.undecoded);
    assert_eq!(report.commands, 0, "none was applied");
}
