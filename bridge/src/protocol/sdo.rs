//! SDO expedited transfers (CiA 301 §7.2.4), pure: the request and response codec, and the
//! server over an object dictionary (which dictionary a drive has is the drive's business: the
//! emulated drive's is in the plant emulator). The client, which needs a transport, is
//! `crate::sdo_client`.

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

pub fn mux(p: &[u8; 8]) -> (u16, u8) {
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

/// A response no SDO server sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("node {node}: SDO response of {index:#06x}:{subindex} is malformed (command byte {command:#04x})")]
pub struct MalformedResponse {
    pub node: u8,
    pub index: u16,
    pub subindex: u8,
    pub command: u8,
}

pub fn parse_response(node: u8, p: &[u8; 8]) -> Result<SdoResponse, MalformedResponse> {
    let (index, subindex) = mux(p);
    match p[0] >> 5 {
        2 if p[0] & 0x02 != 0 => {
            let len = if p[0] & 0x01 != 0 { 4 - ((p[0] >> 2) & 0x03) as usize } else { 4 };
            Ok(SdoResponse::Uploaded { index, subindex, data: [p[4], p[5], p[6], p[7]], len })
        }
        3 => Ok(SdoResponse::Downloaded { index, subindex }),
        4 => Ok(SdoResponse::Aborted { index, subindex, code: u32::from_le_bytes([p[4], p[5], p[6], p[7]]) }),
        _ => Err(MalformedResponse { node, index, subindex, command: p[0] }),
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

impl ObjectDictionary {
    /// A dictionary of these entries, sorted by (index, subindex) as the server looks them up.
    pub fn new(mut entries: Vec<Entry>) -> ObjectDictionary {
        entries.sort_by_key(|x| (x.index, x.subindex));
        ObjectDictionary { entries }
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

#[cfg(test)]
mod tests {
    use super::*;

    const VENDOR_ID: u32 = 0x0000_0E55;

    /// A small dictionary with one object of each kind the server treats differently.
    fn od() -> ObjectDictionary {
        let e = |index, subindex, data_type, access, value, allowed| Entry { index, subindex, name: "test", data_type, access, value, allowed };
        ObjectDictionary::new(vec![
            e(0x1017, 0, DataType::U16, Access::ReadWrite, 100, None),
            e(0x1018, 0, DataType::U8, Access::Const, 1, None),
            e(0x1018, 1, DataType::U32, Access::ReadOnly, VENDOR_ID, None),
            e(0x1A00, 0, DataType::U8, Access::ReadOnly, 2, None),
            e(0x1A00, 1, DataType::U32, Access::ReadOnly, 0x6064_0020, None),
            e(0x1A00, 2, DataType::U32, Access::ReadOnly, 0x606C_0020, None),
            e(0x6041, 0, DataType::U16, Access::ReadOnly, 0, None),
            e(0x6060, 0, DataType::I8, Access::ReadWrite, 0, Some((10, 10))),
            e(0x6076, 0, DataType::U32, Access::ReadWrite, 10_000, None),
        ])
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
}
