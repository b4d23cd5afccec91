//! A frame's CANopen meaning as plain fields (a recording's `/can` topic): its function, node,
//! NMT command or state, SDO command and object, CiA 402 state from a statusword, EMCY code and
//! error register in words. Every frame gets one, the ones this bus does not decode too (with
//! why), so a recording holds the bus as it was.

use serde::Serialize;

use crate::canopen::{BusConfig, Message, NmtCommand, NmtState};
use crate::cia402::State;
use crate::frame::Frame;

#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct FrameMeaning {
    pub id: u32,
    pub extended: bool,
    pub remote: bool,
    pub error_frame: bool,
    pub fd: bool,
    /// The payload in hex, as candump writes it.
    pub data: String,
    /// e.g. "SYNC", "TPDO1", "RPDO1", "SDO request", "heartbeat", "EMCY"; "undecoded" for a frame
    /// this bus does not use.
    pub function: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub node: Option<u8>,
    /// The whole meaning in one line (what `hil-bridge dump --decode` prints).
    pub text: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub nmt_command: Option<&'static str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub nmt_state: Option<&'static str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sync_counter: Option<u8>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sdo_command: Option<&'static str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sdo_index: Option<u16>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sdo_subindex: Option<u8>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sdo_abort: Option<&'static str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub statusword: Option<u16>,
    /// The CiA 402 state the statusword reports.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cia402_state: Option<&'static str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub controlword: Option<u16>,
    /// Target torque, per mille of the rated torque (RPDO1).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub target_torque_permille: Option<i16>,
    /// Position and velocity actual values, increments (TPDO1).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub position: Option<i32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub velocity: Option<i32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub emcy_code: Option<u16>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub emcy_words: Option<&'static str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error_register: Option<String>,
    /// Why the frame did not decode on this bus.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub undecoded: Option<String>,
}

pub fn nmt_command_name(c: NmtCommand) -> &'static str {
    match c {
        NmtCommand::Start => "start",
        NmtCommand::Stop => "stop",
        NmtCommand::EnterPreOperational => "enter pre-operational",
        NmtCommand::ResetNode => "reset node",
        NmtCommand::ResetCommunication => "reset communication",
    }
}

pub fn nmt_state_name(s: NmtState) -> &'static str {
    match s {
        NmtState::BootUp => "boot-up",
        NmtState::Stopped => "stopped",
        NmtState::Operational => "operational",
        NmtState::PreOperational => "pre-operational",
    }
}

/// CiA 402's names of the drive states.
pub fn cia402_state_name(s: State) -> &'static str {
    match s {
        State::NotReadyToSwitchOn => "Not ready to switch on",
        State::SwitchOnDisabled => "Switch on disabled",
        State::ReadyToSwitchOn => "Ready to switch on",
        State::SwitchedOn => "Switched on",
        State::OperationEnabled => "Operation enabled",
        State::QuickStopActive => "Quick stop active",
        State::FaultReactionActive => "Fault reaction active",
        State::Fault => "Fault",
    }
}

/// The SDO command specifier's name: a client's request (`ccs`) or a server's response (`scs`).
fn sdo_command_name(first_byte: u8, request: bool) -> &'static str {
    match (first_byte >> 5, request) {
        (4, _) => "abort",
        (0, true) => "download segment",
        (1, true) => "initiate download",
        (2, true) => "initiate upload",
        (3, true) => "upload segment",
        (0, false) => "upload segment",
        (1, false) => "download segment",
        (2, false) => "initiate upload",
        (3, false) => "initiate download",
        _ => "unknown command",
    }
}

impl FrameMeaning {
    pub fn of(bus: &BusConfig, frame: &Frame) -> FrameMeaning {
        let data: String = frame.data().iter().map(|b| format!("{b:02X}")).collect();
        // A CAN FD bus carries the same CANopen messages in FD frames: their payload means what
        // a classic frame's would (an FD frame longer than 8 bytes stays what it is: undecoded).
        let classic = if frame.fd { Frame::build(frame.id, frame.extended, false, frame.data()).unwrap_or(*frame) } else { *frame };
        let mut m = FrameMeaning { id: frame.id, extended: frame.extended, remote: frame.remote, error_frame: frame.error, fd: frame.fd, data, text: bus.describe(&classic), ..FrameMeaning::default() };
        let message = match bus.decode(&classic) {
            Ok(message) => message,
            Err(e) => {
                m.function = if frame.error { "error frame" } else { "undecoded" };
                m.undecoded = Some(e.to_string());
                return m;
            }
        };
        match message {
            Message::Nmt { command, node } => {
                m.function = "NMT";
                m.node = node.map(|n| n.get());
                m.nmt_command = Some(nmt_command_name(command));
            }
            Message::Sync { counter } => {
                m.function = "SYNC";
                m.sync_counter = counter;
            }
            Message::Emcy { node, code, register, .. } => {
                m.function = "EMCY";
                m.node = Some(node.get());
                m.emcy_code = Some(code);
                m.emcy_words = Some(crate::emcy::describe_code(code));
                m.error_register = Some(crate::emcy::describe_register(register));
            }
            Message::Feedback { node, position, velocity } => {
                m.function = "TPDO1";
                m.node = Some(node.get());
                m.position = Some(position);
                m.velocity = Some(velocity);
            }
            Message::Status { node, statusword } => {
                m.function = "TPDO2";
                m.node = Some(node.get());
                m.statusword = Some(statusword);
                m.cia402_state = Some(State::from_statusword(statusword).map_or("no CiA 402 state", cia402_state_name));
            }
            Message::Command { node, controlword, target_torque } => {
                m.function = "RPDO1";
                m.node = Some(node.get());
                m.controlword = Some(controlword);
                m.target_torque_permille = Some(target_torque);
            }
            Message::SdoRequest { node, payload } | Message::SdoResponse { node, payload } => {
                let request = matches!(message, Message::SdoRequest { .. });
                m.function = if request { "SDO request" } else { "SDO response" };
                m.node = Some(node.get());
                let command = sdo_command_name(payload[0], request);
                m.sdo_command = Some(command);
                // Only the initiating frames and an abort name the object; segments carry data.
                if command.starts_with("initiate") || command == "abort" {
                    let (index, subindex) = crate::sdo::mux(&payload);
                    m.sdo_index = Some(index);
                    m.sdo_subindex = Some(subindex);
                }
                if command == "abort" {
                    m.sdo_abort = Some(crate::sdo::AbortCode::describe(u32::from_le_bytes([payload[4], payload[5], payload[6], payload[7]])));
                }
            }
            Message::Heartbeat { node, state } => {
                m.function = if state == NmtState::BootUp { "boot-up" } else { "heartbeat" };
                m.node = Some(node.get());
                m.nmt_state = Some(nmt_state_name(state));
            }
            Message::GuardRequest { node } => {
                m.function = "guard request";
                m.node = Some(node.get());
            }
            Message::GuardResponse { node, state, .. } => {
                m.function = "guard response";
                m.node = Some(node.get());
                m.nmt_state = Some(nmt_state_name(state));
            }
            Message::LssRequest { .. } => m.function = "LSS request",
            Message::LssResponse { .. } => m.function = "LSS response",
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canopen::NodeId;

    fn meaning(m: &Message) -> FrameMeaning {
        let bus = BusConfig::default_six();
        FrameMeaning::of(&bus, &bus.encode(m))
    }

    #[test]
    fn each_function_is_named_with_its_fields() {
        let n2 = NodeId::new(2).unwrap();
        let status = meaning(&Message::Status { node: n2, statusword: State::OperationEnabled.statusword_bits() });
        assert_eq!((status.function, status.node, status.cia402_state), ("TPDO2", Some(2), Some("Operation enabled")));
        let emcy = meaning(&Message::Emcy { node: n2, code: 0x2310, register: 0x03, vendor: [0; 5] });
        assert_eq!((emcy.function, emcy.emcy_code, emcy.emcy_words), ("EMCY", Some(0x2310), Some(crate::emcy::describe_code(0x2310))));
        assert!(emcy.error_register.is_some());
        let nmt = meaning(&Message::Nmt { command: NmtCommand::Start, node: None });
        assert_eq!((nmt.function, nmt.node, nmt.nmt_command), ("NMT", None, Some("start")));
        let hb = meaning(&Message::Heartbeat { node: n2, state: NmtState::Operational });
        assert_eq!((hb.function, hb.nmt_state), ("heartbeat", Some("operational")));
        let boot = meaning(&Message::Heartbeat { node: n2, state: NmtState::BootUp });
        assert_eq!(boot.function, "boot-up");
        let cmd = meaning(&Message::Command { node: n2, controlword: 0x000F, target_torque: -394 });
        assert_eq!((cmd.function, cmd.controlword, cmd.target_torque_permille), ("RPDO1", Some(0x000F), Some(-394)));
        let sync = meaning(&Message::Sync { counter: Some(7) });
        assert_eq!((sync.function, sync.sync_counter, sync.data.as_str()), ("SYNC", Some(7), "07"));
    }

    #[test]
    fn sdo_frames_name_the_command_and_the_object() {
        let n3 = NodeId::new(3).unwrap();
        let upload = meaning(&Message::SdoRequest { node: n3, payload: crate::sdo::upload_request(0x6041, 0) });
        assert_eq!((upload.function, upload.sdo_command, upload.sdo_index, upload.sdo_subindex), ("SDO request", Some("initiate upload"), Some(0x6041), Some(0)));
        let answer = meaning(&Message::SdoResponse { node: n3, payload: crate::sdo::upload_response(0x6041, 0, &[0x37, 0x02]) });
        assert_eq!((answer.function, answer.sdo_command, answer.sdo_index), ("SDO response", Some("initiate upload"), Some(0x6041)));
        let segment = meaning(&Message::SdoResponse { node: n3, payload: crate::sdo::upload_segment_response(false, b"abc", true) });
        assert_eq!((segment.sdo_command, segment.sdo_index), (Some("upload segment"), None));
        let abort = meaning(&Message::SdoResponse { node: n3, payload: crate::sdo::abort(0x1008, 0, 0x0602_0000) });
        assert_eq!((abort.sdo_command, abort.sdo_index, abort.sdo_abort), (Some("abort"), Some(0x1008), Some(crate::sdo::AbortCode::describe(0x0602_0000))));
    }

    /// A CAN FD bus's frames (the modelled fd: profile) mean what their payload means.
    #[test]
    fn an_fd_frame_means_its_payload() {
        let bus = BusConfig::default_six();
        let classic = bus.encode(&Message::Heartbeat { node: NodeId::new(1).unwrap(), state: NmtState::PreOperational });
        let fd = Frame::build(classic.id, false, true, classic.data()).unwrap();
        let m = FrameMeaning::of(&bus, &fd);
        assert_eq!((m.function, m.nmt_state, m.fd), ("heartbeat", Some("pre-operational"), true));
        let long = FrameMeaning::of(&bus, &Frame::build(0x181, false, true, &[0; 12]).unwrap());
        assert_eq!(long.function, "undecoded");
    }

    #[test]
    fn frames_this_bus_does_not_use_say_why() {
        let bus = BusConfig::default_six();
        let stranger = FrameMeaning::of(&bus, &Frame::new(0x189, &[0; 8]).unwrap());
        assert_eq!(stranger.function, "undecoded");
        assert!(stranger.undecoded.as_deref().unwrap().contains("node 9"), "{stranger:?}");
        let error = FrameMeaning::of(&bus, &Frame::error_frame(0x4, &[0; 8]));
        assert_eq!((error.function, error.error_frame), ("error frame", true));
    }
}
