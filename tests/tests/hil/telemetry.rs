//! Telemetry end to end: the monitor records every sample of a run; a publisher killed with
//! SIGKILL leaves stale shared memory that the next start removes by itself.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use hil_report::monitor::{self, MonitorOptions};
use bridge::telemetry::{service_names, ControllerSample, TelemetryPublisher, TelemetrySubscriber};
use bridge::transport::BusSpec;
use controller::laws::LawKind;
use hil_tests::*;

#[test]
fn the_monitor_records_every_sample_of_a_run() {
    let _beside = hil_tests::beside_other_tests();
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let prefix = format!("hexapod/monitor-test-{}", std::process::id());
    let bus = private_udp_bus(21);
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
    let record = dir.join("run.bin");
    let mcap_path = dir.join("run.mcap");
    let opts = MonitorOptions { prefix: prefix.clone(), duration: Some(Duration::from_secs(30)), record: Some(record.clone()), report: Some(dir.join("report")), idle_timeout: Duration::from_secs(10), status: false, mcap: Some(mcap_path.clone()), live: None, live_wait: None, node: "hil-bridge monitor".into(), bus: None, rig: bridge::Rig::paper() };
    let never = std::sync::Arc::new(AtomicBool::new(false));
    let flag = never.clone();
    let monitor = std::thread::spawn(move || monitor::run(&opts, &flag));
    std::thread::sleep(Duration::from_millis(300));
    let mut emulator_cfg = emulator_config(&[1, 2, 3, 4, 5, 6], true);
    emulator_cfg.heartbeat_ms = 50;
    // Through actuators: the plant's samples carry what they delivered, the report draws it.
    emulator_cfg.actuator = hexapod_plant::load_actuator("ballscrew-servo").unwrap();
    let mut t_emulator = BusSpec::parse(&bus).unwrap().open().unwrap();
    let plant_service = service_names(&prefix).1;
    let emulator = std::thread::spawn(move || {
        // iceoryx2 ports are single-threaded: the publisher is made on the thread that uses it.
        let publisher = TelemetryPublisher::create(&plant_service).unwrap();
        plant_emulator::emulator::Emulator::new(emulator_cfg).with_telemetry(publisher).run(t_emulator.as_mut(), &AtomicBool::new(false))
    });
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    let cycles = 3000;
    let (_, outcome) = run_controller_with(t.as_mut(), LawKind::Asstc, cycles, &controller::bus_port::RunOptions { lockstep: true, ..Default::default() }, &never, &prefix, |f| f()).unwrap();
    assert_eq!(outcome.cycles_run, cycles);
    let report = emulator.join().unwrap().unwrap();
    let seen = monitor.join().unwrap().unwrap();
    assert!(seen.saw_final, "the monitor saw the end of the run");
    assert_eq!((seen.controller.received, seen.controller.lost, seen.controller.gaps), (cycles, 0, 0));
    assert_eq!((seen.plant.received, seen.plant.lost), (report.syncs, 0));
    let recorded = bridge::telemetry::read_records(&mut std::fs::File::open(&record).unwrap()).unwrap();
    assert_eq!(recorded.len() as u64, cycles);
    assert!(recorded.iter().enumerate().all(|(i, s)| s.cycle == i as u64));
    let latency: hil_report::report::LatencyReport = serde_json::from_str(&std::fs::read_to_string(dir.join("report/latency.json")).unwrap()).unwrap();
    assert_eq!((latency.recorded_cycles, latency.samples_lost), (cycles, 0));
    let monitor: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("report/monitor.json")).unwrap()).unwrap();
    assert_eq!((monitor["controller_samples"].as_u64(), monitor["controller_samples_lost"].as_u64()), (Some(cycles), Some(0)));
    // The monitor's MCAP recording holds the same run: every controller sample (values as
    // recorded), every SYNC's ground truth at its cycle's log time, the platform every tenth cycle.
    let bytes = std::fs::read(&mcap_path).unwrap();
    // Decoded by the protobuf schemas inside the file.
    let messages = hil_report::mcap::read_messages(&bytes).unwrap();
    let on = |topic: &'static str| messages.iter().filter(move |(t, _, _)| t == topic);
    let controller: Vec<(u64, serde_json::Value)> = on("/controller").map(|(_, at, m)| (*at, m.clone())).collect();
    assert_eq!(controller.len() as u64, cycles);
    let period_ns = 1_000_000;
    for ((at, m), s) in controller.iter().zip(&recorded) {
        assert_eq!((m["cycle"].as_u64(), *at), (Some(s.cycle), controller[0].0 + s.cycle * period_ns));
        assert_eq!(m["forces"], serde_json::json!(s.forces));
    }
    assert_eq!(on("/plant").count() as u64, report.syncs);
    // The actuators' side in the plant's truth: delivered forces beside the applied ones, the
    // motor sides' strokes within the screws' compression (~30 µm at the holding force) of the legs'.
    let mut lagging = 0;
    for (_, _, p) in on("/plant").skip(10) {
        let (q, motor) = (p["q"].as_array().unwrap(), p["motor_q"].as_array().expect("motor strokes with actuators"));
        assert!(q.iter().zip(motor).all(|(a, b)| (a.as_f64().unwrap() - b.as_f64().unwrap()).abs() < 2e-4), "{q:?} {motor:?}");
        let six = |key: &str| p[key].as_array().unwrap().iter().map(|f| f.as_f64().unwrap()).collect::<Vec<_>>();
        let (delivered, applied) = (six("delivered_forces"), six("applied_forces"));
        lagging += usize::from(delivered.iter().zip(&applied).any(|(d, a)| (d - a).abs() > 1.0));
    }
    assert!(lagging > 100, "the delivered forces are not the applied ones: they lag the command ({lagging} SYNCs)");
    let forces_plot = std::fs::read_to_string(dir.join("report/forces.svg")).unwrap();
    assert_eq!(forces_plot.matches("delivered (actuator)").count(), 6, "the report's force plot draws the delivered forces of each leg");
    assert_eq!(on("/platform").count() as u64, cycles / 10);
    let last_log = &on("/log").last().unwrap().2;
    assert_eq!(last_log["message"], format!("completed {cycles} cycles"));
}

/// Both tests create and remove iceoryx2 nodes: one at a time, so that the dead-node clean-up
/// this one asserts is not done by the other test's node first.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn a_publisher_killed_with_sigkill_is_cleaned_up_by_the_next_start() {
    let _beside = hil_tests::beside_other_tests();
    let name = format!("hexapod/kill-test-{}/controller", std::process::id());
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut child = Command::new(env!("CARGO_BIN_EXE_telemetry-child"))
        .arg(&name)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    assert!(lines.any(|l| l.map(|l| l.contains("ready")).unwrap_or(false)), "the child publisher started");
    // SIGKILL: no destructor runs, the child's node and ports stay in shared memory.
    child.kill().unwrap();
    child.wait().unwrap();
    let sub = TelemetrySubscriber::<ControllerSample>::create(&name).unwrap();
    // All the tests run in this one process: another test's node may start between the kill and
    // this start and remove the dead node first. Either way a start removed it: none is left.
    assert_eq!(bridge::telemetry::dead_nodes(), 0, "the dead publisher's node is still there after the next start");
    if sub.cleaned_dead_nodes == 0 {
        println!("the dead publisher's node was removed by another test's node starting first (this start found none left)");
    }
    let mut p = TelemetryPublisher::<ControllerSample>::create(&name).expect("a new publisher after the killed one");
    p.publish(&ControllerSample { cycle: 42, ..ControllerSample::default() });
    let mut got = None;
    for _ in 0..100 {
        if let Some(s) = sub.receive().unwrap() {
            got = Some(s.cycle);
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(got, Some(42));
}
