//! Faults: injected on the bus, or a process gone. Each test injects the fault and measures the
//! reaction in periods; the table in docs/faults.md comes from these measurements.
//!
//! The stop cause and the reaction bound are asserted on every attempt. An attempt is repeated
//! only on evidence of the host's scheduling measured apart from the outcome (the controller's
//! longest cycle-to-cycle period, how long the emulator's drive loop was held past its wake-up or
//! a frame waited in its socket), and every repeat is written to `target/test-retries.log`, which
//! `scripts/test.sh` prints. A test whose every attempt was disturbed is NOT JUDGED (logged there
//! and counted by `scripts/test.sh`), neither passed nor failed by a host stall: the same reaction
//! is judged deterministically on the modelled bus (`modelled_faults.rs`).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use bridge::transport::BusSpec;
use controller::bus_port::RunOptions;
use controller::control_loop::LoopOutcome;
use controller::laws::LawKind;
use controller::supervisor::StopCause;
use hil_tests::*;
use plant_emulator::emulator::{emcy_code, EmulatorReport};

/// The real-time fault tests run the production rate, 1 kHz, with the paper's law.
const PERIOD: f64 = 1e-3;
/// The drives' watchdog and the controller's missing-feedback limit, in periods: 30, so that this
/// VM's host stalls (~10 ms, every 100 ms while the loop runs) do not trip them by themselves.
/// (The watchdogs count periods; the production default of 3 is the same code.) A slower rate
/// is no way out: the laws are tuned for 1 kHz and chatter into the over-force fault at 250 Hz.
const N: u32 = 30;

/// The real-time tests here measure reactions in periods: they run one at a time (with every
/// other real-time test of the binary), so that they do not take the two cores from each other.
fn serial() -> std::sync::RwLockWriteGuard<'static, ()> {
    one_real_time_test_at_a_time()
}

const ATTEMPTS: usize = 5;

/// A stale force held this long can move a leg past the supervisor's plausible 2 m/s by itself
/// (seen after 6.6 ms of held forces on this VM): an implausible-feedback stop after such a gap
/// between a drive's commands is the host's, not a fault of the reaction under test.
const STALE_FORCE_RUNAWAY_S: f64 = 0.005;

/// Host stalls that can decide the outcome by themselves: the controller sending nothing for `N`
/// periods or the emulator held for `N − 1` (either trips a watchdog) — past a wake-up, or with
/// frames waiting in its socket (the kernel's receive stamp to handling) —, or a drive's loop held
/// for more than a period just when it judged a fault (its reaction is then late by the stall),
/// or an implausible-feedback stop after a drive held its force longer than
/// `STALE_FORCE_RUNAWAY_S` without a new command. Measured apart from the outcome under test
/// (by the drives' receive stamps and the loops' own clocks); None when the attempt was not
/// disturbed.
fn host_stall(outcome: &LoopOutcome, emulator: &EmulatorReport) -> Option<String> {
    let longest_period_s = outcome.latencies.period.max() as f64 * 1e-9;
    let held_s = emulator.max_held.as_secs_f64();
    let queued_s = emulator_queue_wait_s(emulator);
    let held_at_fault_s = emulator.fault_log.iter().map(|f| f.held_for.as_secs_f64()).fold(0.0, f64::max);
    if longest_period_s > N as f64 * PERIOD {
        Some(format!("the controller's longest period was {:.1} ms (> {N} periods)", longest_period_s * 1e3))
    } else if held_s > (N - 1) as f64 * PERIOD {
        Some(format!("the emulator's drive loop was held {:.1} ms past its wake-up (> {} periods)", held_s * 1e3, N - 1))
    } else if queued_s > (N - 1) as f64 * PERIOD {
        Some(format!("a frame waited {:.1} ms in the emulator's socket before its thread ran (> {} periods)", queued_s * 1e3, N - 1))
    } else if outcome.stop_cause() == Some(StopCause::FeedbackJump) && emulator.max_command_gap_us * 1e-6 > STALE_FORCE_RUNAWAY_S {
        Some(format!("a drive went {:.1} ms without a command while enabled (its last force moved the plant; > {:.0} ms)", emulator.max_command_gap_us * 1e-3, STALE_FORCE_RUNAWAY_S * 1e3))
    } else if held_at_fault_s > PERIOD {
        Some(format!("a drive judged its fault {:.1} ms late, held by the host (> 1 period)", held_at_fault_s * 1e3))
    } else {
        None
    }
}

#[test]
fn one_percent_of_drive_frames_dropped_the_scenario_completes_and_every_drop_is_counted() {
    let _serial = serial();
    let bus = private_udp_bus(31);
    let (emulator, _) = spawn_faulty_emulator(&bus, emulator_config(&[1, 2, 3, 4, 5, 6], true), "drop=0.01,seed=42");
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    // Lockstep, so the count is exact and the run cannot be cut short by scheduling; a dropped
    // TPDO1 is declared missing after 20 ms.
    let opts = RunOptions { lockstep: true, lockstep_feedback_timeout: Duration::from_millis(20), ..RunOptions::default() };
    let (cycle, outcome, _) = run_controller_opts(t.as_mut(), LawKind::Ftsm, 1e-3, 6000, &opts, &AtomicBool::new(false), false).unwrap();
    // NMT stop alone ends the emulator: the safe stop's SYNCs would draw more TPDO1s to drop.
    t.send(&bridge::canopen::BusConfig::default_six().encode(&bridge::canopen::Message::Nmt { command: bridge::canopen::NmtCommand::Stop, node: None })).unwrap();
    let (report, dropped) = emulator.join().unwrap().unwrap();
    assert_eq!(outcome.stop_reason(), None);
    assert_eq!(outcome.cycles_run, 6000);
    let tpdo1_dropped = dropped[0x180 >> 7];
    assert!(tpdo1_dropped > 250 && tpdo1_dropped < 500, "about 1 % of 36 000 TPDO1: {tpdo1_dropped}");
    assert_eq!(outcome.counts.missed_feedback, tpdo1_dropped, "every dropped TPDO1 is counted as missed feedback");
    assert_eq!(report.syncs, 6000);
    // Held feedback for one cycle costs little: the tracking stays within Table 3's range.
    let worst = cycle.metrics.max_abs_joint_error_m.iter().copied().fold(0.0, f64::max);
    assert!(worst < 0.006, "worst joint error {worst}");
}

#[test]
fn a_burst_of_dropped_controller_frames_trips_the_drive_watchdogs_within_n_plus_one_periods() {
    let _serial = serial();
    let name = "a_burst_of_dropped_controller_frames_trips_the_drive_watchdogs";
    for attempt in 0..ATTEMPTS {
        let bus = private_udp_bus(32 + attempt as u16 * 10);
        let mut cfg = emulator_config(&[1, 2, 3, 4, 5, 6], false);
        cfg.watchdog_periods = N;
        let (emulator, stop_emulator) = spawn_emulator(&bus, cfg);
        let inner = BusSpec::parse(&bus).unwrap().open().unwrap();
        // About 8 frames a cycle: the SYNCs among frames 800..1600 are dropped (~100 periods > N).
        let mut t = bridge::faults::FaultyTransport::new(inner, bridge::faults::FaultSpec::parse("burst=800+800,only=sync").unwrap());
        let opts = RunOptions { max_missed_cycles: 1000, ..RunOptions::default() };
        let (_, outcome, _) = run_controller_opts(&mut t, LawKind::Ftsm, PERIOD, 1000, &opts, &AtomicBool::new(false), true).unwrap();
        stop_emulator.store(true, Ordering::Relaxed);
        let report = emulator.join().unwrap().unwrap();
        if let Some(evidence) = host_stall(&outcome, &report) {
            log_retry(name, attempt, &evidence);
            continue;
        }
        // Every drive faulted for the missing SYNC, and nothing else, within N+1 periods of its
        // last SYNC, told the controller by EMCY, and the run stopped in the safe state.
        assert!(t.counters.dropped > 0, "the burst was reached");
        assert!(report.fault_log.iter().all(|f| f.code == emcy_code::SYNC_TIMEOUT), "{:?}", report.fault_log);
        assert_eq!(report.fault_log.len(), 6, "{:?}", report.fault_log);
        let worst = report.fault_log.iter().map(|f| f.since_last_sync.as_secs_f64() / PERIOD).fold(0.0, f64::max);
        println!("SYNC burst: every drive faulted at most {worst:.2} periods after its last SYNC");
        assert!(worst <= (N + 1) as f64, "{worst:.2} periods");
        assert_eq!(outcome.stop_cause(), Some(StopCause::Emcy), "{:?}", outcome.stop_reason());
        assert!(outcome.stop_reason().unwrap().contains("0x8100"));
        return;
    }
    not_judged(name, ATTEMPTS);
}

#[test]
fn a_killed_emulator_is_noticed_within_m_plus_one_periods_and_a_new_one_is_taken_up() {
    let _serial = serial();
    let name = "a_killed_emulator_is_noticed_within_m_plus_one_periods";
    for attempt in 0..ATTEMPTS {
        let bus = private_udp_bus(33 + attempt as u16 * 10);
        let mut cfg = emulator_config(&[1, 2, 3, 4, 5, 6], false);
        cfg.watchdog_periods = N;
        let (emulator, stop_emulator) = spawn_emulator(&bus, cfg);
        let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
        let opts = RunOptions { max_missed_cycles: N, ..RunOptions::default() };
        let killer = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(800));
            stop_emulator.store(true, Ordering::Relaxed);
            bridge::timing::now_ns()
        });
        let (_, outcome, ended) = run_controller_opts(t.as_mut(), LawKind::Ftsm, PERIOD, 5000, &opts, &AtomicBool::new(false), true).unwrap();
        let killed = killer.join().unwrap();
        let report = emulator.join().unwrap().unwrap();
        if let Some(evidence) = host_stall(&outcome, &report) {
            log_retry(name, attempt, &evidence);
            continue;
        }
        assert_eq!(outcome.stop_cause(), Some(StopCause::FeedbackMissing), "{:?}", outcome.stop_reason());
        assert!(ended >= killed, "the run stopped before the emulator was killed: {:?}", outcome.stop_reason());
        // Reaction in cycles of the protocol: from the last cycle with all feedback to the stop
        // (cycles_run is the index of the cycle that stopped; periods a stall took whole advanced
        // the index without a cycle, and are not cycles the controller waited through).
        let periods = outcome.cycles_run - outcome.last_complete_cycle.unwrap() - outcome.missed_since_complete;
        let wall = ended.saturating_sub(killed) as f64 * 1e-9 / PERIOD;
        println!("emulator killed: safe state after {periods} cycles without feedback ({wall:.1} periods of wall time)");
        assert_eq!(periods, (N + 1) as u64, "stops on the (M+1)-th missing cycle");
        // A new emulator: the same controller (transport, process) starts it up and runs.
        let (emulator, _) = spawn_emulator(&bus, emulator_config(&[1, 2, 3, 4, 5, 6], true));
        let opts = RunOptions { lockstep: true, ..RunOptions::default() };
        let (_, outcome, _) = run_controller_opts(t.as_mut(), LawKind::Ftsm, 1e-3, 300, &opts, &AtomicBool::new(false), true).unwrap();
        assert_eq!((outcome.stop_reason(), outcome.cycles_run), (None, 300));
        emulator.join().unwrap().unwrap();
        return;
    }
    not_judged(name, ATTEMPTS);
}

#[test]
fn a_killed_controller_leaves_every_drive_braked_within_n_plus_one_periods_and_a_new_one_recovers_them() {
    let _serial = serial();
    let name = "a_killed_controller_leaves_every_drive_braked";
    for attempt in 0..ATTEMPTS {
        let bus = private_udp_bus(34 + attempt as u16 * 10);
        let mut cfg = emulator_config(&[1, 2, 3, 4, 5, 6], false);
        cfg.watchdog_periods = N;
        let (emulator, stop_emulator) = spawn_emulator(&bus, cfg);
        let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
        // "Killed": the cyclic phase ends and nothing more is sent — no quick stop, no NMT stop.
        let (_, outcome, gone) = run_controller_opts(t.as_mut(), LawKind::Ftsm, PERIOD, 300, &RunOptions { max_missed_cycles: N, ..RunOptions::default() }, &AtomicBool::new(false), false).unwrap();
        std::thread::sleep(Duration::from_millis(100));
        // A new controller finds the drives in Fault, resets them and runs.
        let opts2 = RunOptions { max_missed_cycles: 1000, ..RunOptions::default() };
        let second = run_controller_opts(t.as_mut(), LawKind::Ftsm, PERIOD, 100, &opts2, &AtomicBool::new(false), true);
        stop_emulator.store(true, Ordering::Relaxed);
        let report = emulator.join().unwrap().unwrap();
        if let Some(evidence) = host_stall(&outcome, &report) {
            log_retry(name, attempt, &evidence);
            continue;
        }
        assert_eq!(outcome.stop_reason(), None, "the first controller ran all its cycles");
        let faults: Vec<_> = report.fault_log.iter().filter(|f| f.at_ns > gone && f.at_ns < gone + 100_000_000).collect();
        assert_eq!(faults.len(), 6, "every drive faulted after the controller was gone: {:?}", report.fault_log);
        assert!(faults.iter().all(|f| f.code == emcy_code::SYNC_TIMEOUT), "{faults:?}");
        // Reaction from the drive's own view: its last SYNC to its fault (and brake).
        let worst = faults.iter().map(|f| f.since_last_sync.as_secs_f64() / PERIOD).fold(0.0, f64::max);
        let wall = faults.iter().map(|f| (f.at_ns - gone) as f64 * 1e-9 / PERIOD).fold(0.0, f64::max);
        println!("controller killed: every drive braked at most {worst:.2} periods after its last SYNC ({wall:.1} periods after the controller's last cycle)");
        assert!(worst <= (N + 1) as f64, "{worst:.2} periods");
        let (_, outcome2, _) = second.expect("the second controller started the faulted drives up again");
        assert!(outcome2.cycles_run > 0, "{:?}", outcome2.stop_reason());
        return;
    }
    not_judged(name, ATTEMPTS);
}

fn lockstep_opts() -> RunOptions {
    RunOptions { lockstep: true, lockstep_feedback_timeout: Duration::from_millis(20), ..RunOptions::default() }
}

#[test]
fn lost_drive_heartbeats_end_the_run_in_the_safe_state() {
    let _serial = serial();
    let bus = private_udp_bus(61);
    // The drives' first heartbeats pass (start-up needs them); every later one is dropped.
    let (emulator, _) = spawn_faulty_emulator(&bus, emulator_config(&[1, 2, 3, 4, 5, 6], true), "burst=400+1000000000,only=heartbeat");
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    let (_, outcome, _) = run_controller_opts(t.as_mut(), LawKind::Ftsm, 1e-3, 60_000, &lockstep_opts(), &AtomicBool::new(false), true).unwrap();
    emulator.join().unwrap().unwrap();
    assert_eq!(outcome.stop_cause(), Some(StopCause::HeartbeatLost), "{:?}", outcome.stop_reason());
    assert!(outcome.stop_reason().unwrap().contains("heartbeat lost"));
}

#[test]
fn corrupted_feedback_is_caught_as_implausible_and_never_applied() {
    let _serial = serial();
    let bus = private_udp_bus(62);
    let (emulator, _) = spawn_faulty_emulator(&bus, emulator_config(&[1, 2, 3, 4, 5, 6], true), "corrupt=0.02,only=tpdo,seed=5");
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    let (cycle, outcome, _) = run_controller_opts(t.as_mut(), LawKind::Ftsm, 1e-3, 60_000, &lockstep_opts(), &AtomicBool::new(false), true).unwrap();
    emulator.join().unwrap().unwrap();
    // Cut-short frames are counted as undecodable; a flipped high bit is a jump the rig cannot make.
    assert_eq!(outcome.stop_cause(), Some(StopCause::FeedbackJump), "{:?}", outcome.stop_reason());
    // The implausible value never reached the law: the last recorded measurement is sane.
    let last = cycle.last.unwrap();
    assert!(last.joint_error.amax() < 0.01, "{}", last.joint_error);
}

#[test]
fn a_bus_off_error_frame_ends_the_run_in_the_safe_state() {
    // Real time: the helper holds the cores alone (serial()).
    // What SocketCAN delivers when the controller goes bus-off (CAN_ERR_BUSOFF = 0x40).
    an_error_frame_ends_the_run_in_the_safe_state(63, bridge::frame::Frame::error_frame(0x40, &[0; 8]), StopCause::BusOff);
}

#[test]
fn an_error_passive_interface_ends_the_run_in_the_safe_state() {
    // Real time: the helper holds the cores alone (serial()).
    // CAN_ERR_CRTL with CAN_ERR_CRTL_TX_PASSIVE in data[1], as an SJA1000 reports it.
    let frame = bridge::frame::Frame::error_frame(bridge::can_error::CRTL, &[0, bridge::can_error::crtl::TX_PASSIVE, 0, 0, 0, 0, 0, 0]);
    an_error_frame_ends_the_run_in_the_safe_state(64, frame, StopCause::ErrorPassive);
}

fn an_error_frame_ends_the_run_in_the_safe_state(salt: u16, error_frame: bridge::frame::Frame, cause: StopCause) {
    let _serial = serial();
    let bus = private_udp_bus(salt);
    let (emulator, _) = spawn_emulator(&bus, emulator_config(&[1, 2, 3, 4, 5, 6], true));
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    let mut other = BusSpec::parse(&bus).unwrap().open().unwrap();
    let injector = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(700));
        other.send(&error_frame).unwrap();
    });
    let (_, outcome, _) = run_controller_opts(t.as_mut(), LawKind::Ftsm, 1e-3, 60_000, &lockstep_opts(), &AtomicBool::new(false), true).unwrap();
    injector.join().unwrap();
    emulator.join().unwrap().unwrap();
    assert_eq!(outcome.stop_cause(), Some(cause), "{:?}", outcome.stop_reason());
    assert_eq!(outcome.counts.bus_errors, 1);
}

#[test]
fn a_command_of_the_wrong_length_or_from_a_stranger_is_dropped_counted_and_not_applied() {
    let _serial = serial();
    let bus = private_udp_bus(64);
    let (emulator, stop) = spawn_emulator(&bus, emulator_config(&[1, 2, 3, 4, 5, 6], true));
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    // Wait for the drives, then send malformed commands before any run.
    controller::startup::wait_for_nodes(t.as_mut(), &bridge::canopen::BusConfig::default_six(), Duration::from_secs(5)).unwrap();
    t.send(&bridge::frame::Frame::new(0x201, &[0x0F, 0x00, 0x10]).unwrap()).unwrap(); // RPDO1, 3 bytes
    t.send(&bridge::frame::Frame::new(0x209, &[0x0F, 0x00, 0x10, 0x00]).unwrap()).unwrap(); // node 9
    t.send(&bridge::frame::Frame::build(0x201, true, false, &[0x0F, 0x00, 0x10, 0x00]).unwrap()).unwrap(); // 29-bit
    std::thread::sleep(Duration::from_millis(100));
    stop.store(true, Ordering::Relaxed);
    let report = emulator.join().unwrap().unwrap();
    assert_eq!(report.undecoded.total(), 3, "{:?}", report.undecoded);
    assert_eq!(report.commands, 0, "none was applied");
}
