//! What a step found, as its record says it and as the boot judges it: pure functions of the
//! values read, so that the boot and `controller check` say the same.

use bridge::bus_file::ExpectedIdentity;
use bridge::canopen::{object, NodeId};
use bridge::sdo::AbortCode;
use bridge::sdo_client::SdoError;
use bridge::sdo_exchange::{number, text};

use super::error::{StartUpError, StepFailure};
use super::plan::Request;
use super::report::{DriveIdentity, StepRecord};

/// The identification's own machine: 0x1000 (must name CiA 402), 0x1018:0, its entries, 0x1008.
#[derive(Debug)]
pub struct Identify {
    entries: u8,
    asked: Request,
}

impl Identify {
    pub fn start() -> (Identify, Request) {
        let first = Request::Upload { index: object::DEVICE_TYPE, subindex: 0 };
        (Identify { entries: 0, asked: first.clone() }, first)
    }

    /// The drive answered what was asked: the next request, or None when identified.
    pub fn on_answer(&mut self, id: &mut DriveIdentity, node: NodeId, answer: Result<Vec<u8>, SdoError>) -> Result<Option<Request>, StepFailure> {
        let Request::Upload { index, subindex } = self.asked else { return Ok(None) };
        if index == object::DEVICE_NAME {
            id.name = match answer {
                Ok(data) => Some(text(&data)),
                Err(e) if e.is_abort(AbortCode::NoObject) => None,
                Err(e) => return Err(StepFailure::Sdo(e)),
            };
            return Ok(None);
        }
        let value = answer.and_then(|data| number(node, index, subindex, &data)).map_err(StepFailure::Sdo)?;
        match (index, subindex) {
            (object::DEVICE_TYPE, _) if value & 0xFFFF != 402 => return Err(StepFailure::Refused(StartUpError::NotCia402 { node: node.get(), device_type: value })),
            (object::DEVICE_TYPE, _) => id.device_type = value,
            (_, 0) => self.entries = value.min(4) as u8,
            (_, sub) => set_identity_entry(id, sub, value),
        }
        let next_sub = if index == object::DEVICE_TYPE { 0 } else { subindex + 1 };
        self.asked = match index == object::DEVICE_TYPE || subindex < self.entries {
            true => Request::Upload { index: object::IDENTITY, subindex: next_sub },
            false => Request::Upload { index: object::DEVICE_NAME, subindex: 0 },
        };
        Ok(Some(self.asked.clone()))
    }
}

/// 0x1018:`sub` read as `value`.
fn set_identity_entry(id: &mut DriveIdentity, sub: u8, value: u32) {
    match sub {
        1 => id.vendor_id = value,
        2 => id.product_code = value,
        3 => id.revision = value,
        4 => id.serial = value,
        _ => {}
    }
}

/// 0x1018:1–3 against what the bus file names: the record, the differences (field, drive's,
/// file's), and the refusal of the first that differs.
pub fn check_identity(id: &DriveIdentity, expected: &ExpectedIdentity, node: NodeId) -> (StepRecord, Vec<(&'static str, u32, u32)>, Option<StartUpError>) {
    let differs: Vec<(u8, &'static str, u32, u32)> = [(1, "vendor_id", id.vendor_id, expected.vendor_id), (2, "product_code", id.product_code, expected.product_code), (3, "revision", id.revision, expected.revision)]
        .into_iter()
        .filter_map(|(sub, what, found, wanted)| wanted.filter(|w| *w != found).map(|w| (sub, what, found, w)))
        .collect();
    let found = match differs.is_empty() {
        true => "identity: as the bus file expects".to_string(),
        false => format!("identity: {}", differs.iter().map(|(_, what, found, wanted)| format!("{what} is {found:#x}, the bus file expects {wanted:#x}")).collect::<Vec<_>>().join("; ")),
    };
    let refusal = differs.first().map(|&(sub, what, found, expected)| StartUpError::Identity { node: node.get(), sub, what, found, expected });
    (StepRecord::found(found), differs.into_iter().map(|(_, what, found, wanted)| (what, found, wanted)).collect(), refusal)
}

/// CiA 402 0x6502 bit 9: cyclic synchronous torque.
const SUPPORTS_CYCLIC_SYNC_TORQUE: u32 = 1 << 9;

pub fn supported_modes(modes: Option<u32>) -> String {
    match modes {
        Some(m) if m & SUPPORTS_CYCLIC_SYNC_TORQUE != 0 => format!("supported modes 0x6502 {m:#010x}: cyclic synchronous torque supported"),
        Some(m) => format!("supported modes 0x6502 {m:#010x}: NO cyclic synchronous torque (bit 9)"),
        None => "supported modes 0x6502 absent".to_string(),
    }
}

/// 0x605A and what a quick stop then does (CiA 402).
pub fn quick_stop_option(option: Option<i16>) -> String {
    let meaning = match option {
        Some(q @ 0..=4) => format!("{q}: a quick stop ends in Switch on disabled by itself"),
        Some(q @ 5..=8) => format!("{q}: a quick stop stays in Quick stop active until disabled"),
        Some(q) => format!("{q}: a vendor's code"),
        None => "absent".to_string(),
    };
    format!("quick stop option 0x605A {meaning}")
}

/// A value the boot writes, as a number (little-endian, up to 4 bytes).
pub fn value_of(value: &[u8]) -> u32 {
    let mut b = [0u8; 4];
    let n = value.len().min(4);
    b[..n].copy_from_slice(&value[..n]);
    u32::from_le_bytes(b)
}
