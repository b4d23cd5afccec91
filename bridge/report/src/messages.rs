//! The project's own messages on a run's channels (`/controller`, `/plant`, `/can`), protobuf
//! through the Foxglove SDK's derive; `/log` and `/platform` use the SDK's well-known schemas.
//! Their schemas are in the package `hexapod` (the derive names each type's package after the
//! type: `schema_in_package` renames it, so the tools show `hexapod.ControllerCycle`).
//!
//! Empty arrays stand for "not there" (protobuf cannot tell an absent repeated field from an
//! empty one): a period a stall took has no state, a pose the kinematics could not place no
//! strokes.

use foxglove::prost_types::FileDescriptorSet;
use foxglove::{Encode, Schema};
use prost::Message;

/// `/controller`: what the law saw and did in one cycle.
#[derive(foxglove::Encode, Debug, Clone, Default)]
pub struct ControllerCycle {
    /// Cycle k (t_k = t0 + k·T).
    pub cycle: u64,
    /// t_k (s from cycle 0).
    pub t_s: f64,
    /// When the feedback was latched (s from cycle 0; the controller trace's column t_s).
    pub latched_s: Option<f64>,
    /// overrun, feedback-missing, safe-stop, lockstep, missed-period.
    pub flags: Vec<&'static str>,
    /// Leg strokes measured (m).
    pub q: Vec<f64>,
    /// Leg rates measured (m/s).
    pub qd: Vec<f64>,
    /// Leg strokes of the reference (m).
    pub q_desired: Vec<f64>,
    /// q − q_desired (m).
    pub joint_error: Vec<f64>,
    /// Synchronisation error ε (m).
    pub sync_error: Vec<f64>,
    /// Sliding variable s.
    pub sliding: Vec<f64>,
    /// Leg forces commanded (N).
    pub forces: Vec<f64>,
    /// Platform pose error: x, y, z (m), α, β, γ (rad).
    pub pose_error: Vec<f64>,
    /// This cycle's latencies (µs; real time only): woke after t_k, since the last cycle's
    /// start, the law's computation, SYNC sent → sixth feedback in, t_k → forces sent.
    pub wakeup_us: Option<f64>,
    pub period_us: Option<f64>,
    pub compute_us: Option<f64>,
    pub bus_rtt_us: Option<f64>,
    pub cycle_us: Option<f64>,
    /// Legs (1–6) whose feedback was missing.
    pub missing_legs: Vec<u32>,
}

/// `/plant`: the plant's ground truth.
#[derive(foxglove::Encode, Debug, Clone, Default)]
pub struct PlantTruth {
    /// SYNCs the drives had received (cycle k + 1).
    pub sync: u64,
    /// The plant's time (s).
    pub t_s: f64,
    /// Platform pose: x, y, z (m), α, β, γ (rad), and its rates.
    pub pose: [f64; 6],
    pub rates: [f64; 6],
    /// True leg strokes q = l − L0 (m), from the pose by inverse kinematics.
    pub q: Vec<f64>,
    /// Leg forces commanded and acting, as the drive holds them (N).
    pub applied_forces: [f64; 6],
    /// The force each drive's actuator delivered into its screw, mean over the period before t_s
    /// (N); the applied force without actuators.
    pub delivered_forces: [f64; 6],
    /// Motor-side strokes (m) where the encoders count; empty without actuators.
    pub motor_q: Vec<f64>,
    /// Each drive's CiA 402 state.
    pub cia402_states: [&'static str; 6],
    /// Legs (1–6) held by their brake.
    pub brakes_engaged: Vec<u32>,
    pub faults_total: u32,
}

/// `/can`: the frames of one stretch of the bus (from a SYNC to the next, at most
/// `recording::CAN_BATCH_NS`), in order, a frame per index of the parallel arrays. Batched
/// because an MCAP file indexes every message (16 bytes each, uncompressed): a message per frame
/// made /can half a 6 s run's file. What each frame means in CANopen is its function and node
/// here, its state changes and events on `/log`, and all of it in `hil-bridge dump --decode` and
/// Wireshark's dissector (`--bus-pcap`).
#[derive(foxglove::Encode, Debug, Clone, Default)]
pub struct CanFrames {
    /// Each frame's instant after this message's log time (ns).
    pub offset_ns: Vec<u64>,
    /// CAN identifier (COB-ID).
    pub id: Vec<u32>,
    /// Bit 0: 29-bit identifier, 1: remote frame, 2: error frame, 3: CAN FD frame.
    pub flags: Vec<u32>,
    pub data: Vec<foxglove::bytes::Bytes>,
    /// CANopen function: NMT, SYNC, EMCY, TPDO1, TPDO2, RPDO1, SDO request, SDO response,
    /// heartbeat, boot-up, guard request, guard response, LSS request, LSS response, error
    /// frame, undecoded.
    pub function: Vec<&'static str>,
    /// CANopen node id; 0 where the frame has none (SYNC, NMT to all).
    pub node: Vec<u32>,
}

impl CanFrames {
    pub fn len(&self) -> usize {
        self.id.len()
    }

    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    pub fn clear(&mut self) {
        self.offset_ns.clear();
        self.id.clear();
        self.flags.clear();
        self.data.clear();
        self.function.clear();
        self.node.clear();
    }
}

/// The package of the project's schemas.
pub const PACKAGE: &str = "hexapod";

/// `T`'s derived schema with its message in `package` (the derive puts each type in a package of
/// its own lowercased name). Only for flat messages: fields of other derived types would keep
/// their own packages' references.
pub fn schema_in_package<T: Encode>(package: &str) -> Option<Schema> {
    let derived = T::get_schema()?;
    let mut set = FileDescriptorSet::decode(derived.data.as_ref()).ok()?;
    let short = derived.name.rsplit('.').next()?.to_string();
    for file in &mut set.file {
        if file.message_type.iter().any(|m| m.name.as_deref() == Some(short.as_str())) {
            file.package = Some(package.to_string());
            file.name = Some(format!("{package}/{short}.proto"));
        }
    }
    let mut data = Vec::with_capacity(set.encoded_len());
    set.encode(&mut data).ok()?;
    Some(Schema::new(format!("{package}.{short}"), derived.encoding, data))
}

/// Encodes `message` into `buffer` (cleared first): what a raw channel logs.
pub fn encode_into<T: Encode>(message: &T, buffer: &mut Vec<u8>) {
    buffer.clear();
    if let Some(n) = message.encoded_len() {
        buffer.reserve(n);
    }
    // Encoding into a growable buffer cannot run out of room.
    let _ = message.encode(buffer);
}
