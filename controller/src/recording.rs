//! A run on its channels (`hil_report::recording`), into an MCAP file (`--mcap FILE`) and/or
//! served live (`controller sim --live --pace 1`: played at the pace of real time): each cycle on
//! `/controller`, the plant's truth on `/plant` (a simulation's, the modelled drives'), the bus
//! on `/can` with what it tells on `/log`, the platform in 3D on `/platform`, the summary and
//! the latency report. Log times are the run's clock: virtual in a simulation (0 at cycle 0, or
//! the modelled bus's clock), the controller's CLOCK_MONOTONIC in real time.

use std::time::{Duration, Instant};

use bridge::canopen::BusConfig;
use bridge::frame::Frame;
use bridge::telemetry::{ControllerSample, PlantSample};
use hil_report::mcap::McapError;
use hil_report::recording::{Outputs, RecordingError, RecordingSetup, RunRecorder};
use hil_report::report::LatencyReport;

use crate::cycle::{ControlCycle, CycleRecord};
use crate::summary::RunSummary;

/// What a run leaves for its recording.
pub struct RunRecording<'a> {
    /// The law's cycles (its trace) and the rig.
    pub cycle: &'a ControlCycle,
    /// Real time: the loop's samples with their latencies and flags (a missed period has one,
    /// the trace has no cycle for it). None: the trace alone (a simulation).
    pub samples: Option<&'a [ControllerSample]>,
    /// Cycle 0's t_k on the run's clock (ns).
    pub t0_ns: u64,
    pub ground_truth: &'a [(u64, PlantSample)],
    /// Every frame on the bus at its instant on the run's clock (ns).
    pub frames: &'a [(u64, Frame)],
    pub bus: &'a BusConfig,
    pub summary: &'a RunSummary,
    pub latency: Option<&'a LatencyReport>,
}

/// The trace's cycle as a sample (no latencies: a simulation's are not measured).
fn sample_of(cycle: &ControlCycle, r: &CycleRecord) -> ControllerSample {
    ControllerSample {
        cycle: r.cycle,
        t_s: cycle.time_of(r.cycle),
        q: r.q.into(),
        qd: r.qd.into(),
        q_desired: r.q_desired.into(),
        joint_error: r.joint_error.into(),
        sync_error: r.sync_error.into(),
        sliding: r.sliding.into(),
        forces: r.forces.into(),
        pose_error: r.pose_error.into(),
        ..ControllerSample::default()
    }
}

enum Event {
    Controller(usize),
    Plant(usize),
    Frame(usize),
}

/// How a finished run's messages are played to a live viewer: `pace` × real time (1: as the run
/// went), after waiting up to `wait_for_viewer` for one to subscribe to `/controller`.
#[derive(Debug, Clone, Copy)]
pub struct Pacing {
    pub pace: f64,
    pub wait_for_viewer: Option<Duration>,
}

/// Puts the run on its channels into `outputs`, every topic's messages merged in log-time order
/// (paced by `pacing`, else at once). Returns the messages logged per topic (controller, plant,
/// can, log, platform).
/// `announce` is told of the live server once it serves.
pub fn write_run(outputs: &Outputs, r: &RunRecording, pacing: Option<Pacing>, announce: impl FnOnce(&hil_report::live::LiveServer)) -> Result<[u64; 5], RecordingError> {
    let period_ns = (r.cycle.period_s * 1e9).round() as u64;
    let trace = r.cycle.trace();
    let owned: Vec<ControllerSample>;
    let samples: &[ControllerSample] = match r.samples {
        Some(s) => s,
        None => {
            owned = trace.iter().map(|rec| sample_of(r.cycle, rec)).collect();
            &owned
        }
    };
    // The trace's latch instant of each sample's cycle (both in cycle order; a missed period has none).
    let mut latched = Vec::with_capacity(samples.len());
    let mut next = trace.iter().peekable();
    for s in samples {
        while next.peek().is_some_and(|rec| rec.cycle < s.cycle) {
            next.next();
        }
        latched.push(next.peek().filter(|rec| rec.cycle == s.cycle).map(|rec| rec.t));
    }
    let log_time = |s: &ControllerSample| r.t0_ns + s.cycle * period_ns;
    let mut events: Vec<(u64, Event)> = Vec::with_capacity(samples.len() + r.ground_truth.len() + r.frames.len());
    events.extend(samples.iter().enumerate().map(|(i, s)| (log_time(s), Event::Controller(i))));
    events.extend(r.ground_truth.iter().enumerate().map(|(i, (t, _))| (*t, Event::Plant(i))));
    events.extend(r.frames.iter().enumerate().map(|(i, (t, _))| (*t, Event::Frame(i))));
    events.sort_by_key(|(t, _)| *t);
    let setup = RecordingSetup { rig: r.cycle.rig.clone(), bus: r.bus.clone(), node: "controller".into(), timed: r.samples.is_some() };
    let mut rec = RunRecorder::create(outputs, setup)?;
    if let Some(live) = rec.live() {
        announce(live);
        if let Some(wait) = pacing.and_then(|p| p.wait_for_viewer) {
            live.wait_for_subscriber("/controller", wait);
        }
    }
    let first_ns = events.first().map_or(r.t0_ns, |(t, _)| *t);
    let start = Instant::now();
    for (t, event) in &events {
        if let Some(p) = pacing {
            let due = start + Duration::from_secs_f64((t - first_ns) as f64 * 1e-9 / p.pace);
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
        match *event {
            Event::Controller(i) => rec.controller(*t, &samples[i], latched[i]),
            Event::Plant(i) => rec.plant(*t, &r.ground_truth[i].1),
            Event::Frame(i) => rec.frame(*t, &r.frames[i].1),
        }
    }
    let end_ns = events.last().map_or(r.t0_ns, |(t, _)| *t);
    let summary = serde_json::to_value(r.summary).map_err(|source| McapError::Encode { path: outputs.mcap.unwrap_or(std::path::Path::new("live")).to_path_buf(), what: "summary.json".into(), source })?;
    Ok(rec.finish(r.t0_ns, period_ns, end_ns, &summary, r.latency)?)
}
