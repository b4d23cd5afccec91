//! `hil-bridge monitor`: subscribes to the controller's and the emulator's telemetry, shows a live
//! status line, records every controller sample, counts what was lost, writes the latency report.

use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::report::ReportBuilder;
use crate::telemetry::{self, flag, ControllerSample, GapCounter, PlantSample, TelemetrySubscriber};
use crate::timing::{histogram, record};

#[derive(Debug, Clone)]
pub struct MonitorOptions {
    pub prefix: String,
    pub duration: Option<Duration>,
    pub record: Option<PathBuf>,
    pub report: Option<PathBuf>,
    /// Stop when samples stop for this long after they started.
    pub idle_timeout: Duration,
    /// Print the live status line (to stderr) once a second.
    pub status: bool,
}

#[derive(Debug, Clone, Default)]
pub struct MonitorOutcome {
    pub controller: GapCounter,
    pub plant: GapCounter,
    pub saw_final: bool,
    pub loop_met: Option<bool>,
    pub cleaned_dead_nodes: usize,
}

fn progress_bar(done: f64, total: f64) -> String {
    let n = 20;
    let filled = ((done / total).clamp(0.0, 1.0) * n as f64).round() as usize;
    format!("[{}{}] {done:5.1}/{total:.0} s", "#".repeat(filled), ".".repeat(n - filled))
}

#[derive(Debug, thiserror::Error)]
pub enum MonitorError {
    #[error(transparent)]
    Telemetry(#[from] telemetry::TelemetryError),
    #[error("--record {}: {source}", .path.display())]
    Record { path: std::path::PathBuf, source: std::io::Error },
    #[error("--report: {0}")]
    Report(#[from] crate::report::ReportError),
}

pub fn run(opts: &MonitorOptions, stop: &AtomicBool) -> Result<MonitorOutcome, MonitorError> {
    let (controller_name, plant_name) = telemetry::service_names(&opts.prefix);
    let controller = TelemetrySubscriber::<ControllerSample>::create(&controller_name)?;
    let plant = TelemetrySubscriber::<PlantSample>::create(&plant_name)?;
    let mut out = MonitorOutcome { cleaned_dead_nodes: controller.cleaned_dead_nodes + plant.cleaned_dead_nodes, ..MonitorOutcome::default() };
    let mut recorder = match &opts.record {
        Some(p) => {
            let record_error = |source| MonitorError::Record { path: p.clone(), source };
            let mut w = std::io::BufWriter::new(std::fs::File::create(p).map_err(record_error)?);
            telemetry::write_record_header(&mut w).map_err(record_error)?;
            Some(w)
        }
        None => None,
    };
    let mut report = opts.report.as_ref().map(|_| ReportBuilder::new());
    let start = Instant::now();
    let mut last_sample = None::<Instant>;
    let mut second = histogram();
    let mut second_count = 0u64;
    let mut worst_error_m: f64 = 0.0;
    let mut next_status = start + Duration::from_secs(1);
    let mut last_status_lost = 0;
    'outer: while !stop.load(Ordering::Relaxed) {
        let mut got = false;
        while let Some(s) = controller.receive()? {
            got = true;
            if s.flags & flag::FINAL != 0 {
                out.saw_final = true;
                break 'outer;
            }
            out.controller.see(s.cycle);
            if let Some(w) = recorder.as_mut() {
                telemetry::write_record(w, &s).map_err(|source| MonitorError::Record { path: opts.record.clone().unwrap_or_default(), source })?;
            }
            if let Some(r) = report.as_mut() {
                r.add(&s);
            }
            record(&mut second, s.wakeup_ns);
            second_count += 1;
            worst_error_m = s.joint_error.iter().fold(worst_error_m, |m, e| m.max(e.abs()));
        }
        while let Some(p) = plant.receive()? {
            got = true;
            out.plant.see(p.sync);
        }
        let now = Instant::now();
        if got {
            last_sample = Some(now);
        } else if last_sample.is_some_and(|t| now - t > opts.idle_timeout) {
            break;
        }
        if opts.duration.is_some_and(|d| now - start >= d) {
            break;
        }
        if now >= next_status {
            if opts.status {
                let elapsed = (now - start).as_secs_f64();
                let (p99, max) = if second.is_empty() { (0.0, 0.0) } else { (second.value_at_quantile(0.99) as f64 / 1e3, second.max() as f64 / 1e3) };
                let bar = opts.duration.map(|d| progress_bar(elapsed, d.as_secs_f64())).unwrap_or_else(|| format!("{elapsed:6.1} s"));
                let lost = out.controller.lost;
                eprint!(
                    "\r{bar}  {second_count:4} Hz  wake-up p99 {p99:7.1} µs max {max:7.1} µs  worst |e| {:.2} mm  lost {lost}{}  plant {} ",
                    worst_error_m * 1e3,
                    if lost > last_status_lost { "!" } else { "" },
                    out.plant.received
                );
                let _ = std::io::stderr().flush();
                last_status_lost = lost;
            }
            second.reset();
            second_count = 0;
            next_status += Duration::from_secs(1);
        }
        // The subscribers buffer 4 s of samples; polling every millisecond keeps them near empty.
        std::thread::sleep(Duration::from_millis(1));
    }
    // The emulator's last samples may still be on their way when the controller's run ends.
    let settle = Instant::now() + Duration::from_millis(100);
    while Instant::now() < settle {
        while let Some(p) = plant.receive()? {
            out.plant.see(p.sync);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    if opts.status {
        eprintln!();
    }
    if let Some(mut w) = recorder {
        w.flush().map_err(|source| MonitorError::Record { path: opts.record.clone().unwrap_or_default(), source })?;
    }
    if let (Some(r), Some(dir)) = (report, &opts.report) {
        let summary = serde_json::json!({
            "source": "hil-bridge monitor",
            "telemetry": opts.prefix,
            "controller_samples": out.controller.received,
            "controller_samples_lost": out.controller.lost,
            "plant_samples": out.plant.received,
            "plant_samples_lost": out.plant.lost,
            "run_finished": out.saw_final,
        });
        out.loop_met = Some(r.finish(dir, &summary)?);
    }
    Ok(out)
}
