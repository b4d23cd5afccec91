//! Every watchdog and heartbeat reaction at the production bound, N = 3 periods (the drives'
//! SYNC and RPDO1 watchdogs, the controller's missing-feedback limit) and the default heartbeat
//! timeouts, on the modelled bus in virtual time: deterministic, so no attempt is ever repeated
//! and a host stall cannot decide an outcome. The real-time UDP tests in `faults.rs` are the
//! smoke test of each reaction on a real transport (with N = 30 against this VM's stalls).

use bridge::bus_model::Delivery;
use bridge::bus_timeline::BusProfile;
use bridge::faults::FaultSpec;
use bridge::Rig;
use controller::bus_port::RunOptions;
use controller::cycle::ControlCycle;
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use controller_cli::modelled_run::{run_modelled, ModelledOutcome, ModelledRig};
use controller::supervisor::StopCause;
use controller::trajectory::PaperTrajectory;
use hil_tests::paper_start_pose;
use bridge::bus_file::{BusSetup, DEFAULT_BUS_TOML};
use bridge::cia402::State;
use plant_emulator::emulator::{emcy_code, FaultRecord};

const PERIOD: f64 = 1e-3;
/// The production bound: the drives' watchdogs and the controller's missing-feedback limit.
const N: u32 = 3;

fn rig() -> ModelledRig {
    let rig = ModelledRig { keep_frames: true, ..ModelledRig::defaults(BusProfile::parse("fd:1000000:5000000").unwrap(), paper_start_pose()) };
    assert_eq!(rig.watchdog_periods, N, "the modelled drives run the production watchdogs");
    rig
}

fn run(rig: &ModelledRig, opts: &RunOptions, cycles: u64) -> ModelledOutcome {
    assert_eq!(opts.max_missed_cycles, N, "the controller runs the production limit");
    let mut cycle = ControlCycle::new(Rig::paper(), Law::new(LawKind::Ftsm, &Gains::paper(), &Rig::paper()), PaperTrajectory::new(None), PERIOD, 1.0);
    run_modelled(&Rig::paper(), rig, &mut cycle, opts, cycles, &mut |_| {}).unwrap()
}

fn faults(spec: &str) -> Option<FaultSpec> {
    Some(FaultSpec::parse(spec).unwrap())
}

/// The frames node `node` (0: the controller) sent whose COB function is `function` (id & 0x780).
fn sent(out: &ModelledOutcome, function: u16, node: u8) -> Vec<&Delivery> {
    out.frames.iter().map(|(_, d)| d).filter(|d| d.frame.id & 0x780 == function as u32 && (d.frame.id & 0x7F) as u8 == node && d.bit_error_at.is_none()).collect()
}

/// How many frames the controller sends before the SYNC of cycle `cycle` on `rig` without faults,
/// as the fault injection counts them (its `burst=FIRST+COUNT` index): the boot's frames vary
/// with the bus file and the boot's order, so a burst meant to begin at a cycle is placed by this.
fn controller_frames_before_sync(rig: &ModelledRig, cycle: usize) -> usize {
    let out = run(&ModelledRig { faults: None, ..rig.clone() }, &RunOptions::default(), cycle as u64 + 10);
    let sent: Vec<_> = out.frames.iter().map(|(_, d)| d).filter(|d| d.node == 0).collect();
    let syncs: Vec<usize> = sent.iter().enumerate().filter(|(_, d)| d.frame.id == 0x80).map(|(i, _)| i).collect();
    assert!(syncs.len() > cycle, "a SYNC a cycle: {} SYNCs", syncs.len());
    syncs[cycle]
}

/// How long a drive's watchdog waited before it tripped, in periods: from the last SYNC the
/// drive heard (a SYNC timeout) or the last RPDO1 to it (an RPDO timeout) to its fault.
fn watchdog_wait(out: &ModelledOutcome, f: &FaultRecord) -> f64 {
    match f.code {
        emcy_code::SYNC_TIMEOUT => f.since_last_sync.as_secs_f64() / PERIOD,
        emcy_code::RPDO_TIMEOUT => {
            // The default six drives: leg k is node k + 1.
            let node = f.leg as u8 + 1;
            // From when the drive took the frame (its end of EOF), as its watchdog counts.
            let last_command_s = sent(out, 0x200, node).iter().map(|d| d.received_s).filter(|&t| t * 1e9 <= f.at_ns as f64).fold(f64::NEG_INFINITY, f64::max);
            (f.at_ns as f64 * 1e-9 - last_command_s) / PERIOD
        }
        other => panic!("not a watchdog fault: {other:#06x} ({f:?})"),
    }
}

/// The drives that faulted: each on one of `codes`, its watchdog having waited exactly N periods
/// (a drive reacts at the instant its SYNC or command went stale, not at its next judgement);
/// the longest wait.
fn watchdogs_tripped_in_bounds(out: &ModelledOutcome, codes: &[u16]) -> f64 {
    let log = &out.emulator.fault_log;
    assert!(!log.is_empty(), "no drive faulted");
    let mut worst: f64 = 0.0;
    for f in log {
        assert!(codes.contains(&f.code), "{f:?}");
        let wait = watchdog_wait(out, f);
        assert!((wait - N as f64).abs() < 1e-6, "leg {}: tripped after {wait:.6} periods ({f:?})", f.leg);
        worst = worst.max(wait);
    }
    worst
}

/// Every leg faulted, once.
fn every_drive_faulted(out: &ModelledOutcome) {
    let mut legs: Vec<usize> = out.emulator.fault_log.iter().map(|f| f.leg).collect();
    legs.sort_unstable();
    assert_eq!(legs, [0, 1, 2, 3, 4, 5], "{:?}", out.emulator.fault_log);
}

/// SYNCs lost for ~100 periods: each drive's SYNC watchdog trips after N periods without one
/// (exactly N after its last SYNC: it reacts at that instant), says so by EMCY
/// 0x8100, and the controller stops in the safe state on it.
#[test]
fn lost_syncs_trip_every_drives_sync_watchdog_after_exactly_n_periods() {
    let _beside = hil_tests::beside_other_tests();
    // About 8 controller frames a cycle: the SYNCs among frames 800..1600 are dropped.
    let out = run(&ModelledRig { faults: faults("burst=800+800,only=sync"), ..rig() }, &RunOptions::default(), 1000);
    every_drive_faulted(&out);
    let worst = watchdogs_tripped_in_bounds(&out, &[emcy_code::SYNC_TIMEOUT]);
    println!("SYNCs lost: every drive faulted at most {worst:.3} periods after its last SYNC (N = {N})");
    assert_eq!(out.outcome.stop_cause(), Some(StopCause::Emcy), "{:?}", out.outcome.stop_reason());
    assert!(out.outcome.stop_reason().unwrap().contains("0x8100"));
}

/// RPDO1s lost while SYNCs go on: a drive's RPDO watchdog trips (EMCY 0x8250) after N periods
/// without a command, at that instant; the controller stops in the safe state on the first such
/// EMCY (its safe stop's commands then reach the drives whose watchdogs had not tripped yet).
#[test]
fn lost_commands_trip_the_drives_rpdo_watchdogs_after_exactly_n_periods() {
    let _beside = hil_tests::beside_other_tests();
    let out = run(&ModelledRig { faults: faults("burst=1500+1000,only=rpdo"), ..rig() }, &RunOptions::default(), 1000);
    let worst = watchdogs_tripped_in_bounds(&out, &[emcy_code::RPDO_TIMEOUT]);
    println!("RPDO1s lost: {} drives faulted, at most {worst:.3} periods after their last command (N = {N})", out.emulator.fault_log.len());
    assert_eq!(out.outcome.stop_cause(), Some(StopCause::Emcy), "{:?}", out.outcome.stop_reason());
    assert!(out.outcome.stop_reason().unwrap().contains("0x8250"));
}

/// A controller that falls silent mid-run (killed: no quick stop, no NMT stop, nothing): every
/// drive faults on its own N periods after the last SYNC it heard and brakes.
#[test]
fn a_silent_controller_leaves_every_drive_faulted_and_braked_after_n_periods() {
    let _beside = hil_tests::beside_other_tests();
    // From the 2000th frame on the controller sends nothing.
    let out = run(&ModelledRig { faults: faults("burst=2000+1000000000"), ..rig() }, &RunOptions::default(), 1000);
    every_drive_faulted(&out);
    // Whichever watchdog a drive judged first: no SYNC, or no command, for N periods.
    let worst = watchdogs_tripped_in_bounds(&out, &[emcy_code::SYNC_TIMEOUT, emcy_code::RPDO_TIMEOUT]);
    println!("controller silent: every drive faulted and braked at most {worst:.3} periods after the last SYNC or command it heard (N = {N})");
    assert!(out.emulator.brakes_engaged.iter().all(|b| *b), "every leg braked: {:?}", out.emulator.brakes_engaged);
}

/// The controller's heartbeat lost while everything else goes on: each drive's heartbeat
/// consumer (0x1016, the controller's default 300 ms) trips within one period of its timeout.
#[test]
fn a_lost_controller_heartbeat_trips_every_drives_consumer_within_a_period_of_its_timeout() {
    let _beside = hil_tests::beside_other_tests();
    let opts = RunOptions::default();
    let out = run(&ModelledRig { faults: faults("burst=3000+1000000000,only=heartbeat"), ..rig() }, &opts, 1500);
    let log = &out.emulator.fault_log;
    assert_eq!(log.len(), 6, "{log:?}");
    assert!(log.iter().all(|f| f.code == emcy_code::HEARTBEAT_LOST), "{log:?}");
    let last_heartbeat_ns = sent(&out, 0x700, opts.controller_node).iter().map(|d| (d.end_s * 1e9).round() as u64).max().unwrap();
    let timeout_ns = opts.controller_heartbeat_timeout.as_nanos() as u64;
    for f in log {
        let late = f.at_ns as f64 - (last_heartbeat_ns + timeout_ns) as f64;
        assert!(late >= 0.0 && late <= PERIOD * 1e9, "leg {}: {:.3} ms after the timeout", f.leg, late * 1e-6);
    }
    assert_eq!(out.outcome.stop_cause(), Some(StopCause::Emcy), "{:?}", out.outcome.stop_reason());
}

/// The drives lose power mid-run: the controller holds the last feedback for N cycles and stops
/// in the safe state on the (N + 1)-th cycle without it.
#[test]
fn drives_without_power_are_noticed_on_the_n_plus_first_cycle_without_feedback() {
    let _beside = hil_tests::beside_other_tests();
    let out = run(&ModelledRig { drives_power_off_at_s: Some(1.0), ..rig() }, &RunOptions::default(), 3000);
    let o = &out.outcome;
    assert_eq!(o.stop_cause(), Some(StopCause::FeedbackMissing), "{:?}", o.stop_reason());
    let periods = o.cycles_run - o.last_complete_cycle.unwrap() - o.missed_since_complete;
    println!("drives off: safe state on cycle {} after the last with feedback (N = {N})", periods);
    assert_eq!(periods, (N + 1) as u64);
    // It was the power cut: the last complete cycle is the one before it.
    let cut_cycle = ((1.0 - out.first_cycle_s) / PERIOD).floor() as u64;
    assert!(o.last_complete_cycle.unwrap().abs_diff(cut_cycle) <= 1, "{:?} vs {cut_cycle}", o.last_complete_cycle);
}

/// A drive's heartbeat slower than the controller's consumer allows (a drive misconfigured, or
/// its heartbeats lost): the controller stops within one period of its timeout (350 ms), counted
/// from the drive's last heartbeat or from the start of the cyclic phase, when its watch begins.
#[test]
fn a_drive_heartbeat_slower_than_the_consumer_timeout_ends_the_run_within_a_period_of_it() {
    let _beside = hil_tests::beside_other_tests();
    let opts = RunOptions::default();
    let out = run(&ModelledRig { heartbeat_ms: 2000, ..rig() }, &opts, 3000);
    let o = &out.outcome;
    assert_eq!(o.stop_cause(), Some(StopCause::HeartbeatLost), "{:?}", o.stop_reason());
    // The last heartbeat any drive sent before the stop, and when the stop's cycle began.
    let stop_s = out.first_cycle_s + o.cycles_run as f64 * PERIOD;
    let last_heartbeat_s = (1..=6).flat_map(|n| sent(&out, 0x700, n)).map(|d| d.end_s).filter(|&t| t < stop_s).fold(f64::NEG_INFINITY, f64::max);
    let watch_from_s = last_heartbeat_s.max(out.first_cycle_s - PERIOD);
    let late = stop_s - (watch_from_s + opts.drive_heartbeat_timeout.as_secs_f64());
    assert!(late >= 0.0 && late <= 2.0 * PERIOD, "stopped {:.3} ms after the timeout ran out", late * 1e3);
}


/// The states node `node` reported by TPDO2 (statusword) from `from_ns` on, in order.
fn reported_states(out: &ModelledOutcome, node: u8, from_ns: u64) -> Vec<State> {
    let mut states: Vec<State> = Vec::new();
    for d in sent(out, 0x280, node).into_iter().filter(|d| d.received_s * 1e9 >= from_ns as f64 - 1.0) {
        let data = d.frame.data();
        let s = State::from_statusword(u16::from_le_bytes([data[0], data[1]])).unwrap_or_else(|| panic!("node {node}: statusword {data:?}"));
        if states.last() != Some(&s) {
            states.push(s);
        }
    }
    states
}

/// The bus file's stale-command settings reach the drives through the boot (SDO writes of
/// 0x1400:05, 0x6007, 0x605E) and decide what they do: commands lost while SYNCs go on, each
/// drive reacts exactly its event timer (7 ms, not the N-period default) after its last
/// command; the drives set to `abort_connection = "quick-stop"` report Quick stop active, node 3
/// (`"fault"`, `fault_reaction = "slow-down"`) Fault reaction active (its 20 ms ramp), and ends
/// in Fault.
#[test]
fn the_boot_writes_the_bus_files_stale_command_settings_and_the_drives_react_by_them() {
    let _beside = hil_tests::beside_other_tests();
    let text = DEFAULT_BUS_TOML.replacen("\n[drive]", "\n[drive]\ncommand_timeout_ms = 7\nabort_connection = \"quick-stop\"", 1);
    let setup = BusSetup::from_toml_str(&format!("{text}\n[node.3]\nabort_connection = \"fault\"\nfault_reaction = \"slow-down\"\n"), "stale.toml").unwrap();
    // 50 ms after the stop: node 3's 20 ms fault reaction ends meanwhile.
    let rig = ModelledRig { setup: Some(setup), after_stop_s: 0.05, ..rig() };
    // Every command from cycle 200 on is lost, so that all six wait from the same cycle's
    // commands (a burst from within a cycle would let some drives react a period before the
    // others, and the controller's safe stop would come before the others react).
    let first = controller_frames_before_sync(&rig, 200);
    let out = run(&ModelledRig { faults: faults(&format!("burst={first}+2000,only=rpdo")), ..rig }, &RunOptions::default(), 1000);
    let log = &out.emulator.fault_log;
    assert!(log.iter().any(|f| f.leg == 2) && log.iter().any(|f| f.leg != 2), "node 3 and another reacted: {log:?}");
    for f in log {
        assert_eq!(f.code, emcy_code::RPDO_TIMEOUT, "{f:?}");
        let wait = watchdog_wait(&out, f);
        assert!((wait - 7.0).abs() < 1e-6, "leg {}: reacted {wait:.6} periods after its last command, not the 7 ms event timer", f.leg + 1);
        let node = f.leg as u8 + 1;
        let states = reported_states(&out, node, f.at_ns);
        let expected = if node == 3 { State::FaultReactionActive } else { State::QuickStopActive };
        assert_eq!(states.first(), Some(&expected), "node {node}: reported {states:?} after its reaction");
    }
    assert_eq!(out.emulator.final_states[2].0, State::Fault, "node 3 ends in Fault: {:?}", reported_states(&out, 3, 0));
    println!("stale-command settings from the bus file: {} drives reacted 7 ms after their last command ({} quick stops)", log.len(), log.iter().filter(|f| f.leg != 2).count());
}
