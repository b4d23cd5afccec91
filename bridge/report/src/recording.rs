//! A run's channels, as an MCAP recording and live (the same code for `controller sim|run
//! --mcap|--live` and `hil-bridge monitor --mcap|--live`), through Foxglove's SDK:
//!
//! - `/controller`: each cycle's sample (`hexapod.ControllerCycle`),
//! - `/plant`: the plant's ground truth (`hexapod.PlantTruth`),
//! - `/can`: every frame with its CANopen function and node, a bus cycle's frames a message
//!   (`hexapod.CanFrames`),
//! - `/log`: start-up steps, drive state changes, EMCY, SDO aborts, overrun bursts with their
//!   attribution, the stop and its cause (`foxglove.Log`),
//! - `/platform`: the base, the moving platform and the six legs in 3D (`foxglove.SceneUpdate`),
//!   from the measured legs by forward kinematics, at most every `PLATFORM_EVERY` cycles;
//!
//! and, in the file, at the end the run's summary (metadata `run`, attachment `summary.json`)
//! and the latency report (metadata `latency`, attachments `latency.json`, `report.md`). Log
//! times are the run's clock in ns, given by the caller. Logging never fails nor waits: the
//! file's errors come at `finish`, a viewer's queue drops its oldest (`live`).

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;

use bridge::canopen::BusConfig;
use bridge::frame::Frame;
use bridge::kinematics;
use bridge::meaning::FrameMeaning;
use bridge::stall_probe::OverrunBurst;
use bridge::telemetry::{flag, ControllerSample, PlantSample};
use bridge::Rig;
use foxglove::schemas::{Color, LinePrimitive, Log, Point3, Pose, Quaternion, SceneEntity, SceneUpdate, Timestamp, Vector3 as FoxVector3};
use foxglove::{Channel, Context, PartialMetadata, RawChannel};
use nalgebra::{Vector3, Vector6};

use crate::live::{LiveError, LiveServer};
use crate::mcap::{McapError, McapFile};
use crate::messages::{encode_into, schema_in_package, CanFrames, ControllerCycle, PlantTruth, PACKAGE};
use crate::report::LatencyReport;

/// `/platform` at 100 Hz of a 1 kHz loop: smooth in a 3D view, a tenth of the bytes.
pub const PLATFORM_EVERY: u64 = 10;

/// A `/can` message holds the frames from a SYNC to the next, and at most this long a stretch
/// (a boot's traffic has no SYNC): a period of the 1 kHz loop.
pub const CAN_BATCH_NS: u64 = 1_000_000;

/// foxglove.LogLevel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    Info = 2,
    Warning = 3,
    Error = 4,
}

/// How a recording is made.
#[derive(Debug, Clone)]
pub struct RecordingSetup {
    /// The platform's geometry (`/platform`).
    pub rig: Rig,
    /// The bus the frames are decoded on (`/can`).
    pub bus: BusConfig,
    /// Who wrote the recording: `/log`'s `name`, the live server's.
    pub node: String,
    /// The samples carry measured latencies (a real-time run); a simulation's are not written.
    pub timed: bool,
}

/// Where the channels go: a file, a live server, or both.
#[derive(Debug, Clone, Default)]
pub struct Outputs<'a> {
    pub mcap: Option<&'a Path>,
    pub live: Option<SocketAddr>,
}

#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("--mcap {0}")]
    Mcap(#[from] McapError),
    #[error(transparent)]
    Live(#[from] LiveError),
    #[error("channel {topic}: {source}")]
    Channel { topic: String, source: foxglove::FoxgloveError },
}

fn time(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn flag_names(flags: u32) -> Vec<&'static str> {
    [(flag::OVERRUN, "overrun"), (flag::FEEDBACK_MISSING, "feedback-missing"), (flag::SAFE_STOP, "safe-stop"), (flag::LOCKSTEP, "lockstep"), (flag::MISSED_PERIOD, "missed-period")]
        .into_iter()
        .filter(|(bit, _)| flags & bit != 0)
        .map(|(_, name)| name)
        .collect()
}

fn legs_of(bits: u32) -> Vec<u32> {
    (0..6u32).filter(|i| bits & (1 << i) != 0).map(|i| i + 1).collect()
}

/// Per node, what `/log` last said of it (a state is logged when it changes).
#[derive(Default, Clone, Copy)]
struct NodeSeen {
    nmt_state: Option<&'static str>,
    cia402_state: Option<&'static str>,
}

/// One of the project's channels: its raw channel and a buffer its messages are encoded in.
struct OwnTopic {
    channel: Arc<RawChannel>,
    buffer: Vec<u8>,
}

impl OwnTopic {
    fn new<T: foxglove::Encode>(ctx: &Arc<Context>, topic: &str) -> Result<OwnTopic, RecordingError> {
        let builder = ctx.channel_builder(topic).message_encoding("protobuf").schema(schema_in_package::<T>(PACKAGE));
        let channel = builder.build_raw().map_err(|source| RecordingError::Channel { topic: topic.to_string(), source })?;
        Ok(OwnTopic { channel, buffer: Vec::new() })
    }

    fn log<T: foxglove::Encode>(&mut self, log_time_ns: u64, message: &T) {
        encode_into(message, &mut self.buffer);
        self.channel.log_with_meta(&self.buffer, PartialMetadata::with_log_time(log_time_ns));
    }
}

pub struct RunRecorder {
    ctx: Arc<Context>,
    file: Option<McapFile>,
    live: Option<LiveServer>,
    setup: RecordingSetup,
    controller: OwnTopic,
    plant: OwnTopic,
    can: OwnTopic,
    /// The `/can` message being filled, and its log time.
    can_batch: CanFrames,
    can_batch_ns: u64,
    log: Channel<Log>,
    platform: Channel<SceneUpdate>,
    nodes: [NodeSeen; 128],
    fk_guess: Vector6<f64>,
    next_platform_cycle: u64,
    last_log_ns: u64,
    /// What was logged per topic: controller, plant, can (frames), log, platform.
    pub counts: [u64; 5],
}

fn point(v: &Vector3<f64>) -> Point3 {
    Point3 { x: v.x, y: v.y, z: v.z }
}

fn line(kind: foxglove::schemas::line_primitive::Type, points: Vec<Point3>, thickness: f64, (r, g, b): (f64, f64, f64)) -> LinePrimitive {
    let pose = Pose { position: Some(FoxVector3 { x: 0.0, y: 0.0, z: 0.0 }), orientation: Some(Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }) };
    LinePrimitive { r#type: kind as i32, pose: Some(pose), thickness, scale_invariant: true, points, color: Some(Color { r, g, b, a: 1.0 }), colors: Vec::new(), indices: Vec::new() }
}

fn entity(at: Timestamp, id: &str, line: LinePrimitive) -> SceneEntity {
    SceneEntity { timestamp: Some(at), frame_id: "base".into(), id: id.into(), lines: vec![line], ..SceneEntity::default() }
}

impl RunRecorder {
    /// The run's channels into `outputs` (none: the channels log nowhere, cheaply).
    pub fn create(outputs: &Outputs, setup: RecordingSetup) -> Result<RunRecorder, RecordingError> {
        let ctx = Context::new();
        let file = outputs.mcap.map(|path| McapFile::create(&ctx, path)).transpose()?;
        let live = outputs.live.map(|addr| LiveServer::start(&ctx, addr, &setup.node)).transpose()?;
        let controller = OwnTopic::new::<ControllerCycle>(&ctx, "/controller")?;
        let plant = OwnTopic::new::<PlantTruth>(&ctx, "/plant")?;
        let can = OwnTopic::new::<CanFrames>(&ctx, "/can")?;
        let log = ctx.channel_builder("/log").build::<Log>();
        let platform = ctx.channel_builder("/platform").build::<SceneUpdate>();
        let fk_guess = setup.rig.home_pose;
        Ok(RunRecorder { ctx, file, live, setup, controller, plant, can, can_batch: CanFrames::default(), can_batch_ns: 0, log, platform, nodes: [NodeSeen::default(); 128], fk_guess, next_platform_cycle: 0, last_log_ns: 0, counts: [0; 5] })
    }

    /// The live server, when the channels are served.
    pub fn live(&self) -> Option<&LiveServer> {
        self.live.as_ref()
    }

    /// One controller sample at `log_time_ns` (its t_k on the run's clock); `latched_s`: the
    /// instant its feedback was latched, where the writer knows it (the controller's trace).
    pub fn controller(&mut self, log_time_ns: u64, s: &ControllerSample, latched_s: Option<f64>) {
        let missed = s.flags & flag::MISSED_PERIOD != 0;
        let timed = self.setup.timed && !missed;
        let us = |ns: u64| timed.then(|| ns as f64 / 1e3);
        let state = |v: &[f64; 6]| if missed { Vec::new() } else { v.to_vec() };
        let message = ControllerCycle {
            cycle: s.cycle,
            t_s: s.t_s,
            latched_s,
            flags: flag_names(s.flags),
            q: state(&s.q),
            qd: state(&s.qd),
            q_desired: state(&s.q_desired),
            joint_error: state(&s.joint_error),
            sync_error: state(&s.sync_error),
            sliding: state(&s.sliding),
            forces: state(&s.forces),
            pose_error: state(&s.pose_error),
            wakeup_us: us(s.wakeup_ns),
            period_us: us(s.period_ns),
            compute_us: us(s.compute_ns),
            bus_rtt_us: us(s.bus_rtt_ns).filter(|_| s.bus_rtt_ns > 0),
            cycle_us: us(s.cycle_ns),
            missing_legs: legs_of(s.missing_legs),
        };
        self.controller.log(log_time_ns, &message);
        self.counts[0] += 1;
        if !missed && s.cycle >= self.next_platform_cycle {
            self.next_platform_cycle = s.cycle + PLATFORM_EVERY;
            self.platform(log_time_ns, &Vector6::from(s.q));
        }
    }

    /// The platform where the measured strokes put it (forward kinematics, warm-started).
    fn platform(&mut self, log_time_ns: u64, strokes: &Vector6<f64>) {
        let Ok(pose) = kinematics::forward_kinematics(&self.setup.rig, strokes, &self.fk_guess) else { return };
        let Ok(geometry) = kinematics::inverse_kinematics(&self.setup.rig, &pose) else { return };
        self.fk_guess = pose;
        use foxglove::schemas::line_primitive::Type;
        let base: Vec<Point3> = self.setup.rig.base_joints.iter().map(point).collect();
        let top: Vec<Point3> = geometry.platform_joints.iter().map(point).collect();
        let legs: Vec<Point3> = self.setup.rig.base_joints.iter().zip(&geometry.platform_joints).flat_map(|(b, a)| [point(b), point(a)]).collect();
        let at = time(log_time_ns);
        let entities = vec![
            entity(at, "base", line(Type::LineLoop, base, 4.0, (0.5, 0.5, 0.5))),
            entity(at, "platform", line(Type::LineLoop, top, 4.0, (0.2, 0.4, 0.9))),
            entity(at, "legs", line(Type::LineList, legs, 6.0, (0.95, 0.55, 0.1))),
        ];
        self.platform.log_with_time(&SceneUpdate { deletions: Vec::new(), entities }, log_time_ns);
        self.counts[4] += 1;
    }

    /// The plant's ground truth at `log_time_ns`.
    pub fn plant(&mut self, log_time_ns: u64, p: &PlantSample) {
        let q = kinematics::inverse_kinematics(&self.setup.rig, &Vector6::from(p.pose)).map(|g| g.strokes.as_slice().to_vec()).unwrap_or_default();
        let states = p.statuswords.map(|sw| bridge::cia402::State::from_statusword(sw).map_or("no CiA 402 state", bridge::meaning::cia402_state_name));
        let motor_q = if p.motor_strokes.iter().all(|x| x.is_finite()) { p.motor_strokes.to_vec() } else { Vec::new() };
        let message = PlantTruth { sync: p.sync, t_s: p.t_s, pose: p.pose, rates: p.rates, q, applied_forces: p.applied_forces, delivered_forces: p.delivered_forces, motor_q, cia402_states: states, brakes_engaged: legs_of(p.brakes), faults_total: p.faults_total };
        self.plant.log(log_time_ns, &message);
        self.counts[1] += 1;
    }

    /// One frame on the bus at `log_time_ns` (in time order), and what it changes that `/log`
    /// tells. `/can` gets it with the next message: a SYNC, or a frame past the batch's stretch,
    /// starts one.
    pub fn frame(&mut self, log_time_ns: u64, frame: &Frame) {
        let m = FrameMeaning::of(&self.setup.bus, frame);
        let starts_batch = m.function == "SYNC" || log_time_ns.saturating_sub(self.can_batch_ns) >= CAN_BATCH_NS;
        if starts_batch || self.can_batch.is_empty() {
            self.flush_can();
            self.can_batch_ns = log_time_ns;
        }
        let b = &mut self.can_batch;
        b.offset_ns.push(log_time_ns.saturating_sub(self.can_batch_ns));
        b.id.push(frame.id);
        b.flags.push(u32::from(frame.extended) | u32::from(frame.remote) << 1 | u32::from(frame.error) << 2 | u32::from(frame.fd) << 3);
        b.data.push(foxglove::bytes::Bytes::copy_from_slice(frame.data()));
        b.function.push(m.function);
        b.node.push(m.node.map_or(0, u32::from));
        self.counts[2] += 1;
        self.log_frame_event(log_time_ns, &m);
    }

    /// The `/can` message filled so far, logged.
    fn flush_can(&mut self) {
        if !self.can_batch.is_empty() {
            self.can.log(self.can_batch_ns, &self.can_batch);
            self.can_batch.clear();
        }
    }

    /// What a frame changes that `/log` tells: NMT commands, boot-ups, state changes, EMCY, SDO
    /// aborts, error frames.
    fn log_frame_event(&mut self, log_time_ns: u64, m: &FrameMeaning) {
        let node = m.node.unwrap_or(0) as usize & 0x7F;
        match m.function {
            "NMT" => {
                let to = m.node.map_or("all nodes".to_string(), |n| format!("node {n}"));
                self.log(log_time_ns, Level::Info, &format!("NMT {} → {to}", m.nmt_command.unwrap_or("?")));
            }
            "boot-up" => {
                self.nodes[node] = NodeSeen { nmt_state: Some("boot-up"), cia402_state: None };
                self.log(log_time_ns, Level::Info, &format!("node {node}: boot-up"));
            }
            "heartbeat" | "guard response" if self.nodes[node].nmt_state != m.nmt_state => {
                self.nodes[node].nmt_state = m.nmt_state;
                self.log(log_time_ns, Level::Info, &format!("node {node}: NMT {}", m.nmt_state.unwrap_or("?")));
            }
            "TPDO2" if self.nodes[node].cia402_state != m.cia402_state => {
                self.nodes[node].cia402_state = m.cia402_state;
                let level = if m.cia402_state.is_some_and(|s| s.starts_with("Fault")) { Level::Error } else { Level::Info };
                self.log(log_time_ns, level, &format!("node {node}: CiA 402 {}", m.cia402_state.unwrap_or("?")));
            }
            "EMCY" => {
                let text = format!("node {node}: EMCY {:#06x} {} (error register: {})", m.emcy_code.unwrap_or(0), m.emcy_words.unwrap_or(""), m.error_register.as_deref().unwrap_or(""));
                self.log(log_time_ns, if m.emcy_code == Some(0) { Level::Info } else { Level::Error }, &text);
            }
            "SDO response" if m.sdo_abort.is_some() => {
                let text = format!("node {node}: SDO abort on {:04X}h:{}: {}", m.sdo_index.unwrap_or(0), m.sdo_subindex.unwrap_or(0), m.sdo_abort.unwrap_or(""));
                self.log(log_time_ns, Level::Warning, &text);
            }
            "error frame" => self.log(log_time_ns, Level::Warning, &format!("error frame: {}", m.text)),
            _ => {}
        }
    }

    /// One `/log` line at `log_time_ns`.
    pub fn log(&mut self, log_time_ns: u64, level: Level, message: &str) {
        let entry = Log { timestamp: Some(time(log_time_ns)), level: level as i32, message: message.to_string(), name: self.setup.node.clone(), file: String::new(), line: 0 };
        self.log.log_with_time(&entry, log_time_ns);
        self.last_log_ns = self.last_log_ns.max(log_time_ns);
        self.counts[3] += 1;
    }

    /// Ends the run: `/log` gets the overrun bursts with their attribution (cycle k at
    /// `t0_ns + k·period_ns`) and how the run ended (at `end_ns`); the summary and the latency
    /// report go into the file as metadata and attachments. Returns what was logged per topic.
    pub fn finish(mut self, t0_ns: u64, period_ns: u64, end_ns: u64, summary: &serde_json::Value, latency: Option<&LatencyReport>) -> Result<[u64; 5], McapError> {
        self.flush_can();
        self.log_run_end(t0_ns, period_ns, end_ns, summary);
        if let Some(file) = &self.file {
            write_summary(file, end_ns, summary, latency)?;
        }
        let counts = self.counts;
        // The viewers' channels end with the run (the server stops when dropped).
        drop(self.live.take());
        drop(self.ctx);
        match self.file.take() {
            Some(file) => file.finish().map(|()| counts),
            None => Ok(counts),
        }
    }

    fn log_run_end(&mut self, t0_ns: u64, period_ns: u64, end_ns: u64, summary: &serde_json::Value) {
        if let Some(law) = summary["law"].as_str() {
            let rate = summary["rate_hz"].as_f64().map_or(String::new(), |r| format!(" at {r} Hz"));
            self.log(t0_ns, Level::Info, &format!("cycle 0: the cyclic phase begins, law {law}{rate}"));
        }
        // The run summary's fields, flat (a RunSummary's JSON: its real-time and bus parts
        // flattened into it).
        let bursts: Vec<OverrunBurst> = serde_json::from_value(summary["overrun_bursts"].clone()).unwrap_or_default();
        for b in &bursts {
            self.log(t0_ns + b.first * period_ns, Level::Warning, &format!("overrun, {}", b.words()));
        }
        let cycles = summary["cycles"].as_u64().unwrap_or(0);
        match summary["stop_reason"].as_str().or(summary["sim_stop_reason"].as_str()) {
            Some(reason) => {
                let by = summary["stop_attribution"].as_str().map(|a| format!(" [{a}]")).unwrap_or_default();
                self.log(end_ns, Level::Error, &format!("ended early in the safe state after {cycles} cycles: {reason}{by}"));
            }
            None => self.log(end_ns, Level::Info, &format!("completed {cycles} cycles")),
        }
    }
}

/// The run's summary and latency report into the file: metadata and attachments.
fn write_summary(file: &McapFile, end_ns: u64, summary: &serde_json::Value, latency: Option<&LatencyReport>) -> Result<(), McapError> {
    let mut run = BTreeMap::new();
    if let Some(fields) = summary.as_object() {
        for (key, value) in fields {
            match value {
                serde_json::Value::String(s) => drop(run.insert(key.clone(), s.clone())),
                serde_json::Value::Number(_) | serde_json::Value::Bool(_) => drop(run.insert(key.clone(), value.to_string())),
                _ => {}
            }
        }
    }
    if let Some(step) = summary["tracking"]["mean_abs_force_step_n"].as_f64() {
        run.insert("mean_abs_force_step_n".to_string(), step.to_string());
    }
    file.metadata("run", run)?;
    file.attach_json("summary.json", end_ns, summary)?;
    if let Some(report) = latency {
        let mut entries = BTreeMap::from([("verdict".to_string(), report.verdict.clone()), ("met".to_string(), report.met.to_string()), ("overruns".to_string(), report.overruns.to_string())]);
        for (name, p) in report.table_us.rows() {
            if let Some(p99) = p.p99 {
                entries.insert(format!("{name}_p99_us"), format!("{p99:.1}"));
            }
        }
        file.metadata("latency", entries)?;
        file.attach_json("latency.json", end_ns, report)?;
        file.attach_bytes("report.md", end_ns, "text/markdown", report.markdown.as_bytes())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use bridge::canopen::{Message, NmtState, NodeId};
    use bridge::cia402::State;
    use serde_json::json;

    fn read(path: &Path) -> Vec<(String, u64, serde_json::Value)> {
        crate::mcap::read_messages(&std::fs::read(path).unwrap()).unwrap()
    }

    fn to_file(path: &Path) -> Outputs<'_> {
        Outputs { mcap: Some(path), live: None }
    }

    fn setup(timed: bool) -> RecordingSetup {
        RecordingSetup { rig: Rig::paper(), bus: BusConfig::default_six(), node: "test".into(), timed }
    }

    /// Each topic gets what it was given; a period a stall took has no state; the platform comes
    /// every tenth cycle; the latencies only where they were measured.
    #[test]
    fn samples_become_controller_plant_and_platform_messages() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        let mut rec = RunRecorder::create(&to_file(&path), setup(true)).unwrap();
        let home = kinematics::inverse_kinematics(&Rig::paper(), &Rig::paper().home_pose).unwrap().strokes;
        for k in 0..25u64 {
            let mut s = ControllerSample { cycle: k, t_s: k as f64 * 1e-3, q: home.into(), wakeup_ns: 12_000, bus_rtt_ns: 300_000, ..ControllerSample::default() };
            if k == 7 {
                s.flags = flag::OVERRUN | flag::MISSED_PERIOD;
            }
            rec.controller(k * 1_000_000, &s, Some(k as f64 * 1e-3));
        }
        rec.plant(5, &PlantSample { sync: 1, pose: Rig::paper().home_pose.into(), statuswords: [State::OperationEnabled.statusword_bits(); 6], brakes: 0b100, ..PlantSample::default() });
        let counts = rec.finish(0, 1_000_000, 24_000_000, &json!({ "law": "ftsm", "cycles": 25 }), None).unwrap();
        assert_eq!(counts, [25, 1, 0, 2, 3]);
        let messages = read(&path);
        let controller: Vec<_> = messages.iter().filter(|(t, _, _)| t == "/controller").collect();
        assert_eq!(controller[3].2["wakeup_us"], 12.0);
        assert_eq!(controller[3].2["latched_s"], 0.003);
        assert_eq!(controller[7].2["flags"], json!(["overrun", "missed-period"]));
        assert!(controller[7].2["q"] == json!([]) && controller[7].2.get("wakeup_us").is_none(), "{}", controller[7].2);
        assert_eq!(controller[3].2["q"].as_array().unwrap().len(), 6);
        let platform: Vec<u64> = messages.iter().filter(|(t, _, _)| t == "/platform").map(|(_, at, _)| *at).collect();
        assert_eq!(platform, [0, 10_000_000, 20_000_000]);
        let (_, _, update) = messages.iter().find(|(t, _, _)| t == "/platform").unwrap();
        // At home, each drawn leg is as long as the rig's leg at its home stroke.
        let legs = &update["entities"][2]["lines"][0]["points"];
        let length = |i: usize| {
            let p = |j: usize, c: &str| legs[j][c].as_f64().unwrap();
            ((p(2 * i, "x") - p(2 * i + 1, "x")).powi(2) + (p(2 * i, "y") - p(2 * i + 1, "y")).powi(2) + (p(2 * i, "z") - p(2 * i + 1, "z")).powi(2)).sqrt()
        };
        let expected = kinematics::inverse_kinematics(&Rig::paper(), &Rig::paper().home_pose).unwrap().lengths;
        for i in 0..6 {
            assert!((length(i) - expected[i]).abs() < 1e-9, "leg {i}: {} vs {}", length(i), expected[i]);
        }
        let (_, _, plant) = messages.iter().find(|(t, _, _)| t == "/plant").unwrap();
        assert_eq!((plant["cia402_states"][0].as_str(), &plant["brakes_engaged"]), (Some("Operation enabled"), &json!([3])));
    }

    /// `/log` tells the bus's events once each (a state when it changes), the overrun bursts
    /// with their attribution and how the run ended.
    #[test]
    fn frames_and_the_summary_become_log_lines() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        let bus = BusConfig::default_six();
        let mut rec = RunRecorder::create(&to_file(&path), setup(false)).unwrap();
        let n2 = NodeId::new(2).unwrap();
        let frames = [
            Message::Heartbeat { node: n2, state: NmtState::BootUp },
            Message::Heartbeat { node: n2, state: NmtState::PreOperational },
            Message::Heartbeat { node: n2, state: NmtState::PreOperational },
            Message::Status { node: n2, statusword: State::SwitchOnDisabled.statusword_bits() },
            Message::Status { node: n2, statusword: State::SwitchOnDisabled.statusword_bits() },
            Message::Status { node: n2, statusword: State::Fault.statusword_bits() },
            Message::Emcy { node: n2, code: 0x2310, register: 0x03, vendor: [0; 5] },
        ];
        for (i, m) in frames.iter().enumerate() {
            rec.frame(i as u64 * 1000, &bus.encode(m));
        }
        // As a RunSummary serialises: its bus and real-time parts flattened into it.
        let summary = json!({
            "law": "ftsm", "cycles": 40,
            "stop_reason": "node 2: EMCY",
            "overrun_bursts": [{ "first": 3, "last": 5, "cause": "host", "probe_held_us": 2100.0 }], "stop_attribution": "ours",
        });
        rec.frame(2_000_000, &bus.encode(&Message::Sync { counter: None }));
        rec.frame(2_000_500, &bus.encode(&Message::Heartbeat { node: n2, state: NmtState::PreOperational }));
        rec.finish(1_000_000, 1_000_000, 50_000_000, &summary, None).unwrap();
        // /can: a message from the first frame until the SYNC, then one from the SYNC on, each
        // frame at its instant.
        let can: Vec<(u64, serde_json::Value)> = read(&path).into_iter().filter(|(t, _, _)| t == "/can").map(|(_, at, m)| (at, m)).collect();
        assert_eq!(can.len(), 2, "{can:?}");
        assert_eq!((can[0].0, can[0].1["offset_ns"].clone(), can[0].1["node"][0].clone()), (0, json!([0, 1000, 2000, 3000, 4000, 5000, 6000]), json!(2)));
        assert_eq!(can[0].1["function"], json!(["boot-up", "heartbeat", "heartbeat", "TPDO2", "TPDO2", "TPDO2", "EMCY"]));
        assert_eq!((can[1].0, can[1].1["offset_ns"].clone(), can[1].1["id"].clone()), (2_000_000, json!([0, 500]), json!([0x80, 0x702])));
        let log: Vec<(u64, u64, String)> = read(&path).into_iter().filter(|(t, _, _)| t == "/log").map(|(_, at, m)| (at, m["level"].as_u64().unwrap(), m["message"].as_str().unwrap().to_string())).collect();
        let texts: Vec<&str> = log.iter().map(|(_, _, m)| m.as_str()).collect();
        assert_eq!(texts[..4], ["node 2: boot-up", "node 2: NMT pre-operational", "node 2: CiA 402 Switch on disabled", "node 2: CiA 402 Fault"]);
        assert!(texts[4].starts_with("node 2: EMCY 0x2310"), "{texts:?}");
        assert_eq!(log[5], (1_000_000, Level::Info as u64, "cycle 0: the cyclic phase begins, law ftsm".to_string()));
        assert_eq!(log[6], (4_000_000, Level::Warning as u64, "overrun, cycles 3–5: host (probe held 2.1 ms)".to_string()));
        assert_eq!(log[7], (50_000_000, Level::Error as u64, "ended early in the safe state after 40 cycles: node 2: EMCY [ours]".to_string()));
        assert_eq!((log[3].1, log[4].1), (Level::Error as u64, Level::Error as u64));
    }
}
