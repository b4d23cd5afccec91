//! Telemetry beyond one host, in one process over loopback TCP: a stand-in controller publishes
//! on iceoryx2, `run_relay` carries it to Zenoh, `run_remote_monitor` receives it. Every sample
//! arrives in order; a relay stopped and started again costs exactly the samples published
//! meanwhile, and the monitor says so; bad input is an error or a counted drop.
//! (Across two network namespaces with the real binaries: scripts/remote-tests.sh.)

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use hil_remote::{self, Endpoints, RelayOptions, RelayOutcome, RemoteMonitorOptions};
use bridge::telemetry::{flag, wire, ControllerSample, ReportBlob, TelemetryPublisher};
use hil_report::monitor::MonitorOutcome;

/// A TCP port free now and below the kernel's lent ports, so that no connecting socket (Zenoh's
/// own, in the tests beside) is handed it before the test listens on it.
fn free_port() -> u16 {
    static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    for _ in 0..1000 {
        let seed = std::process::id().wrapping_mul(13).wrapping_add(NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed) * 97);
        let port = bridge::transport::private_port(seed);
        if std::net::TcpListener::bind(("127.0.0.1", port)).is_ok() {
            return port;
        }
    }
    panic!("no free TCP port among 1000 tried below the kernel's lent ports");
}

fn prefix(test: &str) -> String {
    format!("hexapod/remote-{test}-{}", std::process::id())
}

fn start_relay(prefix: &str, port: u16) -> (Arc<AtomicBool>, JoinHandle<RelayOutcome>) {
    let stop = Arc::new(AtomicBool::new(false));
    let opts = RelayOptions { prefix: prefix.to_string(), endpoints: Endpoints { listen: vec![format!("tcp/127.0.0.1:{port}")], connect: vec![] }, batch: 50, flush_after: Duration::from_millis(10), duration: None };
    let s = stop.clone();
    let h = std::thread::spawn(move || hil_remote::run_relay(&opts, &s).unwrap());
    // The relay's listener must be up before a monitor connects.
    let deadline = Instant::now() + Duration::from_secs(10);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "the relay never listened on {port}");
        std::thread::sleep(Duration::from_millis(20));
    }
    (stop, h)
}

fn start_monitor(pattern: &str, port: u16, dir: Option<std::path::PathBuf>) -> JoinHandle<Vec<(String, MonitorOutcome)>> {
    start_monitor_of(pattern, &[port], dir)
}

fn start_monitor_of(pattern: &str, ports: &[u16], dir: Option<std::path::PathBuf>) -> JoinHandle<Vec<(String, MonitorOutcome)>> {
    let opts = RemoteMonitorOptions {
        pattern: pattern.to_string(),
        endpoints: Endpoints { listen: vec![], connect: ports.iter().map(|p| format!("tcp/127.0.0.1:{p}")).collect() },
        duration: Some(Duration::from_secs(60)),
        record: None,
        // Beside the report's folder (the recording begins with the first sample, the folder at the end).
        mcap: dir.as_ref().map(|d| d.with_extension("mcap")),
        live: None,
        rig: bridge::Rig::paper(),
        report: dir,
        idle_timeout: Duration::from_secs(10),
        status: false,
        report_wait: Duration::from_secs(3),
    };
    std::thread::spawn(move || hil_remote::run_remote_monitor(&opts, &AtomicBool::new(false)).unwrap())
}

/// Publishes cycles `range` at about `hz`, the way the controller's telemetry thread does.
fn publish(p: &mut TelemetryPublisher<ControllerSample>, range: std::ops::Range<u64>, hz: f64) {
    let start = Instant::now();
    for (k, cycle) in range.enumerate() {
        let due = start + Duration::from_secs_f64(k as f64 / hz);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        p.publish(&ControllerSample { cycle, t_s: cycle as f64 * 1e-3, wakeup_ns: 1000 + cycle % 50, ..Default::default() });
    }
}

/// The controller's end of a run: the final sample, then the report (its publisher made at the
/// start of the run, as the controller makes it).
fn finish_run(reports: &mut TelemetryPublisher<ReportBlob>, p: &mut TelemetryPublisher<ControllerSample>, last: u64) -> serde_json::Value {
    p.publish(&ControllerSample { cycle: last, flags: flag::FINAL, ..Default::default() });
    let summary = serde_json::json!({ "law": "ftsm", "cycles": last, "completed": true, "stop_reason": null });
    reports.publish(&ReportBlob::new(&wire::encode_report(&summary, Some("**loop met**"))).unwrap());
    assert_eq!((reports.published, reports.failed), (1, 0), "the report was published");
    summary
}

#[test]
fn every_sample_crosses_in_order_and_the_controllers_report_follows() {
    let _beside = hil_tests::beside_other_tests();
    let prefix = prefix("all");
    let port = free_port();
    let mut controller = TelemetryPublisher::<ControllerSample>::create(&bridge::telemetry::service_names(&prefix).0).unwrap();
    let mut reports = TelemetryPublisher::<ReportBlob>::create(&bridge::telemetry::report_service_name(&prefix)).unwrap();
    let (stop, relay) = start_relay(&prefix, port);
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
    let monitor = start_monitor(&prefix, port, Some(dir.clone()));
    // Let the monitor's subscription reach the relay before the first sample.
    std::thread::sleep(Duration::from_millis(500));
    publish(&mut controller, 0..3000, 1000.0);
    let summary = finish_run(&mut reports, &mut controller, 3000);
    let rigs = monitor.join().unwrap();
    stop.store(true, Ordering::Relaxed);
    let relayed = relay.join().unwrap();
    assert_eq!(rigs.len(), 1);
    let (name, out) = &rigs[0];
    assert_eq!(name, &prefix);
    println!("relay: {} samples in {} batches, {} reports; monitor: {} received, {} lost, latency {:?} µs", relayed.controller.samples, relayed.controller.batches, relayed.reports, out.controller.received, out.controller.lost, out.latency_us);
    assert_eq!((out.controller.received, out.controller.lost, out.controller.restarts), (3000, 0, 0));
    assert!(out.saw_final);
    assert_eq!(out.relay_lost, 0);
    // Batched: a 1 kHz stream costs far fewer messages than samples.
    assert!(relayed.controller.batches < 3001 / 5, "{} batches", relayed.controller.batches);
    let report = out.controller_report.as_ref().expect("the controller's report");
    assert_eq!(report["summary"], summary);
    assert_eq!(std::fs::read_to_string(dir.join("controller_report.md")).unwrap(), "**loop met**");
    assert!(out.latency_us.is_some());
    // The monitor's MCAP recording: every sample on /controller in cycle order, the controller's
    // summary attached.
    let bytes = std::fs::read(dir.with_extension("mcap")).unwrap();
    let cycles: Vec<u64> = hil_report::mcap::read_messages(&bytes).unwrap().into_iter().filter(|(t, _, _)| t == "/controller").map(|(_, _, m)| m["cycle"].as_u64().unwrap()).collect();
    assert_eq!(cycles, (0..3000).collect::<Vec<_>>());
    let attached = mcap::Summary::read(&bytes).unwrap().unwrap().attachment_indexes.iter().map(|a| a.name.clone()).collect::<Vec<_>>();
    assert!(attached.contains(&"summary.json".to_string()), "{attached:?}");
}

#[test]
fn a_restarted_relay_resumes_and_the_monitor_counts_the_gap_exactly() {
    let _beside = hil_tests::beside_other_tests();
    let prefix = prefix("restart");
    let port = free_port();
    let mut controller = TelemetryPublisher::<ControllerSample>::create(&bridge::telemetry::service_names(&prefix).0).unwrap();
    let mut reports = TelemetryPublisher::<ReportBlob>::create(&bridge::telemetry::report_service_name(&prefix)).unwrap();
    let (stop, relay) = start_relay(&prefix, port);
    let monitor = start_monitor(&prefix, port, None);
    std::thread::sleep(Duration::from_millis(500));
    publish(&mut controller, 0..1000, 1000.0);
    // The relay goes away; the controller goes on publishing (it never waits for a subscriber).
    stop.store(true, Ordering::Relaxed);
    let first = relay.join().unwrap();
    publish(&mut controller, 1000..1500, 1000.0);
    let (stop, relay) = start_relay(&prefix, port);
    // The monitor finds the new relay (Zenoh retries the link every 0.2–1 s).
    std::thread::sleep(Duration::from_millis(2500));
    publish(&mut controller, 1500..2500, 1000.0);
    finish_run(&mut reports, &mut controller, 2500);
    let rigs = monitor.join().unwrap();
    stop.store(true, Ordering::Relaxed);
    let second = relay.join().unwrap();
    let out = &rigs[0].1;
    // The relays' counts include the final sample, which is no cycle.
    let relayed = first.controller.samples + second.controller.samples - 1;
    println!("relayed {} + {}; monitor received {}, lost {} in {} gap(s)", first.controller.samples, second.controller.samples, out.controller.received, out.controller.lost, out.controller.gaps);
    // What the monitor got is what the relays sent (nothing lost on the way), and what it
    // counts as lost is exactly what no relay was there to carry.
    assert_eq!(out.controller.received, relayed);
    assert_eq!(out.controller.gaps, 1);
    assert_eq!(out.controller.received + out.controller.lost, 2500);
    assert!(out.controller.lost >= 500, "at least the 500 cycles published with no relay: {}", out.controller.lost);
    assert!(out.saw_final);
}

#[test]
fn bad_input_is_an_error_or_a_counted_drop() {
    let _beside = hil_tests::beside_other_tests();
    // A malformed key expression, a malformed endpoint, an endpoint nobody listens on.
    let e = hil_remote::key_expr("hexapod//paper").unwrap_err().to_string();
    assert!(e.contains("hexapod//paper") && e.contains("key expression"), "{e}");
    let e = hil_remote::open_session(&Endpoints { listen: vec![], connect: vec!["nonsense".into()] }, Duration::from_secs(1)).unwrap_err().to_string();
    assert!(e.contains("nonsense"), "{e}");
    let dead = free_port();
    let started = Instant::now();
    let e = hil_remote::open_session(&Endpoints { listen: vec![], connect: vec![format!("tcp/127.0.0.1:{dead}")] }, Duration::from_secs(1)).unwrap_err().to_string();
    assert!(e.contains(&format!("127.0.0.1:{dead}")), "{e}");
    assert!(started.elapsed() < Duration::from_secs(15), "{:?}", started.elapsed());

    // A batch of a layout version this build does not read, from another peer the monitor
    // also watches: dropped and counted; the relay's good ones are taken.
    let prefix = prefix("bad");
    let port = free_port();
    let (stop, relay) = start_relay(&prefix, port);
    let foreign_port = free_port();
    let session = hil_remote::open_session(&Endpoints { listen: vec![format!("tcp/127.0.0.1:{foreign_port}")], connect: vec![] }, Duration::from_secs(5)).unwrap();
    let monitor = start_monitor_of(&prefix, &[port, foreign_port], None);
    std::thread::sleep(Duration::from_millis(800));
    let mut batch = Vec::new();
    wire::encode_batch(&[ControllerSample { cycle: 0, ..Default::default() }], 0, &mut batch);
    batch[4] = 99;
    use zenoh::Wait;
    session.put(format!("{prefix}/controller"), batch).wait().unwrap();
    session.put(format!("{prefix}/controller"), b"short".to_vec()).wait().unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let mut controller = TelemetryPublisher::<ControllerSample>::create(&bridge::telemetry::service_names(&prefix).0).unwrap();
    let mut reports = TelemetryPublisher::<ReportBlob>::create(&bridge::telemetry::report_service_name(&prefix)).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    publish(&mut controller, 0..100, 1000.0);
    finish_run(&mut reports, &mut controller, 100);
    let rigs = monitor.join().unwrap();
    stop.store(true, Ordering::Relaxed);
    relay.join().unwrap();
    let out = &rigs[0].1;
    assert_eq!(out.bad_batches, 2);
    assert_eq!((out.controller.received, out.controller.lost), (100, 0));
}

/// Several rigs from one place: two relays (two rigs' hosts), one monitor on a pattern, each
/// rig counted, recorded and reported on its own.
#[test]
fn one_monitor_watches_several_rigs() {
    let _beside = hil_tests::beside_other_tests();
    let base = prefix("multi");
    let (a, b) = (format!("{base}/a"), format!("{base}/b"));
    let (port_a, port_b) = (free_port(), free_port());
    let mut rig_a = TelemetryPublisher::<ControllerSample>::create(&bridge::telemetry::service_names(&a).0).unwrap();
    let mut rig_b = TelemetryPublisher::<ControllerSample>::create(&bridge::telemetry::service_names(&b).0).unwrap();
    let mut reports_a = TelemetryPublisher::<ReportBlob>::create(&bridge::telemetry::report_service_name(&a)).unwrap();
    let mut reports_b = TelemetryPublisher::<ReportBlob>::create(&bridge::telemetry::report_service_name(&b)).unwrap();
    let (stop_a, relay_a) = start_relay(&a, port_a);
    let (stop_b, relay_b) = start_relay(&b, port_b);
    let monitor = start_monitor_of(&format!("{base}/*"), &[port_a, port_b], None);
    std::thread::sleep(Duration::from_millis(800));
    publish(&mut rig_a, 0..700, 2000.0);
    publish(&mut rig_b, 0..400, 2000.0);
    finish_run(&mut reports_a, &mut rig_a, 700);
    finish_run(&mut reports_b, &mut rig_b, 400);
    let rigs = monitor.join().unwrap();
    stop_a.store(true, Ordering::Relaxed);
    stop_b.store(true, Ordering::Relaxed);
    relay_a.join().unwrap();
    relay_b.join().unwrap();
    let seen: Vec<(&str, u64, u64, bool)> = rigs.iter().map(|(name, o)| (name.as_str(), o.controller.received, o.controller.lost, o.controller_report.is_some())).collect();
    assert_eq!(seen, vec![(a.as_str(), 700, 0, true), (b.as_str(), 400, 0, true)]);
}
