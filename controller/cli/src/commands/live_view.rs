//! `controller run --live`: the run's channels served to viewers by a monitor inside the
//! controller, on its own thread: it subscribes to the run's telemetry as `hil-bridge monitor`
//! would and listens to the bus on a socket of its own, so the loop only publishes (it never
//! waits for a viewer, and a viewer that stalls loses messages, never cycles).

use std::sync::atomic::AtomicBool;
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::Duration;

use hil_report::monitor::{BusListen, MonitorOptions, MonitorOutcome};

pub struct LiveView {
    thread: JoinHandle<Result<MonitorOutcome, String>>,
    stop: Arc<AtomicBool>,
}

/// How long the monitor may take to start (its subscribers and server) beyond the viewer's wait.
const START_TIMEOUT: Duration = Duration::from_secs(10);

/// How long the monitor may take after the run to see its final sample.
const FINISH_TIMEOUT: Duration = Duration::from_secs(5);

impl LiveView {
    /// Starts serving `prefix`'s telemetry on `addr`; returns once it listens (and a viewer
    /// subscribed, or `wait` passed). A server that cannot start is an error naming the address.
    /// `bus`: the run's bus, listened to for `/can` and `/log`.
    pub fn start(prefix: &str, addr: std::net::SocketAddr, wait: Option<Duration>, rig: &bridge::Rig, bus: BusListen) -> Result<LiveView, String> {
        let opts = MonitorOptions {
            prefix: prefix.to_string(),
            duration: None,
            record: None,
            report: None,
            // The run's end is its final sample; this only ends a monitor whose run died.
            idle_timeout: Duration::from_secs(3),
            status: false,
            mcap: None,
            live: Some(addr),
            live_wait: wait,
            node: "controller".into(),
            bus: Some(bus),
            rig: rig.clone(),
        };
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = mpsc::channel();
        let thread_stop = stop.clone();
        let thread = std::thread::Builder::new()
            .name("live-view".into())
            .spawn(move || hil_report::monitor::run_with(&opts, &thread_stop, || { let _ = ready_tx.send(()); }).map_err(|e| e.to_string()))
            .map_err(|e| format!("--live: cannot start its thread: {e}"))?;
        match ready_rx.recv_timeout(wait.unwrap_or_default() + START_TIMEOUT) {
            Ok(()) => Ok(LiveView { thread, stop }),
            // It ended before it was ready: its error says why.
            Err(mpsc::RecvTimeoutError::Disconnected) => Err(thread.join().map_or_else(|_| "--live: the monitor panicked".to_string(), |r| r.err().unwrap_or_default())),
            Err(mpsc::RecvTimeoutError::Timeout) => Err(format!("--live: the monitor did not start within {} s", START_TIMEOUT.as_secs())),
        }
    }

    /// After the run: the monitor ends at the run's final sample (or its idle timeout); what it
    /// received and lost, in words.
    pub fn finish(self) -> String {
        // A run that published nothing has no final sample: the monitor is stopped after a while.
        let deadline = std::time::Instant::now() + FINISH_TIMEOUT;
        while !self.thread.is_finished() && std::time::Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let outcome = self.thread.join();
        match outcome {
            Ok(Ok(out)) => format!("live: served controller samples {} (lost before the server {}), plant samples {} (lost {})", out.controller.received, out.controller.lost, out.plant.received, out.plant.lost),
            Ok(Err(e)) => format!("live: the view ended with an error: {e}"),
            Err(_) => "live: the view's thread panicked".to_string(),
        }
    }
}
