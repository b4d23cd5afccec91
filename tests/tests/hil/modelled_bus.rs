//! The whole protocol stack on a modelled CAN bus, in virtual time: whether the paper's cycle fits
//! each bus profile, that the bus obeys its rules over a whole run (exact frame times, no
//! overlap, arbitration, queue order), determinism, fault injection, and the tracking against the
//! offline simulation (the delay the bus adds must cost little accuracy).

use bridge::bus_model::Delivery;
use bridge::bus_timeline::BusProfile;
use bridge::frame_bits::{classic_exact_bits, fd_exact_bits};
use bridge::Rig;
use controller::bus_port::RunOptions;
use controller::cycle::ControlCycle;
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use controller_cli::modelled_run::{run_modelled, ModelledOutcome, ModelledRig};
use controller::sim::{self, SimOptions};
use controller::supervisor::StopCause;
use controller::trajectory::PaperTrajectory;
use hil_tests::paper_start_pose;

const PERIOD: f64 = 1e-3;

fn modelled_rig(spec: &str) -> ModelledRig {
    ModelledRig { keep_frames: true, ..ModelledRig::defaults(BusProfile::parse(spec).unwrap(), paper_start_pose()) }
}

fn cycle_of(kind: LawKind, cycles: u64) -> ControlCycle {
    ControlCycle::new(Rig::paper(), Law::new(kind, &Gains::paper(), &Rig::paper()), PaperTrajectory::new(None), PERIOD, 1.0).with_trace(cycles as usize)
}

fn run(spec: &str, kind: LawKind, cycles: u64, rig: Option<ModelledRig>) -> (ControlCycle, ModelledOutcome) {
    let mut cycle = cycle_of(kind, cycles);
    let rig = rig.unwrap_or_else(|| modelled_rig(spec));
    let out = run_modelled(&Rig::paper(), &rig, &mut cycle, &RunOptions::default(), cycles, &mut |_| {}).unwrap();
    (cycle, out)
}

#[test]
fn can_fd_and_two_classic_buses_carry_the_cycle_with_no_missed_feedback() {
    let _beside = hil_tests::beside_other_tests();
    for spec in ["fd:1000000:5000000", "two-bus:classic:1000000"] {
        let (_, out) = run(spec, LawKind::Ftsm, 2000, None);
        let o = &out.outcome;
        assert!(o.stop.is_none(), "{spec}: {:?}", o.stop_reason());
        assert_eq!(o.cycles_run, 2000, "{spec}");
        assert_eq!(o.counts.missed_feedback, 0, "{spec}: {:?}", o.counts.missed_feedback_by_leg);
        assert_eq!(o.counts.late_feedback, 0, "{spec}");
        // Every frame the drives sent got a place in a queue (a heartbeat due while a TPDO1 was
        // handed over ahead was once dropped here).
        assert_eq!((out.counters.agent_unroutable, out.counters.agent_queue_full), (0, 0), "{spec}");
        assert_eq!(o.latencies.bus_rtt.len(), 2000, "{spec}: every cycle's six TPDO1 in");
        // SYNC to the sixth TPDO1 within the 0.8 ms deadline, and each bus busy less than the period.
        assert!(o.latencies.bus_rtt.max() < 800_000, "{spec}: bus_rtt max {} ns", o.latencies.bus_rtt.max());
        assert!(out.cyclic_load.iter().all(|&l| l > 0.3 && l < 0.9), "{spec}: load {:?}", out.cyclic_load);
        assert_eq!(out.emulator.faults, 0, "{spec}");
        assert!(out.emulator_error.is_none());
    }
}

#[test]
fn a_classic_1_mbit_bus_does_not_carry_the_cycle_and_the_run_says_which_drives_miss() {
    let _beside = hil_tests::beside_other_tests();
    let (_, out) = run("classic:1000000", LawKind::Ftsm, 2000, None);
    let o = &out.outcome;
    // More traffic than the bus carries: feedback misses its deadline, the lowest-priority
    // drives most, until the supervisor (or a full transmit queue) ends the run in the safe state.
    assert!(o.stop.is_some(), "the run completed on a bus with too little capacity");
    assert!(matches!(o.stop_cause(), Some(StopCause::FeedbackMissing) | Some(StopCause::SendFailed)), "{:?}", o.stop_reason());
    let by_leg = o.counts.missed_feedback_by_leg;
    assert!(by_leg.iter().sum::<u64>() > 0, "{by_leg:?}");
    assert!(by_leg[5] >= by_leg[0], "node 6 (lowest priority TPDO1) misses at least as often as node 1: {by_leg:?}");
    assert!(out.cyclic_load[0] > 0.9, "load {:?}", out.cyclic_load);
}

/// Every frame on every bus, checked against the rules the model claims: each frame lasts its
/// exact bit count at the bus's rates, frames never overlap, a drive's queued frame with a lower
/// identifier never waits while a higher one starts, and the controller's frames leave in the
/// order it queued them.
#[test]
fn over_a_whole_run_the_bus_keeps_its_rules() {
    let _beside = hil_tests::beside_other_tests();
    for (spec, nominal, data) in [("two-bus:classic:1000000", 1e6, None), ("fd:1000000:5000000", 1e6, Some(5e6))] {
        let (_, out) = run(spec, LawKind::Pid, 300, None);
        let buses = out.frames.iter().map(|(b, _)| *b).max().unwrap() + 1;
        for bus in 0..buses {
            let frames: Vec<&Delivery> = out.frames.iter().filter(|(b, _)| *b == bus).map(|(_, d)| d).collect();
            // Per cycle: SYNC, and a TPDO1 and an RPDO1 per drive of this bus.
            let per_cycle = 1 + 2 * 6 / buses;
            assert!(frames.len() > 300 * per_cycle, "{spec} bus {bus}: {} frames", frames.len());
            for w in frames.windows(2) {
                assert!(w[1].start_s >= w[0].end_s - 1e-12, "{spec}: overlap {:?} {:?}", w[0], w[1]);
            }
            for d in &frames {
                let seconds = match (d.frame.fd, data) {
                    (true, Some(rate)) => {
                        let e = fd_exact_bits(&d.frame).unwrap();
                        e.nominal as f64 / nominal + e.data as f64 / rate
                    }
                    _ => classic_exact_bits(&d.frame).unwrap().total as f64 / nominal,
                };
                assert!((d.end_s - d.start_s - seconds).abs() < 1e-12, "{spec}: {d:?} lasts {} s, its bits {seconds} s", d.end_s - d.start_s);
                assert!((d.end_s - d.received_s - 3.0 / nominal).abs() < 1e-12, "received at the end of EOF, 3 bits before the bus is free");
                assert!(d.queued_s <= d.start_s);
            }
            for (i, d) in frames.iter().enumerate() {
                // A drive frame that was queued when `d` started, waited past it, and would have won.
                let overtaken = frames[i + 1..].iter().find(|y| y.node != 0 && y.node != d.node && y.queued_s <= d.start_s && y.frame.id < d.frame.id);
                assert!(overtaken.is_none(), "{spec}: {:?} started while {:?} waited", d, overtaken);
            }
            let controller: Vec<&&Delivery> = frames.iter().filter(|d| d.node == 0).collect();
            assert!(controller.windows(2).all(|w| w[0].queued_s <= w[1].queued_s), "{spec}: the controller's queue is FIFO");
        }
    }
}

#[test]
fn the_same_arguments_give_the_same_frames_trace_and_outcome() {
    let _beside = hil_tests::beside_other_tests();
    let (c1, a) = run("fd:1000000:5000000", LawKind::Ftsm, 400, None);
    let (c2, b) = run("fd:1000000:5000000", LawKind::Ftsm, 400, None);
    assert_eq!(a.frames, b.frames);
    assert_eq!(c1.trace(), c2.trace());
    assert_eq!(a.outcome.counts, b.outcome.counts);
    assert_eq!(a.startup_s, b.startup_s);
}

/// The bus adds at most one period of delay (feedback latched at SYNC, force at its RPDO1's end
/// of frame): the joint errors stay near the offline simulation's (no bus at all), the more so
/// for the robust baseline.
#[test]
fn tracking_on_the_modelled_bus_stays_near_the_offline_simulation() {
    let _beside = hil_tests::beside_other_tests();
    let cycles = 2000;
    for kind in [LawKind::Ftsm, LawKind::Asstc] {
        let (on_bus, out) = run("fd:1000000:5000000", kind, cycles, None);
        assert!(out.outcome.stop.is_none(), "{:?}", out.outcome.stop_reason());
        let mut offline = cycle_of(kind, cycles);
        sim::run(&mut offline, SimOptions::default(), cycles).unwrap();
        for leg in 0..6 {
            let (bus, sim) = (on_bus.metrics.max_abs_joint_error_m[leg], offline.metrics.max_abs_joint_error_m[leg]);
            assert!(bus <= 1.2 * sim && bus >= 0.5 * sim, "{kind:?} leg {}: {bus} on the bus, {sim} offline", leg + 1);
        }
    }
}

/// On a virtual clock nothing is noise: every dropped SYNC costs exactly the six TPDO1 of its
/// cycle (dropped SYNCs are sparse enough that no drive's SYNC watchdog trips).
#[test]
fn each_dropped_sync_costs_exactly_six_feedback_samples() {
    let _beside = hil_tests::beside_other_tests();
    let mut rig = modelled_rig("fd:1000000:5000000");
    rig.faults = Some(bridge::faults::FaultSpec::parse("drop=0.01,only=sync,seed=5").unwrap());
    rig.keep_frames = false;
    let (_, out) = run("", LawKind::Asstc, 3000, Some(rig));
    let injected = out.injected.unwrap();
    assert!(injected.dropped >= 10, "{injected:?}");
    assert!(out.outcome.stop.is_none(), "{:?}", out.outcome.stop_reason());
    assert_eq!(out.outcome.counts.missed_feedback, 6 * injected.dropped);
    assert_eq!(out.emulator.faults, 0);
}

/// Rare bit errors: each destroyed transmission is sent again (the same frame, from the same node,
/// later on the same bus), the cycle still fits, and nothing else changes.
#[test]
fn rare_bit_errors_cost_retransmissions_and_no_feedback() {
    let _beside = hil_tests::beside_other_tests();
    let mut rig = modelled_rig("fd:1000000:5000000");
    rig.bit_errors = Some(bridge::bus_model::BitErrors { per_bit: 1e-5, seed: 11 });
    let (_, out) = run("", LawKind::Asstc, 2000, Some(rig));
    assert!(out.outcome.stop.is_none(), "{:?}", out.outcome.stop_reason());
    let destroyed: Vec<&(usize, Delivery)> = out.frames.iter().filter(|(_, d)| d.bit_error_at.is_some()).collect();
    assert!(destroyed.len() >= 5, "{} bit errors", destroyed.len());
    assert_eq!(out.counters.bit_errors.iter().sum::<u64>(), destroyed.len() as u64);
    for (bus, e) in &destroyed {
        let resent = out.frames.iter().any(|(b, d)| b == bus && d.node == e.node && d.frame == e.frame && d.bit_error_at.is_none() && d.start_s >= e.end_s);
        assert!(resent, "{e:?} was not sent again");
    }
    assert!(out.counters.error_states.is_empty(), "no node left error active: {:?}", out.counters.error_states);
}

/// Frequent bit errors: a node's transmit error count reaches error passive; the drive says so by
/// EMCY 0x8120 (CiA 301) or the controller is told by its interface, and the rig goes to its safe
/// state.
#[test]
fn frequent_bit_errors_drive_a_node_error_passive_and_the_rig_to_its_safe_state() {
    let _beside = hil_tests::beside_other_tests();
    let mut rig = modelled_rig("fd:1000000:5000000");
    rig.bit_errors = Some(bridge::bus_model::BitErrors { per_bit: 1.2e-3, seed: 2 });
    let (_, out) = run("", LawKind::Asstc, 2000, Some(rig));
    assert!(out.counters.error_states.iter().any(|(_, _, s, _)| *s != bridge::bus_model::ErrorState::Active), "{:?}", out.counters.error_states);
    let cause = out.outcome.stop_cause();
    assert!(matches!(cause, Some(StopCause::Emcy) | Some(StopCause::ErrorPassive) | Some(StopCause::BusOff) | Some(StopCause::FeedbackMissing)), "{:?}", out.outcome.stop_reason());
    if cause == Some(StopCause::Emcy) {
        assert!(out.outcome.stop_reason().unwrap().contains("0x8120"), "{:?}", out.outcome.stop_reason());
    }
}

/// On the timed CAN FD bus the delay-aware law is told the lag the bus has (the port measures
/// SYNC sent → RPDO1s sent and adds the RPDO1s' time on the wire from the profile), not a number
/// typed in: that lag matches the bus's own record of when the drives latched (end of the SYNC)
/// and when their forces began to act (end of each RPDO1), and with it ftsm-dc keeps issue 4/6's
/// bounds over the paper's scenario while law (20) on the same bus does not.
#[test]
fn on_can_fd_ftsm_dc_is_told_the_buses_lag_and_keeps_law_20s_accuracy_without_its_chatter() {
    let _beside = hil_tests::beside_other_tests();
    let cycles = 6000;
    let (dc, out) = run("fd:1000000:5000000", LawKind::FtsmDc, cycles, None);
    assert!(out.outcome.stop.is_none(), "{:?}", out.outcome.stop_reason());
    let (mut lag_sum, mut lags, mut last_sync) = (0.0, 0u64, None);
    let cyclic_from = out.first_cycle_s - PERIOD;
    for (_, d) in out.frames.iter().filter(|(_, d)| d.bit_error_at.is_none() && d.received_s >= cyclic_from) {
        match d.frame.id {
            0x080 => last_sync = Some(d.received_s),
            id if (0x201..=0x27f).contains(&id) => {
                if let Some(sync) = last_sync {
                    lag_sum += d.received_s - sync;
                    lags += 1;
                }
            }
            _ => {}
        }
    }
    let bus_lag = lag_sum / lags as f64;
    let told = dc.metrics.mean_feedback_age_s;
    println!("latch → actuation on the bus {:.1} µs (mean of {lags} RPDO1), the law was told {:.1} µs", bus_lag * 1e6, told * 1e6);
    assert!(lags >= 6 * (cycles - 1), "{lags} RPDO1 after a SYNC");
    assert!((told - bus_lag).abs() < 0.05 * bus_lag, "told {told} s, the bus's lag {bus_lag} s");
    let mut offline = cycle_of(LawKind::Ftsm, cycles);
    sim::run(&mut offline, SimOptions::default(), cycles).unwrap();
    let (on_bus, undelayed) = (&dc.metrics, &offline.metrics);
    assert!(on_bus.mean_abs_force_step_n <= 300.0, "ftsm-dc on CAN FD: {} N per cycle", on_bus.mean_abs_force_step_n);
    for leg in 0..6 {
        for (what, bus, sim) in [
            ("joint", on_bus.max_abs_joint_error_m[leg], undelayed.max_abs_joint_error_m[leg]),
            ("sync", on_bus.max_abs_sync_error[leg], undelayed.max_abs_sync_error[leg]),
            ("pose", on_bus.max_abs_pose_error[leg], undelayed.max_abs_pose_error[leg]),
        ] {
            assert!(bus <= 1.1 * sim, "{what} {}: {bus} on the bus, {sim} offline without delay", leg + 1);
        }
    }
    let (law20, _) = run("fd:1000000:5000000", LawKind::Ftsm, cycles, None);
    assert!(law20.metrics.mean_abs_force_step_n > 300.0, "law (20) on CAN FD: {} N", law20.metrics.mean_abs_force_step_n);
}

/// The timing both sides record (the controller's cycles, the drives' latches and actuations) is
/// enough to run the scenario again offline: the replay of a modelled run's recording gives the
/// run's tracking for the law that ignores the age and the one that uses it, and the delay-aware
/// law's force step. Law (20)'s chatter under a half-period delay is a limit cycle that tiny
/// differences move (its mean force step on the same bus was 727-1234 N as only the heartbeats'
/// period changed, 7-100 ms, and its replays -12 % to +26 % off, either sign; `ftsm-dc`'s within
/// 3.4 %, 2026-12-24): for it the replay must show the chatter the delay causes (over three times
/// the undelayed simulation's) within the spread the run itself has.
#[test]
fn a_replay_of_a_modelled_runs_recorded_timing_reproduces_its_forces() {
    let _beside = hil_tests::beside_other_tests();
    use controller::replay::{self, ReplayTiming};
    const CYCLES: u64 = 2500;
    for kind in [LawKind::Ftsm, LawKind::FtsmDc] {
        let rig = ModelledRig { record_timing: true, ..modelled_rig("fd:1000000:5000000") };
        let (run_cycle, out) = run("", kind, CYCLES, Some(rig));
        assert!(out.outcome.stop.is_none(), "{kind:?}: {:?}", out.outcome.stop_reason());
        let controller_timing = out.outcome.timing_record((PERIOD * 1e9) as u64).expect("cycles were recorded");
        assert_eq!(controller_timing.cycles.len() as u64, CYCLES);
        assert!(out.drive_timing.len() as u64 >= CYCLES, "a SYNC a cycle: {}", out.drive_timing.len());
        let timing = ReplayTiming::join(&controller_timing, Some(&out.drive_timing)).unwrap();
        let lag = timing.mean_true_age_s();
        assert!(lag > 0.0 && lag < PERIOD, "{kind:?}: the commands act {lag} s after the latch");
        let mut replayed = cycle_of(kind, CYCLES);
        replay::run(&mut replayed, SimOptions::default(), timing, CYCLES).unwrap();
        let (a, b) = (replayed.metrics, run_cycle.metrics);
        println!("{kind:?}: force step {:.1} N replayed, {:.1} N on the modelled bus (lag {:.0} µs)", a.mean_abs_force_step_n, b.mean_abs_force_step_n, lag * 1e6);
        if kind == LawKind::FtsmDc {
            assert!((a.mean_abs_force_step_n / b.mean_abs_force_step_n - 1.0).abs() < 0.05, "{kind:?}: {} replayed vs {}", a.mean_abs_force_step_n, b.mean_abs_force_step_n);
        } else {
            let mut undelayed = cycle_of(kind, CYCLES);
            sim::run(&mut undelayed, SimOptions::default(), CYCLES).unwrap();
            let chatter_floor = 3.0 * undelayed.metrics.mean_abs_force_step_n;
            assert!(a.mean_abs_force_step_n > chatter_floor && b.mean_abs_force_step_n > chatter_floor, "{kind:?}: the delay's chatter: {} replayed, {} run, {} undelayed", a.mean_abs_force_step_n, b.mean_abs_force_step_n, undelayed.metrics.mean_abs_force_step_n);
            assert!((a.mean_abs_force_step_n / b.mean_abs_force_step_n - 1.0).abs() < 0.35, "{kind:?}: {} replayed vs {}", a.mean_abs_force_step_n, b.mean_abs_force_step_n);
        }
        for i in 0..6 {
            assert!((a.max_abs_joint_error_m[i] / b.max_abs_joint_error_m[i] - 1.0).abs() < 0.05, "{kind:?} joint {i}: {} vs {}", a.max_abs_joint_error_m[i], b.max_abs_joint_error_m[i]);
        }
    }
}
