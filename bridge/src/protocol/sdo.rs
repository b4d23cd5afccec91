//! SDO expedited transfers (CiA 301 §7.2.4): the client the controller uses at start-up, the
//! server the emulated drives run, and the object dictionary behind the server.

use std::time::{Duration, Instant};

use crate::canopen::{object, BusConfig, Message, NodeId, PdoMapping, SDO_TX_BASE};
use crate::transport::{Transport, TransportError};

/// Standard SDO abort codes used here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AbortCode {
    Timeout = 0x0504_0000,
    InvalidCommand = 0x0504_0001,
    UnsupportedAccess = 0x0601_0000,
    WriteOnly = 0x0601_0001,
    ReadOnly = 0x0601_0002,
    NoObject = 0x0602_0000,
    LengthMismatch = 0x0607_0010,
    NoSubindex = 0x0609_0011,
    ValueRange = 0x0609_0030,
    DeviceState = 0x0800_0022,
    General = 0x0800_0000,
}

impl AbortCode {
    pub fn from_u32(v: u32) -> Option<AbortCode> {
        use AbortCode::*;
        [Timeout, InvalidCommand, UnsupportedAccess, WriteOnly, ReadOnly, NoObject, LengthMismatch, NoSubindex, ValueRange, DeviceState, General]
            .into_iter()
            .find(|c| *c as u32 == v)
    }
    pub fn describe(v: u32) -> &'static str {
        match AbortCode::from_u32(v) {
            Some(AbortCode::Timeout) => "SDO protocol timed out",
            Some(AbortCode::InvalidCommand) => "command specifier not valid",
            Some(AbortCode::UnsupportedAccess) => "unsupported access to an object",
            Some(AbortCode::WriteOnly) => "attempt to read a write-only object",
            Some(AbortCode::ReadOnly) => "attempt to write a read-only object",
            Some(AbortCode::NoObject) => "object does not exist in the object dictionary",
            Some(AbortCode::LengthMismatch) => "data type does not match, length of service parameter does not match",
            Some(AbortCode::NoSubindex) => "sub-index does not exist",
            Some(AbortCode::ValueRange) => "invalid value for parameter",
            Some(AbortCode::DeviceState) => "data cannot be transferred because of the present device state",
            Some(AbortCode::General) => "general error",
            None => "unknown abort code",
        }
    }
}

/// A client request as the server sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SdoRequest {
    Upload { index: u16, subindex: u8 },
    Download { index: u16, subindex: u8, data: [u8; 4], len: usize },
}

/// A server response as the client sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SdoResponse {
    Uploaded { index: u16, subindex: u8, data: [u8; 4], len: usize },
    Downloaded { index: u16, subindex: u8 },
    Aborted { index: u16, subindex: u8, code: u32 },
}

fn mux(p: &[u8; 8]) -> (u16, u8) {
    (u16::from_le_bytes([p[1], p[2]]), p[3])
}

fn frame(cs: u8, index: u16, subindex: u8, data: &[u8]) -> [u8; 8] {
    let i = index.to_le_bytes();
    let mut p = [cs, i[0], i[1], subindex, 0, 0, 0, 0];
    p[4..4 + data.len()].copy_from_slice(data);
    p
}

pub fn upload_request(index: u16, subindex: u8) -> [u8; 8] {
    frame(0x40, index, subindex, &[])
}

/// Expedited download of 1 to 4 bytes (size indicated).
pub fn download_request(index: u16, subindex: u8, data: &[u8]) -> [u8; 8] {
    let n = data.len().clamp(1, 4);
    frame(0x23 | (((4 - n) as u8) << 2), index, subindex, &data[..n])
}

pub fn upload_response(index: u16, subindex: u8, data: &[u8]) -> [u8; 8] {
    let n = data.len().clamp(1, 4);
    frame(0x43 | (((4 - n) as u8) << 2), index, subindex, &data[..n])
}

pub fn download_response(index: u16, subindex: u8) -> [u8; 8] {
    frame(0x60, index, subindex, &[])
}

pub fn abort(index: u16, subindex: u8, code: u32) -> [u8; 8] {
    frame(0x80, index, subindex, &code.to_le_bytes())
}

/// Parses a client request; segmented and block transfers are answered with an abort.
pub fn parse_request(p: &[u8; 8]) -> Result<SdoRequest, AbortCode> {
    let (index, subindex) = mux(p);
    match p[0] >> 5 {
        2 => Ok(SdoRequest::Upload { index, subindex }),
        1 => {
            let expedited = p[0] & 0x02 != 0;
            if !expedited {
                return Err(AbortCode::UnsupportedAccess);
            }
            let len = if p[0] & 0x01 != 0 { 4 - ((p[0] >> 2) & 0x03) as usize } else { 4 };
            Ok(SdoRequest::Download { index, subindex, data: [p[4], p[5], p[6], p[7]], len })
        }
        _ => Err(AbortCode::InvalidCommand),
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SdoError {
    #[error("node {node}: SDO {what} of {index:#06x}:{subindex}: no answer within {timeout_ms} ms")]
    Timeout { node: u8, what: &'static str, index: u16, subindex: u8, timeout_ms: u64 },
    #[error("node {node}: SDO {what} of {index:#06x}:{subindex} aborted: {code:#010x} ({})", AbortCode::describe(*.code))]
    Aborted { node: u8, what: &'static str, index: u16, subindex: u8, code: u32 },
    #[error("node {node}: SDO response of {index:#06x}:{subindex} is malformed (command byte {command:#04x})")]
    Malformed { node: u8, index: u16, subindex: u8, command: u8 },
    #[error(transparent)]
    Transport(#[from] TransportError),
}

pub fn parse_response(node: u8, p: &[u8; 8]) -> Result<SdoResponse, SdoError> {
    let (index, subindex) = mux(p);
    match p[0] >> 5 {
        2 if p[0] & 0x02 != 0 => {
            let len = if p[0] & 0x01 != 0 { 4 - ((p[0] >> 2) & 0x03) as usize } else { 4 };
            Ok(SdoResponse::Uploaded { index, subindex, data: [p[4], p[5], p[6], p[7]], len })
        }
        3 => Ok(SdoResponse::Downloaded { index, subindex }),
        4 => Ok(SdoResponse::Aborted { index, subindex, code: u32::from_le_bytes([p[4], p[5], p[6], p[7]]) }),
        _ => Err(SdoError::Malformed { node, index, subindex, command: p[0] }),
    }
}

/// Access rights of an object-dictionary entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    ReadOnly,
    ReadWrite,
    Const,
}

/// CANopen basic data types used by the dictionary (EDS DataType codes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataType {
    I8 = 0x0002,
    I16 = 0x0003,
    I32 = 0x0004,
    U8 = 0x0005,
    U16 = 0x0006,
    U32 = 0x0007,
}

impl DataType {
    pub fn len(self) -> usize {
        match self {
            DataType::I8 | DataType::U8 => 1,
            DataType::I16 | DataType::U16 => 2,
            DataType::I32 | DataType::U32 => 4,
        }
    }
    fn in_range(self, v: u32) -> bool {
        match self {
            DataType::U8 | DataType::I8 => v <= 0xFF,
            DataType::U16 | DataType::I16 => v <= 0xFFFF,
            _ => true,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Entry {
    pub index: u16,
    pub subindex: u8,
    pub name: &'static str,
    pub data_type: DataType,
    pub access: Access,
    /// The value's little-endian bits (sign-extension is the reader's business).
    pub value: u32,
    /// Inclusive range a written value must lie in (as the raw unsigned bits), if any.
    pub allowed: Option<(u32, u32)>,
}

/// A drive's object dictionary: a flat table of entries, sorted by (index, subindex).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ObjectDictionary {
    pub entries: Vec<Entry>,
}

/// Identity object 0x1018 of the emulated drive.
pub const VENDOR_ID: u32 = 0x0000_0E55;
pub const PRODUCT_CODE: u32 = 0x0000_6402;
pub const REVISION: u32 = 0x0001_0000;
/// Device type 0x1000: CiA 402 drive (profile 402 = 0x0192), servo drive (bit 17).
pub const DEVICE_TYPE_CIA402_SERVO: u32 = 0x0002_0192;

impl ObjectDictionary {
    /// The dictionary of one emulated drive: identity, heartbeat, PDO parameters and mappings from
    /// `mapping`, the CiA 402 objects. `rated_force_n` goes into 0x6076 (N: linear actuator),
    /// `max_force_per_mille` into 0x6072.
    pub fn for_drive(node: NodeId, mapping: &PdoMapping, rated_force_n: u32, max_force_per_mille: u16, heartbeat_ms: u16) -> ObjectDictionary {
        use object::*;
        let n = node.get() as u32;
        let mut e = Vec::new();
        let mut add = |index, subindex, name, data_type, access, value, allowed| {
            e.push(Entry { index, subindex, name, data_type, access, value, allowed });
        };
        add(DEVICE_TYPE, 0, "Device type", DataType::U32, Access::Const, DEVICE_TYPE_CIA402_SERVO, None);
        add(ERROR_REGISTER, 0, "Error register", DataType::U8, Access::ReadOnly, 0, None);
        add(HEARTBEAT_CONSUMER_TIME, 0, "Consumer heartbeat time: number of entries", DataType::U8, Access::Const, 1, None);
        add(HEARTBEAT_CONSUMER_TIME, 1, "Consumer heartbeat time 1", DataType::U32, Access::ReadWrite, 0, None);
        add(COMMUNICATION_CYCLE_PERIOD, 0, "Communication cycle period", DataType::U32, Access::ReadWrite, 1000, Some((100, 1_000_000)));
        add(HEARTBEAT_PRODUCER_TIME, 0, "Producer heartbeat time", DataType::U16, Access::ReadWrite, heartbeat_ms as u32, None);
        add(IDENTITY, 0, "Identity object: number of entries", DataType::U8, Access::Const, 4, None);
        add(IDENTITY, 1, "Vendor-ID", DataType::U32, Access::ReadOnly, VENDOR_ID, None);
        add(IDENTITY, 2, "Product code", DataType::U32, Access::ReadOnly, PRODUCT_CODE, None);
        add(IDENTITY, 3, "Revision number", DataType::U32, Access::ReadOnly, REVISION, None);
        add(IDENTITY, 4, "Serial number", DataType::U32, Access::ReadOnly, n, None);
        let pdos: [(u16, u16, u32, u32, &[crate::canopen::MappedObject], &str); 3] = [
            (RPDO1_COMMUNICATION, RPDO1_MAPPING, crate::canopen::RPDO1_BASE as u32 + n, 1, &mapping.rpdo1, "RPDO1"),
            (TPDO1_COMMUNICATION, TPDO1_MAPPING, crate::canopen::TPDO1_BASE as u32 + n, 1, &mapping.tpdo1, "TPDO1"),
            (TPDO2_COMMUNICATION, TPDO2_MAPPING, crate::canopen::TPDO2_BASE as u32 + n, 255, &mapping.tpdo2, "TPDO2"),
        ];
        for (comm, map, cob, transmission, objects, _) in pdos {
            add(comm, 0, "Communication parameter: highest sub-index", DataType::U8, Access::Const, 2, None);
            add(comm, 1, "COB-ID", DataType::U32, Access::ReadOnly, cob, None);
            // 1: synchronous, every SYNC (TPDO1) / applied at once (RPDO1); 255: on change.
            add(comm, 2, "Transmission type", DataType::U8, Access::ReadOnly, transmission, None);
            add(map, 0, "Number of mapped objects", DataType::U8, Access::ReadOnly, objects.len() as u32, None);
            for (k, o) in objects.iter().enumerate() {
                add(map, k as u8 + 1, "Mapped object", DataType::U32, Access::ReadOnly, o.entry(), None);
            }
        }
        add(CONTROLWORD, 0, "Controlword", DataType::U16, Access::ReadWrite, 0, None);
        add(STATUSWORD, 0, "Statusword", DataType::U16, Access::ReadOnly, 0, None);
        add(MODES_OF_OPERATION, 0, "Modes of operation", DataType::I8, Access::ReadWrite, 0, Some((10, 10)));
        add(MODES_OF_OPERATION_DISPLAY, 0, "Modes of operation display", DataType::I8, Access::ReadOnly, 0, None);
        add(POSITION_ACTUAL_VALUE, 0, "Position actual value", DataType::I32, Access::ReadOnly, 0, None);
        add(VELOCITY_ACTUAL_VALUE, 0, "Velocity actual value", DataType::I32, Access::ReadOnly, 0, None);
        add(TARGET_TORQUE, 0, "Target torque", DataType::I16, Access::ReadWrite, 0, None);
        // Both rw, as CiA 402 has them: a controller may set the drive's limits.
        add(MAX_TORQUE, 0, "Max torque", DataType::U16, Access::ReadWrite, max_force_per_mille as u32, None);
        add(MOTOR_RATED_TORQUE, 0, "Motor rated torque", DataType::U32, Access::ReadWrite, rated_force_n, None);
        e.sort_by_key(|x| (x.index, x.subindex));
        ObjectDictionary { entries: e }
    }

    fn find(&self, index: u16, subindex: u8) -> Result<usize, AbortCode> {
        match self.entries.binary_search_by_key(&(index, subindex), |x| (x.index, x.subindex)) {
            Ok(i) => Ok(i),
            Err(_) if self.entries.iter().any(|x| x.index == index) => Err(AbortCode::NoSubindex),
            Err(_) => Err(AbortCode::NoObject),
        }
    }

    pub fn get(&self, index: u16, subindex: u8) -> Option<u32> {
        self.find(index, subindex).ok().map(|i| self.entries[i].value)
    }

    /// Sets a value from the device side (no access check), e.g. the statusword.
    pub fn set(&mut self, index: u16, subindex: u8, value: u32) {
        if let Ok(i) = self.find(index, subindex) {
            self.entries[i].value = value;
        }
    }

    pub fn read(&self, index: u16, subindex: u8) -> Result<([u8; 4], usize), AbortCode> {
        let e = &self.entries[self.find(index, subindex)?];
        Ok((e.value.to_le_bytes(), e.data_type.len()))
    }

    pub fn write(&mut self, index: u16, subindex: u8, data: &[u8]) -> Result<(), AbortCode> {
        let i = self.find(index, subindex)?;
        let e = &mut self.entries[i];
        if e.access != Access::ReadWrite {
            return Err(AbortCode::ReadOnly);
        }
        if data.len() != e.data_type.len() {
            return Err(AbortCode::LengthMismatch);
        }
        let mut b = [0u8; 4];
        b[..data.len()].copy_from_slice(data);
        let v = u32::from_le_bytes(b);
        if !e.data_type.in_range(v) || e.allowed.is_some_and(|(lo, hi)| v < lo || v > hi) {
            return Err(AbortCode::ValueRange);
        }
        e.value = v;
        Ok(())
    }

    /// The server: one request payload in, one response payload out. Never panics.
    pub fn serve(&mut self, request: &[u8; 8]) -> [u8; 8] {
        let (index, subindex) = mux(request);
        match parse_request(request) {
            Err(code) => abort(index, subindex, code as u32),
            Ok(SdoRequest::Upload { index, subindex }) => match self.read(index, subindex) {
                Ok((data, len)) => upload_response(index, subindex, &data[..len]),
                Err(code) => abort(index, subindex, code as u32),
            },
            Ok(SdoRequest::Download { index, subindex, data, len }) => match self.write(index, subindex, &data[..len]) {
                Ok(()) => download_response(index, subindex),
                Err(code) => abort(index, subindex, code as u32),
            },
        }
    }
}

/// The client side: expedited upload and download over a transport, with a deadline.
/// Frames that are not the awaited answer are counted in `ignored` (start-up only: no cyclic
/// traffic runs while the controller configures the drives).
pub struct SdoClient<'a> {
    pub bus: &'a BusConfig,
    pub timeout: Duration,
    pub ignored: u64,
}

impl<'a> SdoClient<'a> {
    pub fn new(bus: &'a BusConfig, timeout: Duration) -> SdoClient<'a> {
        SdoClient { bus, timeout, ignored: 0 }
    }

    fn transfer(&mut self, t: &mut dyn Transport, node: NodeId, what: &'static str, request: [u8; 8]) -> Result<SdoResponse, SdoError> {
        let (index, subindex) = mux(&request);
        t.send(&self.bus.encode(&Message::SdoRequest { node, payload: request }))?;
        let deadline = Instant::now() + self.timeout;
        loop {
            let now = Instant::now();
            if now >= deadline {
                return Err(SdoError::Timeout { node: node.get(), what, index, subindex, timeout_ms: self.timeout.as_millis() as u64 });
            }
            let Some(rx) = t.recv(deadline - now)? else { continue };
            if rx.frame.id != (SDO_TX_BASE + node.get() as u16) as u32 {
                self.ignored += 1;
                continue;
            }
            let Ok(Message::SdoResponse { payload, .. }) = self.bus.decode(&rx.frame) else {
                self.ignored += 1;
                continue;
            };
            let response = parse_response(node.get(), &payload)?;
            let (ri, rs) = match response {
                SdoResponse::Uploaded { index, subindex, .. } | SdoResponse::Downloaded { index, subindex } | SdoResponse::Aborted { index, subindex, .. } => (index, subindex),
            };
            if (ri, rs) != (index, subindex) {
                self.ignored += 1;
                continue;
            }
            if let SdoResponse::Aborted { code, .. } = response {
                return Err(SdoError::Aborted { node: node.get(), what, index, subindex, code });
            }
            return Ok(response);
        }
    }

    /// Reads an object of up to 4 bytes, zero-extended.
    pub fn upload(&mut self, t: &mut dyn Transport, node: NodeId, index: u16, subindex: u8) -> Result<u32, SdoError> {
        match self.transfer(t, node, "upload", upload_request(index, subindex))? {
            SdoResponse::Uploaded { data, len, .. } => {
                let mut b = [0u8; 4];
                b[..len].copy_from_slice(&data[..len]);
                Ok(u32::from_le_bytes(b))
            }
            // A download acknowledgement to an upload request.
            _ => Err(SdoError::Malformed { node: node.get(), index, subindex, command: 0x60 }),
        }
    }

    pub fn download(&mut self, t: &mut dyn Transport, node: NodeId, index: u16, subindex: u8, data: &[u8]) -> Result<(), SdoError> {
        match self.transfer(t, node, "download", download_request(index, subindex, data))? {
            SdoResponse::Downloaded { .. } => Ok(()),
            _ => Err(SdoError::Malformed { node: node.get(), index, subindex, command: 0x43 }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn od() -> ObjectDictionary {
        ObjectDictionary::for_drive(NodeId::new(2).unwrap(), &PdoMapping::default(), 10_000, 10_000, 100)
    }

    #[test]
    fn expedited_upload_and_download_through_the_server() {
        let mut d = od();
        let r = d.serve(&upload_request(0x1018, 1));
        assert_eq!(parse_response(2, &r).unwrap(), SdoResponse::Uploaded { index: 0x1018, subindex: 1, data: VENDOR_ID.to_le_bytes(), len: 4 });
        // A 1-byte object answers with the size bits set for one byte (0x4F).
        let r = d.serve(&upload_request(0x1A00, 0));
        assert_eq!(r[0], 0x4F);
        assert_eq!(r[4], 2);
        assert_eq!(parse_response(2, &d.serve(&upload_request(0x1A00, 1))).unwrap(), SdoResponse::Uploaded { index: 0x1A00, subindex: 1, data: 0x6064_0020u32.to_le_bytes(), len: 4 });
        let r = d.serve(&download_request(0x6060, 0, &[10]));
        assert_eq!(parse_response(2, &r).unwrap(), SdoResponse::Downloaded { index: 0x6060, subindex: 0 });
        assert_eq!(d.get(0x6060, 0), Some(10));
        d.serve(&download_request(0x1017, 0, &250u16.to_le_bytes()));
        assert_eq!(d.get(0x1017, 0), Some(250));
    }

    #[test]
    fn bad_requests_abort_with_the_standard_codes() {
        let mut d = od();
        let code = |r: [u8; 8]| match parse_response(2, &r).unwrap() {
            SdoResponse::Aborted { code, .. } => code,
            other => panic!("{other:?}"),
        };
        assert_eq!(code(d.serve(&upload_request(0x2345, 0))), 0x0602_0000);
        assert_eq!(code(d.serve(&upload_request(0x1018, 9))), 0x0609_0011);
        assert_eq!(code(d.serve(&download_request(0x6041, 0, &[0, 0]))), 0x0601_0002);
        assert_eq!(code(d.serve(&download_request(0x6060, 0, &[10, 0]))), 0x0607_0010);
        assert_eq!(code(d.serve(&download_request(0x6060, 0, &[4]))), 0x0609_0030);
        assert_eq!(code(d.serve(&[0xE0, 0, 0x10, 0, 0, 0, 0, 0])), 0x0504_0001);
        // Segmented download (not expedited) is not supported.
        assert_eq!(code(d.serve(&[0x21, 0x40, 0x60, 0, 8, 0, 0, 0])), 0x0601_0000);
        assert!(AbortCode::describe(0x0602_0000).contains("does not exist"));
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig { cases: crate::fuzz_cases(20_000), ..Default::default() })]
        #[test]
        fn server_answers_any_request_without_panicking(p: [u8; 8]) {
            let mut d = od();
            let r = d.serve(&p);
            // Always a valid response: upload, download acknowledgement or abort.
            proptest::prop_assert!(parse_response(2, &r).is_ok());
        }
    }

    #[test]
    fn client_talks_to_a_server_over_a_bus_and_times_out_on_a_silent_node() {
        use crate::transport::memory_bus;
        let bus = BusConfig::default_six();
        let mut ends = memory_bus(2);
        let mut server_end = ends.pop().unwrap();
        let mut client_end = ends.pop().unwrap();
        let server_bus = bus.clone();
        let server = std::thread::spawn(move || {
            let mut d = od();
            // Serve requests for node 2 until two have been answered.
            let mut served = 0;
            while served < 2 {
                if let Some(rx) = server_end.recv(Duration::from_secs(5)).unwrap() {
                    if let Ok(Message::SdoRequest { node, payload }) = server_bus.decode(&rx.frame) {
                        if node.get() == 2 {
                            server_end.send(&server_bus.encode(&Message::SdoResponse { node, payload: d.serve(&payload) })).unwrap();
                            served += 1;
                        }
                    }
                }
            }
        });
        let mut client = SdoClient::new(&bus, Duration::from_millis(500));
        let n2 = NodeId::new(2).unwrap();
        assert_eq!(client.upload(&mut client_end, n2, 0x6076, 0).unwrap(), 10_000);
        let e = client.download(&mut client_end, n2, 0x6041, 0, &[0, 0]).unwrap_err().to_string();
        assert!(e.contains("node 2") && e.contains("0x06010002") && e.contains("read-only"), "{e}");
        server.join().unwrap();
        let e = client.upload(&mut client_end, NodeId::new(5).unwrap(), 0x1000, 0).unwrap_err().to_string();
        assert!(e.contains("node 5") && e.contains("no answer within 500 ms"), "{e}");
    }
}
