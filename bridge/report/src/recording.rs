//! A run as an MCAP recording Foxglove, Lichtblick and PlotJuggler open, written as the run's
//! data comes (the same writer for `controller sim|run --mcap` and `hil-bridge monitor --mcap`):
//!
//! - `/controller`: each cycle's sample (`hexapod.ControllerCycle`),
//! - `/plant`: the plant's ground truth (`hexapod.PlantTruth`),
//! - `/can`: every frame with its CANopen meaning (`hexapod.CanFrame`),
//! - `/log`: start-up steps, drive state changes, EMCY, SDO aborts, overrun bursts with their
//!   attribution, the stop and its cause (`foxglove.Log`),
//! - `/platform`: the base, the moving platform and the six legs in 3D (`foxglove.SceneUpdate`),
//!   from the measured legs by forward kinematics, at most every `PLATFORM_EVERY` cycles;
//!
//! and at the end the run's summary (metadata `run`, attachment `summary.json`) and the latency
//! report (metadata `latency`, attachments `latency.json`, `report.md`). Log times are the run's
//! clock in ns, given by the caller.

use std::collections::BTreeMap;
use std::path::Path;

use bridge::canopen::BusConfig;
use bridge::frame::Frame;
use bridge::kinematics;
use bridge::meaning::FrameMeaning;
use bridge::stall_probe::OverrunBurst;
use bridge::telemetry::{flag, ControllerSample, PlantSample};
use bridge::Rig;
use nalgebra::{Vector3, Vector6};
use serde::Serialize;
use serde_json::json;

use crate::mcap::{McapError, McapRecording, Topic};
use crate::report::LatencyReport;

/// `/platform` at 100 Hz of a 1 kHz loop: smooth in a 3D view, a tenth of the bytes.
pub const PLATFORM_EVERY: u64 = 10;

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
    /// Who wrote the recording: `/log`'s `name`.
    pub node: String,
    /// The samples carry measured latencies (a real-time run); a simulation's are not written.
    pub timed: bool,
}

/// foxglove's time: `{sec, nsec}`.
#[derive(Serialize, Clone, Copy)]
struct Time {
    sec: u64,
    nsec: u32,
}

fn time(ns: u64) -> Time {
    Time { sec: ns / 1_000_000_000, nsec: (ns % 1_000_000_000) as u32 }
}

#[derive(Serialize)]
struct LatencyUs {
    wakeup: f64,
    period: f64,
    compute: f64,
    bus_rtt: Option<f64>,
    cycle: f64,
}

/// `/controller`: what the law saw and did in one cycle. A period a stall took whole has only its
/// cycle, time and flags.
#[derive(Serialize)]
struct ControllerMessage<'a> {
    cycle: u64,
    t_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    latched_s: Option<f64>,
    flags: Vec<&'static str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    q: Option<&'a [f64; 6]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    qd: Option<&'a [f64; 6]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    q_desired: Option<&'a [f64; 6]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    joint_error: Option<&'a [f64; 6]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    sync_error: Option<&'a [f64; 6]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    sliding: Option<&'a [f64; 6]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    forces: Option<&'a [f64; 6]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pose_error: Option<&'a [f64; 6]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    latency_us: Option<LatencyUs>,
    #[serde(skip_serializing_if = "Option::is_none")]
    missing_legs: Option<Vec<u8>>,
}

#[derive(Serialize)]
struct PlantMessage {
    sync: u64,
    t_s: f64,
    pose: [f64; 6],
    rates: [f64; 6],
    /// True strokes q = l − L0 (m), from the pose by inverse kinematics.
    q: Option<[f64; 6]>,
    applied_forces: [f64; 6],
    delivered_forces: [f64; 6],
    /// Motor-side strokes (m), where they differ from the legs' (actuators behind the drives).
    motor_q: Option<[f64; 6]>,
    cia402_states: [&'static str; 6],
    brakes_engaged: Vec<u8>,
    faults_total: u32,
}

#[derive(Serialize)]
struct LogMessage<'a> {
    timestamp: Time,
    level: u8,
    message: &'a str,
    name: &'a str,
    file: &'static str,
    line: u32,
}

/// Per node, what `/log` last said of it (a state is logged when it changes).
#[derive(Default, Clone, Copy)]
struct NodeSeen {
    nmt_state: Option<&'static str>,
    cia402_state: Option<&'static str>,
}

pub struct RunRecorder {
    rec: McapRecording,
    setup: RecordingSetup,
    controller: Topic,
    plant: Topic,
    can: Topic,
    log: Topic,
    platform: Topic,
    nodes: [NodeSeen; 128],
    fk_guess: Vector6<f64>,
    next_platform_cycle: u64,
    last_log_ns: u64,
    /// What was written per topic: controller, plant, can, log, platform.
    pub counts: [u64; 5],
}

fn six(what: &str) -> serde_json::Value {
    json!({ "type": "array", "items": { "type": "number" }, "minItems": 6, "maxItems": 6, "description": what })
}

fn controller_schema() -> serde_json::Value {
    let latency = |what: &str| json!({ "type": ["number", "null"], "description": what });
    json!({
        "title": "hexapod.ControllerCycle",
        "type": "object",
        "properties": {
            "cycle": { "type": "integer", "description": "cycle k (t_k = t0 + k·T)" },
            "t_s": { "type": "number", "description": "t_k (s from cycle 0)" },
            "latched_s": { "type": "number", "description": "when the feedback was latched (s from cycle 0; the controller's trace column t_s)" },
            "flags": { "type": "array", "items": { "type": "string", "enum": ["overrun", "feedback-missing", "safe-stop", "lockstep", "missed-period"] } },
            "q": six("leg strokes measured (m)"),
            "qd": six("leg rates measured (m/s)"),
            "q_desired": six("leg strokes of the reference (m)"),
            "joint_error": six("q − q_desired (m)"),
            "sync_error": six("synchronisation error ε (m)"),
            "sliding": six("sliding variable s"),
            "forces": six("leg forces commanded (N)"),
            "pose_error": six("platform pose error: x, y, z (m), α, β, γ (rad)"),
            "latency_us": {
                "type": "object",
                "description": "this cycle's latencies (real time only)",
                "properties": {
                    "wakeup": latency("woke after t_k (µs)"),
                    "period": latency("since the last cycle's start (µs)"),
                    "compute": latency("the law's computation (µs)"),
                    "bus_rtt": latency("SYNC sent → sixth feedback in (µs); null when feedback was missing"),
                    "cycle": latency("t_k → forces sent (µs)"),
                },
            },
            "missing_legs": { "type": "array", "items": { "type": "integer" }, "description": "legs (1–6) whose feedback was missing" },
        },
        "required": ["cycle", "t_s", "flags"],
    })
}

fn plant_schema() -> serde_json::Value {
    json!({
        "title": "hexapod.PlantTruth",
        "type": "object",
        "properties": {
            "sync": { "type": "integer", "description": "SYNCs the drives had received (cycle k + 1)" },
            "t_s": { "type": "number", "description": "the plant's time (s)" },
            "pose": six("platform pose: x, y, z (m), α, β, γ (rad)"),
            "rates": six("pose rates"),
            "q": { "type": ["array", "null"], "items": { "type": "number" }, "description": "true leg strokes (m)" },
            "applied_forces": six("leg forces commanded and acting, as the drive holds them (N)"),
            "delivered_forces": six("the force each drive's actuator delivered into its screw, mean over the period before t_s (N); the applied force without actuators"),
            "motor_q": { "type": ["array", "null"], "items": { "type": "number" }, "description": "motor-side strokes (m) where the encoders count; null without actuators (the motor is the leg)" },
            "cia402_states": { "type": "array", "items": { "type": "string" }, "description": "each drive's CiA 402 state" },
            "brakes_engaged": { "type": "array", "items": { "type": "integer" }, "description": "legs (1–6) held by their brake" },
            "faults_total": { "type": "integer" },
        },
        "required": ["sync", "t_s", "pose", "rates", "applied_forces"],
    })
}

fn can_schema() -> serde_json::Value {
    let optional = |kind: &str, what: &str| json!({ "type": kind, "description": what });
    json!({
        "title": "hexapod.CanFrame",
        "type": "object",
        "properties": {
            "id": optional("integer", "CAN identifier (COB-ID)"),
            "extended": optional("boolean", "29-bit identifier"),
            "remote": optional("boolean", "remote frame"),
            "error_frame": optional("boolean", "SocketCAN error frame"),
            "fd": optional("boolean", "CAN FD frame"),
            "data": optional("string", "payload in hex"),
            "function": optional("string", "CANopen function: NMT, SYNC, EMCY, TPDO1, TPDO2, RPDO1, SDO request, SDO response, heartbeat, boot-up, guard request, guard response, LSS request, LSS response, error frame, undecoded"),
            "node": optional("integer", "CANopen node id"),
            "text": optional("string", "the whole meaning in one line"),
            "nmt_command": optional("string", "NMT command"),
            "nmt_state": optional("string", "NMT state (heartbeat, guarding)"),
            "sync_counter": optional("integer", "SYNC counter"),
            "sdo_command": optional("string", "SDO command specifier"),
            "sdo_index": optional("integer", "object index"),
            "sdo_subindex": optional("integer", "object subindex"),
            "sdo_abort": optional("string", "SDO abort code in words"),
            "statusword": optional("integer", "CiA 402 statusword"),
            "cia402_state": optional("string", "CiA 402 state of the statusword"),
            "controlword": optional("integer", "CiA 402 controlword"),
            "target_torque_permille": optional("integer", "target torque (‰ of rated)"),
            "position": optional("integer", "position actual value (increments)"),
            "velocity": optional("integer", "velocity actual value (increments/s)"),
            "emcy_code": optional("integer", "EMCY error code"),
            "emcy_words": optional("string", "EMCY error code in words"),
            "error_register": optional("string", "error register (1001h) in words"),
            "undecoded": optional("string", "why this bus does not decode the frame"),
        },
        "required": ["id", "function", "text", "data"],
    })
}

fn log_schema() -> serde_json::Value {
    let level = |title: &str, n: u8| json!({ "title": title, "const": n });
    json!({
        "title": "foxglove.Log",
        "type": "object",
        "properties": {
            "timestamp": { "type": "object", "title": "time", "properties": { "sec": { "type": "integer", "minimum": 0 }, "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 } } },
            "level": { "title": "foxglove.LogLevel", "oneOf": [level("UNKNOWN", 0), level("DEBUG", 1), level("INFO", 2), level("WARNING", 3), level("ERROR", 4), level("FATAL", 5)] },
            "message": { "type": "string" },
            "name": { "type": "string" },
            "file": { "type": "string" },
            "line": { "type": "integer", "minimum": 0 },
        },
        "required": ["timestamp", "level", "message", "name", "file", "line"],
    })
}

fn scene_update_schema() -> serde_json::Value {
    let vector = json!({ "type": "object", "properties": { "x": { "type": "number" }, "y": { "type": "number" }, "z": { "type": "number" } } });
    let color = json!({ "type": "object", "properties": { "r": { "type": "number" }, "g": { "type": "number" }, "b": { "type": "number" }, "a": { "type": "number" } } });
    let pose = json!({ "type": "object", "properties": { "position": vector, "orientation": { "type": "object", "properties": { "x": { "type": "number" }, "y": { "type": "number" }, "z": { "type": "number" }, "w": { "type": "number" } } } } });
    let time = json!({ "type": "object", "properties": { "sec": { "type": "integer" }, "nsec": { "type": "integer" } } });
    let line = json!({
        "title": "foxglove.LinePrimitive",
        "type": "object",
        "properties": {
            "type": { "title": "foxglove.LineType", "oneOf": [{ "title": "LINE_STRIP", "const": 0 }, { "title": "LINE_LOOP", "const": 1 }, { "title": "LINE_LIST", "const": 2 }] },
            "pose": pose, "thickness": { "type": "number" }, "scale_invariant": { "type": "boolean" },
            "points": { "type": "array", "items": vector }, "color": color, "colors": { "type": "array", "items": color }, "indices": { "type": "array", "items": { "type": "integer" } },
        },
    });
    let empty = json!({ "type": "array" });
    json!({
        "title": "foxglove.SceneUpdate",
        "type": "object",
        "properties": {
            "deletions": empty,
            "entities": { "type": "array", "items": {
                "title": "foxglove.SceneEntity",
                "type": "object",
                "properties": {
                    "timestamp": time, "frame_id": { "type": "string" }, "id": { "type": "string" }, "lifetime": time, "frame_locked": { "type": "boolean" },
                    "metadata": empty, "arrows": empty, "cubes": empty, "spheres": empty, "cylinders": empty, "lines": { "type": "array", "items": line }, "triangles": empty, "texts": empty, "models": empty,
                },
            } },
        },
    })
}

fn flag_names(flags: u32) -> Vec<&'static str> {
    [(flag::OVERRUN, "overrun"), (flag::FEEDBACK_MISSING, "feedback-missing"), (flag::SAFE_STOP, "safe-stop"), (flag::LOCKSTEP, "lockstep"), (flag::MISSED_PERIOD, "missed-period")]
        .into_iter()
        .filter(|(bit, _)| flags & bit != 0)
        .map(|(_, name)| name)
        .collect()
}

fn legs_of(bits: u32) -> Vec<u8> {
    (0..6u8).filter(|i| bits & (1 << i) != 0).map(|i| i + 1).collect()
}

/// foxglove.SceneUpdate's parts, as much of them as `/platform` uses (typed: a 100 Hz topic).
#[derive(Serialize, Clone, Copy)]
struct Point {
    x: f64,
    y: f64,
    z: f64,
}

fn point(v: &Vector3<f64>) -> Point {
    Point { x: v.x, y: v.y, z: v.z }
}

#[derive(Serialize)]
struct Quaternion {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(Serialize)]
struct Pose {
    position: Point,
    orientation: Quaternion,
}

#[derive(Serialize)]
struct Color {
    r: f64,
    g: f64,
    b: f64,
    a: f64,
}

#[derive(Serialize)]
struct LinePrimitive {
    /// foxglove.LineType: 1 LINE_LOOP, 2 LINE_LIST.
    r#type: u8,
    pose: Pose,
    thickness: f64,
    scale_invariant: bool,
    points: Vec<Point>,
    color: Color,
    colors: [Color; 0],
    indices: [u32; 0],
}

#[derive(Serialize)]
struct SceneEntity {
    timestamp: Time,
    frame_id: &'static str,
    id: &'static str,
    lifetime: Time,
    frame_locked: bool,
    metadata: [u8; 0],
    arrows: [u8; 0],
    cubes: [u8; 0],
    spheres: [u8; 0],
    cylinders: [u8; 0],
    lines: [LinePrimitive; 1],
    triangles: [u8; 0],
    texts: [u8; 0],
    models: [u8; 0],
}

#[derive(Serialize)]
struct SceneUpdate {
    deletions: [u8; 0],
    entities: [SceneEntity; 3],
}

fn line(kind: u8, points: Vec<Point>, thickness: f64, (r, g, b): (f64, f64, f64)) -> LinePrimitive {
    let pose = Pose { position: Point { x: 0.0, y: 0.0, z: 0.0 }, orientation: Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 } };
    LinePrimitive { r#type: kind, pose, thickness, scale_invariant: true, points, color: Color { r, g, b, a: 1.0 }, colors: [], indices: [] }
}

fn entity(at: Time, id: &'static str, line: LinePrimitive) -> SceneEntity {
    SceneEntity { timestamp: at, frame_id: "base", id, lifetime: Time { sec: 0, nsec: 0 }, frame_locked: false, metadata: [], arrows: [], cubes: [], spheres: [], cylinders: [], lines: [line], triangles: [], texts: [], models: [] }
}

impl RunRecorder {
    pub fn create(path: &Path, setup: RecordingSetup) -> Result<RunRecorder, McapError> {
        let mut rec = McapRecording::create(path)?;
        let controller = rec.json_topic("/controller", "hexapod.ControllerCycle", &controller_schema())?;
        let plant = rec.json_topic("/plant", "hexapod.PlantTruth", &plant_schema())?;
        let can = rec.json_topic("/can", "hexapod.CanFrame", &can_schema())?;
        let log = rec.json_topic("/log", "foxglove.Log", &log_schema())?;
        let platform = rec.json_topic("/platform", "foxglove.SceneUpdate", &scene_update_schema())?;
        let fk_guess = setup.rig.home_pose;
        Ok(RunRecorder { rec, setup, controller, plant, can, log, platform, nodes: [NodeSeen::default(); 128], fk_guess, next_platform_cycle: 0, last_log_ns: 0, counts: [0; 5] })
    }

    /// One controller sample at `log_time_ns` (its t_k on the run's clock); `latched_s`: the
    /// instant its feedback was latched, where the writer knows it (the controller's trace).
    pub fn controller(&mut self, log_time_ns: u64, s: &ControllerSample, latched_s: Option<f64>) -> Result<(), McapError> {
        let missed = s.flags & flag::MISSED_PERIOD != 0;
        let us = |ns: u64| ns as f64 / 1e3;
        let latency_us = (self.setup.timed && !missed).then(|| LatencyUs { wakeup: us(s.wakeup_ns), period: us(s.period_ns), compute: us(s.compute_ns), bus_rtt: (s.bus_rtt_ns > 0).then(|| us(s.bus_rtt_ns)), cycle: us(s.cycle_ns) });
        let missing_legs = (s.missing_legs != 0).then(|| legs_of(s.missing_legs));
        fn state(missed: bool, v: &[f64; 6]) -> Option<&[f64; 6]> {
            (!missed).then_some(v)
        }
        let message = ControllerMessage {
            cycle: s.cycle,
            t_s: s.t_s,
            latched_s,
            flags: flag_names(s.flags),
            q: state(missed, &s.q),
            qd: state(missed, &s.qd),
            q_desired: state(missed, &s.q_desired),
            joint_error: state(missed, &s.joint_error),
            sync_error: state(missed, &s.sync_error),
            sliding: state(missed, &s.sliding),
            forces: state(missed, &s.forces),
            pose_error: state(missed, &s.pose_error),
            latency_us,
            missing_legs,
        };
        self.rec.write(self.controller, log_time_ns, &message)?;
        self.counts[0] += 1;
        if !missed && s.cycle >= self.next_platform_cycle {
            self.next_platform_cycle = s.cycle + PLATFORM_EVERY;
            self.platform(log_time_ns, &Vector6::from(s.q))?;
        }
        Ok(())
    }

    /// The platform where the measured strokes put it (forward kinematics, warm-started).
    fn platform(&mut self, log_time_ns: u64, strokes: &Vector6<f64>) -> Result<(), McapError> {
        let Ok(pose) = kinematics::forward_kinematics(&self.setup.rig, strokes, &self.fk_guess) else { return Ok(()) };
        let Ok(geometry) = kinematics::inverse_kinematics(&self.setup.rig, &pose) else { return Ok(()) };
        self.fk_guess = pose;
        let base: Vec<Point> = self.setup.rig.base_joints.iter().map(point).collect();
        let top: Vec<Point> = geometry.platform_joints.iter().map(point).collect();
        let legs: Vec<Point> = self.setup.rig.base_joints.iter().zip(&geometry.platform_joints).flat_map(|(b, a)| [point(b), point(a)]).collect();
        let at = time(log_time_ns);
        let update = SceneUpdate {
            deletions: [],
            entities: [
                entity(at, "base", line(1, base, 4.0, (0.5, 0.5, 0.5))),
                entity(at, "platform", line(1, top, 4.0, (0.2, 0.4, 0.9))),
                entity(at, "legs", line(2, legs, 6.0, (0.95, 0.55, 0.1))),
            ],
        };
        self.rec.write(self.platform, log_time_ns, &update)?;
        self.counts[4] += 1;
        Ok(())
    }

    /// The plant's ground truth at `log_time_ns`.
    pub fn plant(&mut self, log_time_ns: u64, p: &PlantSample) -> Result<(), McapError> {
        let q = kinematics::inverse_kinematics(&self.setup.rig, &Vector6::from(p.pose)).ok().map(|g| g.strokes.into());
        let states = p.statuswords.map(|sw| bridge::cia402::State::from_statusword(sw).map_or("no CiA 402 state", bridge::meaning::cia402_state_name));
        let message = PlantMessage { sync: p.sync, t_s: p.t_s, pose: p.pose, rates: p.rates, q, applied_forces: p.applied_forces, delivered_forces: p.delivered_forces, motor_q: p.motor_strokes.iter().all(|x| x.is_finite()).then_some(p.motor_strokes), cia402_states: states, brakes_engaged: legs_of(p.brakes), faults_total: p.faults_total };
        self.rec.write(self.plant, log_time_ns, &message)?;
        self.counts[1] += 1;
        Ok(())
    }

    /// One frame on the bus at `log_time_ns`, and what it changes that `/log` tells.
    pub fn frame(&mut self, log_time_ns: u64, frame: &Frame) -> Result<(), McapError> {
        let m = FrameMeaning::of(&self.setup.bus, frame);
        self.rec.write(self.can, log_time_ns, &m)?;
        self.counts[2] += 1;
        let node = m.node.unwrap_or(0) as usize & 0x7F;
        match m.function {
            "NMT" => {
                let to = m.node.map_or("all nodes".to_string(), |n| format!("node {n}"));
                self.log(log_time_ns, Level::Info, &format!("NMT {} → {to}", m.nmt_command.unwrap_or("?")))?;
            }
            "boot-up" => {
                self.nodes[node] = NodeSeen { nmt_state: Some("boot-up"), cia402_state: None };
                self.log(log_time_ns, Level::Info, &format!("node {node}: boot-up"))?;
            }
            "heartbeat" | "guard response" if self.nodes[node].nmt_state != m.nmt_state => {
                self.nodes[node].nmt_state = m.nmt_state;
                self.log(log_time_ns, Level::Info, &format!("node {node}: NMT {}", m.nmt_state.unwrap_or("?")))?;
            }
            "TPDO2" if self.nodes[node].cia402_state != m.cia402_state => {
                self.nodes[node].cia402_state = m.cia402_state;
                let level = if m.cia402_state.is_some_and(|s| s.starts_with("Fault")) { Level::Error } else { Level::Info };
                self.log(log_time_ns, level, &format!("node {node}: CiA 402 {}", m.cia402_state.unwrap_or("?")))?;
            }
            "EMCY" => {
                let text = format!("node {node}: EMCY {:#06x} {} (error register: {})", m.emcy_code.unwrap_or(0), m.emcy_words.unwrap_or(""), m.error_register.as_deref().unwrap_or(""));
                self.log(log_time_ns, if m.emcy_code == Some(0) { Level::Info } else { Level::Error }, &text)?;
            }
            "SDO response" if m.sdo_abort.is_some() => {
                let text = format!("node {node}: SDO abort on {:04X}h:{}: {}", m.sdo_index.unwrap_or(0), m.sdo_subindex.unwrap_or(0), m.sdo_abort.unwrap_or(""));
                self.log(log_time_ns, Level::Warning, &text)?;
            }
            "error frame" => self.log(log_time_ns, Level::Warning, &format!("error frame: {}", m.text))?,
            _ => {}
        }
        Ok(())
    }

    /// One `/log` line at `log_time_ns`.
    pub fn log(&mut self, log_time_ns: u64, level: Level, message: &str) -> Result<(), McapError> {
        let entry = LogMessage { timestamp: time(log_time_ns), level: level as u8, message, name: &self.setup.node, file: "", line: 0 };
        self.rec.write(self.log, log_time_ns, &entry)?;
        self.last_log_ns = self.last_log_ns.max(log_time_ns);
        self.counts[3] += 1;
        Ok(())
    }

    /// Ends the recording: `/log` gets the overrun bursts with their attribution (cycle k at
    /// `t0_ns + k·period_ns`) and how the run ended (at `end_ns`); the summary and the latency
    /// report go in as metadata and attachments.
    pub fn finish(mut self, t0_ns: u64, period_ns: u64, end_ns: u64, summary: &serde_json::Value, latency: Option<&LatencyReport>) -> Result<[u64; 5], McapError> {
        if let Some(law) = summary["law"].as_str() {
            let rate = summary["rate_hz"].as_f64().map_or(String::new(), |r| format!(" at {r} Hz"));
            self.log(t0_ns, Level::Info, &format!("cycle 0: the cyclic phase begins, law {law}{rate}"))?;
        }
        let real = &summary["real"];
        let bursts: Vec<OverrunBurst> = serde_json::from_value(real["overrun_bursts"].clone()).unwrap_or_default();
        for b in &bursts {
            self.log(t0_ns + b.first * period_ns, Level::Warning, &format!("overrun, {}", b.words()))?;
        }
        let cycles = summary["cycles"].as_u64().unwrap_or(0);
        match summary["bus_loop"]["stop_reason"].as_str() {
            Some(reason) => {
                let by = real["stop_attribution"].as_str().map(|a| format!(" [{a}]")).unwrap_or_default();
                self.log(end_ns, Level::Error, &format!("ended early in the safe state after {cycles} cycles: {reason}{by}"))?;
            }
            None => self.log(end_ns, Level::Info, &format!("completed {cycles} cycles"))?,
        }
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
        self.rec.metadata("run", run)?;
        self.rec.attach_json("summary.json", end_ns, summary)?;
        if let Some(report) = latency {
            let mut entries = BTreeMap::from([("verdict".to_string(), report.verdict.clone()), ("met".to_string(), report.met.to_string()), ("overruns".to_string(), report.overruns.to_string())]);
            for (name, p) in report.table_us.rows() {
                if let Some(p99) = p.p99 {
                    entries.insert(format!("{name}_p99_us"), format!("{p99:.1}"));
                }
            }
            self.rec.metadata("latency", entries)?;
            self.rec.attach_json("latency.json", end_ns, report)?;
            self.rec.attach_bytes("report.md", end_ns, "text/markdown", report.markdown.as_bytes())?;
        }
        let counts = self.counts;
        self.rec.finish()?;
        Ok(counts)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bridge::canopen::{Message, NmtState, NodeId};
    use bridge::cia402::State;

    fn read(path: &Path) -> Vec<(String, u64, serde_json::Value)> {
        let bytes = std::fs::read(path).unwrap();
        mcap::MessageStream::new(&bytes).unwrap().map(Result::unwrap).map(|m| (m.channel.topic.clone(), m.log_time, serde_json::from_slice(&m.data).unwrap())).collect()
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
        let mut rec = RunRecorder::create(&path, setup(true)).unwrap();
        let home = kinematics::inverse_kinematics(&Rig::paper(), &Rig::paper().home_pose).unwrap().strokes;
        for k in 0..25u64 {
            let mut s = ControllerSample { cycle: k, t_s: k as f64 * 1e-3, q: home.into(), wakeup_ns: 12_000, bus_rtt_ns: 300_000, ..ControllerSample::default() };
            if k == 7 {
                s.flags = flag::OVERRUN | flag::MISSED_PERIOD;
            }
            rec.controller(k * 1_000_000, &s, Some(k as f64 * 1e-3)).unwrap();
        }
        rec.plant(5, &PlantSample { sync: 1, pose: Rig::paper().home_pose.into(), statuswords: [State::OperationEnabled.statusword_bits(); 6], brakes: 0b100, ..PlantSample::default() }).unwrap();
        let counts = rec.finish(0, 1_000_000, 24_000_000, &json!({ "law": "ftsm", "cycles": 25 }), None).unwrap();
        assert_eq!(counts, [25, 1, 0, 2, 3]);
        let messages = read(&path);
        let controller: Vec<_> = messages.iter().filter(|(t, _, _)| t == "/controller").collect();
        assert_eq!(controller[3].2["latency_us"]["wakeup"], 12.0);
        assert_eq!(controller[3].2["latched_s"], 0.003);
        assert_eq!(controller[7].2["flags"], json!(["overrun", "missed-period"]));
        assert!(controller[7].2.get("q").is_none() && controller[7].2.get("latency_us").is_none());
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
        let mut rec = RunRecorder::create(&path, setup(false)).unwrap();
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
            rec.frame(i as u64 * 1000, &bus.encode(m)).unwrap();
        }
        let summary = json!({
            "law": "ftsm", "cycles": 40,
            "bus_loop": { "stop_reason": "node 2: EMCY" },
            "real": { "overrun_bursts": [{ "first": 3, "last": 5, "cause": "host", "probe_held_us": 2100.0 }], "stop_attribution": "ours" },
        });
        rec.finish(1_000_000, 1_000_000, 50_000_000, &summary, None).unwrap();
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
