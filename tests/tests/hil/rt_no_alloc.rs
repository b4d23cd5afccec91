//! The real-time cyclic phase over a real transport allocates nothing: a counting allocator
//! counts the controller thread's allocations during the whole cyclic phase.

use std::sync::atomic::AtomicBool;

use crate::counting;

use bridge::transport::BusSpec;
use controller::bus_port::RunOptions;
use controller::laws::LawKind;
use hil_tests::*;


/// Counts the controller thread's allocations over whole cyclic phases on `bus`: every law in
/// lockstep, and with `real_time` the proposed law in real time too (the two pacings of the bus
/// port).
fn cyclic_phase_allocates_nothing(bus: &str, real_time: bool) {
    counting::assert_it_counts();
    let never = AtomicBool::new(false);
    let runs = LawKind::ALL.iter().map(|k| (*k, true)).chain(real_time.then_some((LawKind::Ftsm, false)));
    for (kind, lockstep) in runs {
        let what = format!("{kind:?} {}", if lockstep { "in lockstep" } else { "in real time" });
        // Real time: a host stall can end a run early (a held force moves the plant past the
        // plausible); the count is asserted on every attempt, whatever its length, and an attempt
        // is repeated only on evidence of such a stall measured apart from the count.
        const ATTEMPTS: usize = 3;
        let mut judged = false;
        for attempt in 1..=ATTEMPTS {
            let mut cfg = emulator_config(&[1, 2, 3, 4, 5, 6], lockstep);
            // Real time on this VM: watchdogs that ride out its host stalls, so the run completes
            // and the count covers all of it.
            cfg.watchdog_periods = 100;
            let (emulator, _) = spawn_emulator(bus, cfg);
            let prefix = format!("hexapod/alloc-{}-{attempt}-{}", std::process::id(), lockstep as u8);
            // In real time, a monitor listening to the bus too records the run to MCAP and serves
            // it live meanwhile (its own threads, its own allocations) to two viewers, one reading and one that stalls (it
            // subscribes, then reads nothing), and the controller keeps every frame for a pcap:
            // none of it may cost the loop an allocation.
            let recording = tempfile::tempdir().unwrap();
            let mcap_path = recording.path().join("monitor.mcap");
            let live: std::net::SocketAddr = format!("127.0.0.1:{}", hil_tests::viewer::free_port()).parse().unwrap();
            let viewers_go = std::sync::Arc::new(AtomicBool::new(false));
            let monitor = (!lockstep).then(|| {
                let opts = hil_report::monitor::MonitorOptions { prefix: prefix.clone(), duration: Some(std::time::Duration::from_secs(60)), record: None, report: None, idle_timeout: std::time::Duration::from_secs(5), status: false, mcap: Some(mcap_path.clone()), live: Some(live), live_wait: None, node: "hil-bridge monitor".into(), bus: Some(hil_report::monitor::BusListen { spec: bus.to_string(), config: bridge::canopen::BusConfig::default_six() }), rig: bridge::Rig::paper() };
                let monitor = std::thread::spawn(move || hil_report::monitor::run(&opts, &AtomicBool::new(false)));
                let connect_for = std::time::Duration::from_secs(5);
                let viewers = [false, true].map(|stall| hil_tests::viewer::spawn(live, stall, connect_for, viewers_go.clone()));
                std::thread::sleep(std::time::Duration::from_millis(300));
                (monitor, viewers)
            });
            let mut t = bridge::transport::CapturingTransport::new(BusSpec::parse(bus).unwrap().open().unwrap(), if lockstep { 0 } else { 2000 * 25 + 20_000 });
            // The subject is allocation, not the watchdogs: the guest kernel of the vcan run, under
            // software emulation, was seen holding a thread for 350 ms (heartbeat lost at cycle 1555
            // of 2000), so the heartbeat timeout is generous here.
            let opts = RunOptions { lockstep, max_missed_cycles: 100, drive_heartbeat_timeout: std::time::Duration::from_secs(10), ..RunOptions::default() };
            let mut counted = u64::MAX;
            let (_, outcome) = run_controller_with(&mut t, kind, 2000, &opts, &never, &prefix, |cyclic| {
                counting::start();
                cyclic();
                counted = counting::stop();
            })
            .unwrap();
            let report = emulator.join().unwrap().unwrap();
            assert_eq!(counted, 0, "{what}: allocations in the cyclic phase ({} cycles run)", outcome.cycles_run);
            if let Some((monitor, viewers)) = monitor {
                // The recording really was on: the monitor wrote the samples it received, and
                // served them to the viewer that read.
                let seen = monitor.join().unwrap().unwrap();
                viewers_go.store(true, std::sync::atomic::Ordering::Relaxed);
                let [reading, stalled] = viewers.map(|v| v.join().unwrap().unwrap());
                assert!(reading.channels >= 3 && reading.messages > seen.controller.received / 2, "{what}: the reading viewer saw {reading:?} of {} samples", seen.controller.received);
                assert!(stalled.channels >= 3, "{what}: the stalled viewer saw {stalled:?}");
                println!("{what}: viewers read {} messages (reading) and {} (stalled)", reading.messages, stalled.messages);
                let bytes = std::fs::read(&mcap_path).unwrap();
                let recorded = mcap::MessageStream::new(&bytes).unwrap().map(Result::unwrap).filter(|m| m.channel.topic == "/controller").count() as u64;
                assert!(seen.controller.received > 0 && recorded == seen.controller.received, "{what}: the monitor received {} samples, recorded {recorded}", seen.controller.received);
                assert!(t.frames().len() as u64 > 2000 && t.overflowed == 0, "{what}: {} frames captured, {} over", t.frames().len(), t.overflowed);
                println!("{what}: the monitor recorded {recorded} samples to MCAP; {} frames captured for a pcap", t.frames().len());
            }
            let gap_s = report.max_command_gap_us * 1e-6;
            let longest_period_s = outcome.latencies.period.max() as f64 * 1e-9;
            if !lockstep && outcome.stop_reason().is_some() && gap_s.max(longest_period_s).max(emulator_queue_wait_s(&report)) > 0.005 {
                log_retry("the_cyclic_phase_over_udp_allocates_nothing", attempt, &format!("{what}: stopped at cycle {} ({:?}); a drive's longest command gap {:.1} ms, the controller's longest period {:.1} ms", outcome.cycles_run, outcome.stop_reason(), gap_s * 1e3, longest_period_s * 1e3));
                continue;
            }
            assert_eq!(outcome.stop_reason(), None, "{what}: the run must complete for the count to cover it");
            assert_eq!(outcome.cycles_run, 2000);
            if !lockstep {
                assert_eq!(outcome.timing.len() as u64, outcome.latencies.cycle.len(), "{what}: the timing of every paced cycle recorded, and counted");
            }
            // Every period either ran a cycle or was missed whole in a host stall (not caught up).
            assert_eq!(outcome.latencies.cycle.len() as u64 + outcome.missed_periods, 2000, "{what}: {} periods measured, {} missed", outcome.latencies.cycle.len(), outcome.missed_periods);
            judged = true;
            break;
        }
        if !judged {
            not_judged("the_cyclic_phase_over_udp_allocates_nothing (a whole real-time run; every attempt counted nothing)", ATTEMPTS);
        }
    }
}

#[test]
fn the_cyclic_phase_over_udp_allocates_nothing() {
    let _real_time = one_real_time_test_at_a_time();
    cyclic_phase_allocates_nothing(&private_udp_bus(11), true);
}

/// Lockstep only: the guest kernel runs under software emulation (QEMU TCG), far too slow for a
/// 1 kHz real-time loop (tried: no feedback within any cycle's deadline). The real-time pacing is
/// the same code on every transport and is counted over UDP above.
#[test]
#[ignore = "needs vcan0: run by scripts/vcan-tests.sh in a guest kernel"]
fn the_cyclic_phase_over_vcan_allocates_nothing() {
    let _beside = hil_tests::beside_other_tests();
    cyclic_phase_allocates_nothing("socketcan:vcan0", false);
}
