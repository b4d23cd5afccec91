//! SDO transfers (CiA 301 §7.2.4), pure: expedited and segmented upload and download (toggle
//! bit, size indication, abort codes), the request and response codec, and the server over an
//! object dictionary (which dictionary a drive has is the drive's business: the emulated drive's
//! is in the plant emulator). Block transfers are not supported: a block request is aborted
//! cleanly (0x05040001). The client, which needs a transport, is `bridge::sdo_client`.

/// Standard SDO abort codes used here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AbortCode {
    ToggleNotAlternated = 0x0503_0000,
    Timeout = 0x0504_0000,
    InvalidCommand = 0x0504_0001,
    OutOfMemory = 0x0504_0005,
    UnsupportedAccess = 0x0601_0000,
    WriteOnly = 0x0601_0001,
    ReadOnly = 0x0601_0002,
    NoObject = 0x0602_0000,
    NotMappable = 0x0604_0041,
    MappingTooLong = 0x0604_0042,
    LengthMismatch = 0x0607_0010,
    TooLong = 0x0607_0012,
    TooShort = 0x0607_0013,
    NoSubindex = 0x0609_0011,
    ValueRange = 0x0609_0030,
    DeviceState = 0x0800_0022,
    General = 0x0800_0000,
}

impl AbortCode {
    pub fn from_u32(v: u32) -> Option<AbortCode> {
        use AbortCode::*;
        [ToggleNotAlternated, Timeout, InvalidCommand, OutOfMemory, UnsupportedAccess, WriteOnly, ReadOnly, NoObject, NotMappable, MappingTooLong, LengthMismatch, TooLong, TooShort, NoSubindex, ValueRange, DeviceState, General]
            .into_iter()
            .find(|c| *c as u32 == v)
    }
    pub fn describe(v: u32) -> &'static str {
        match AbortCode::from_u32(v) {
            Some(AbortCode::ToggleNotAlternated) => "toggle bit not alternated",
            Some(AbortCode::Timeout) => "SDO protocol timed out",
            Some(AbortCode::InvalidCommand) => "command specifier not valid or unknown",
            Some(AbortCode::OutOfMemory) => "out of memory",
            Some(AbortCode::UnsupportedAccess) => "unsupported access to an object",
            Some(AbortCode::WriteOnly) => "attempt to read a write-only object",
            Some(AbortCode::ReadOnly) => "attempt to write a read-only object",
            Some(AbortCode::NoObject) => "object does not exist in the object dictionary",
            Some(AbortCode::NotMappable) => "object cannot be mapped to the PDO",
            Some(AbortCode::MappingTooLong) => "the number and length of the objects to be mapped would exceed the PDO length",
            Some(AbortCode::LengthMismatch) => "data type does not match, length of service parameter does not match",
            Some(AbortCode::TooLong) => "data type does not match, length of service parameter too high",
            Some(AbortCode::TooShort) => "data type does not match, length of service parameter too low",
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
    /// Initiate upload (the server answers expedited or segmented).
    Upload { index: u16, subindex: u8 },
    /// Expedited download of up to 4 bytes.
    Download { index: u16, subindex: u8, data: [u8; 4], len: usize },
    /// Initiate a segmented download, with the size when the client indicates it.
    DownloadSegmented { index: u16, subindex: u8, size: Option<u32> },
    UploadSegment { toggle: bool },
    DownloadSegment { toggle: bool, data: [u8; 7], len: usize, last: bool },
    Abort { index: u16, subindex: u8, code: u32 },
}

/// A server response as the client sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SdoResponse {
    /// Expedited upload: the data in the response.
    Uploaded { index: u16, subindex: u8, data: [u8; 4], len: usize },
    /// A segmented upload begins, of this size when the server indicates it.
    UploadSegmented { index: u16, subindex: u8, size: Option<u32> },
    UploadSegment { toggle: bool, data: [u8; 7], len: usize, last: bool },
    Downloaded { index: u16, subindex: u8 },
    DownloadSegmentDone { toggle: bool },
    Aborted { index: u16, subindex: u8, code: u32 },
}

/// Most bytes a segmented transfer carries here (an object's name or a small domain).
pub const MAX_SEGMENTED_BYTES: usize = 4096;

pub fn mux(p: &[u8; 8]) -> (u16, u8) {
    (u16::from_le_bytes([p[1], p[2]]), p[3])
}

fn frame(cs: u8, index: u16, subindex: u8, data: &[u8]) -> [u8; 8] {
    let i = index.to_le_bytes();
    let mut p = [cs, i[0], i[1], subindex, 0, 0, 0, 0];
    p[4..4 + data.len()].copy_from_slice(data);
    p
}

/// A segment: command byte `cs | t<<4 | (7 − n)<<1 | c`, then up to 7 bytes.
fn segment(cs: u8, toggle: bool, data: &[u8], last: bool) -> [u8; 8] {
    let n = data.len().min(7);
    let mut p = [cs | (toggle as u8) << 4 | ((7 - n) as u8) << 1 | last as u8, 0, 0, 0, 0, 0, 0, 0];
    p[1..1 + n].copy_from_slice(&data[..n]);
    p
}

fn parse_segment(p: &[u8; 8]) -> (bool, [u8; 7], usize, bool) {
    let mut data = [0u8; 7];
    data.copy_from_slice(&p[1..8]);
    (p[0] & 0x10 != 0, data, 7 - ((p[0] >> 1) & 0x07) as usize, p[0] & 0x01 != 0)
}

pub fn upload_request(index: u16, subindex: u8) -> [u8; 8] {
    frame(0x40, index, subindex, &[])
}

/// Expedited download of 1 to 4 bytes (size indicated).
pub fn download_request(index: u16, subindex: u8, data: &[u8]) -> [u8; 8] {
    let n = data.len().clamp(1, 4);
    frame(0x23 | (((4 - n) as u8) << 2), index, subindex, &data[..n])
}

/// Initiates a segmented download of `size` bytes (size indicated).
pub fn download_segmented_request(index: u16, subindex: u8, size: u32) -> [u8; 8] {
    frame(0x21, index, subindex, &size.to_le_bytes())
}

pub fn upload_segment_request(toggle: bool) -> [u8; 8] {
    [0x60 | (toggle as u8) << 4, 0, 0, 0, 0, 0, 0, 0]
}

pub fn download_segment_request(toggle: bool, data: &[u8], last: bool) -> [u8; 8] {
    segment(0x00, toggle, data, last)
}

pub fn upload_response(index: u16, subindex: u8, data: &[u8]) -> [u8; 8] {
    let n = data.len().clamp(1, 4);
    frame(0x43 | (((4 - n) as u8) << 2), index, subindex, &data[..n])
}

/// A segmented upload of `size` bytes begins (size indicated).
pub fn upload_segmented_response(index: u16, subindex: u8, size: u32) -> [u8; 8] {
    frame(0x41, index, subindex, &size.to_le_bytes())
}

pub fn upload_segment_response(toggle: bool, data: &[u8], last: bool) -> [u8; 8] {
    segment(0x00, toggle, data, last)
}

pub fn download_response(index: u16, subindex: u8) -> [u8; 8] {
    frame(0x60, index, subindex, &[])
}

pub fn download_segment_response(toggle: bool) -> [u8; 8] {
    [0x20 | (toggle as u8) << 4, 0, 0, 0, 0, 0, 0, 0]
}

pub fn abort(index: u16, subindex: u8, code: u32) -> [u8; 8] {
    frame(0x80, index, subindex, &code.to_le_bytes())
}

/// Parses a client request; block transfers (and unknown specifiers) are `InvalidCommand`.
pub fn parse_request(p: &[u8; 8]) -> Result<SdoRequest, AbortCode> {
    let (index, subindex) = mux(p);
    match p[0] >> 5 {
        0 => {
            let (toggle, data, len, last) = parse_segment(p);
            Ok(SdoRequest::DownloadSegment { toggle, data, len, last })
        }
        1 => {
            let (expedited, sized) = (p[0] & 0x02 != 0, p[0] & 0x01 != 0);
            if expedited {
                let len = if sized { 4 - ((p[0] >> 2) & 0x03) as usize } else { 4 };
                Ok(SdoRequest::Download { index, subindex, data: [p[4], p[5], p[6], p[7]], len })
            } else {
                Ok(SdoRequest::DownloadSegmented { index, subindex, size: sized.then(|| u32::from_le_bytes([p[4], p[5], p[6], p[7]])) })
            }
        }
        2 => Ok(SdoRequest::Upload { index, subindex }),
        3 => Ok(SdoRequest::UploadSegment { toggle: p[0] & 0x10 != 0 }),
        4 => Ok(SdoRequest::Abort { index, subindex, code: u32::from_le_bytes([p[4], p[5], p[6], p[7]]) }),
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

/// Parses a server response. Segment responses carry no index: the client knows which
/// transfer they belong to.
pub fn parse_response(node: u8, p: &[u8; 8]) -> Result<SdoResponse, MalformedResponse> {
    let (index, subindex) = mux(p);
    match p[0] >> 5 {
        0 => {
            let (toggle, data, len, last) = parse_segment(p);
            Ok(SdoResponse::UploadSegment { toggle, data, len, last })
        }
        1 => Ok(SdoResponse::DownloadSegmentDone { toggle: p[0] & 0x10 != 0 }),
        2 if p[0] & 0x02 != 0 => {
            let len = if p[0] & 0x01 != 0 { 4 - ((p[0] >> 2) & 0x03) as usize } else { 4 };
            Ok(SdoResponse::Uploaded { index, subindex, data: [p[4], p[5], p[6], p[7]], len })
        }
        2 => Ok(SdoResponse::UploadSegmented { index, subindex, size: (p[0] & 0x01 != 0).then(|| u32::from_le_bytes([p[4], p[5], p[6], p[7]])) }),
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
    /// VISIBLE_STRING: its bytes are the entry's `text`.
    VisibleString = 0x0009,
}

impl DataType {
    /// Bytes of a numeric type (0 for a string: its length is its text's).
    pub fn len(self) -> usize {
        match self {
            DataType::I8 | DataType::U8 => 1,
            DataType::I16 | DataType::U16 => 2,
            DataType::I32 | DataType::U32 => 4,
            DataType::VisibleString => 0,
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
    /// A string object's bytes (empty for numbers).
    pub text: Vec<u8>,
}

impl Entry {
    /// A numeric entry.
    pub fn number(index: u16, subindex: u8, name: &'static str, data_type: DataType, access: Access, value: u32, allowed: Option<(u32, u32)>) -> Entry {
        Entry { index, subindex, name, data_type, access, value, allowed, text: Vec::new() }
    }

    /// A VISIBLE_STRING entry.
    pub fn string(index: u16, subindex: u8, name: &'static str, access: Access, text: &str) -> Entry {
        Entry { index, subindex, name, data_type: DataType::VisibleString, access, value: 0, allowed: None, text: text.as_bytes().to_vec() }
    }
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

    /// An object's bytes as an SDO upload carries them.
    pub fn read(&self, index: u16, subindex: u8) -> Result<Vec<u8>, AbortCode> {
        let e = &self.entries[self.find(index, subindex)?];
        Ok(match e.data_type {
            DataType::VisibleString => e.text.clone(),
            t => e.value.to_le_bytes()[..t.len()].to_vec(),
        })
    }

    /// Whether a download to the object may begin (before its data has come).
    pub fn check_writable(&self, index: u16, subindex: u8) -> Result<(), AbortCode> {
        match self.entries[self.find(index, subindex)?].access {
            Access::ReadWrite => Ok(()),
            _ => Err(AbortCode::ReadOnly),
        }
    }

    pub fn write(&mut self, index: u16, subindex: u8, data: &[u8]) -> Result<(), AbortCode> {
        self.check_writable(index, subindex)?;
        let i = self.find(index, subindex)?;
        let e = &mut self.entries[i];
        if e.data_type == DataType::VisibleString {
            if data.len() > MAX_SEGMENTED_BYTES {
                return Err(AbortCode::TooLong);
            }
            e.text = data.to_vec();
            return Ok(());
        }
        if data.len() != e.data_type.len() {
            return Err(if data.len() > e.data_type.len() { AbortCode::TooLong } else { AbortCode::LengthMismatch });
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
}

/// A transfer in progress on one server.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
enum Transfer {
    #[default]
    Idle,
    Upload { index: u16, subindex: u8, data: Vec<u8>, sent: usize, toggle: bool },
    Download { index: u16, subindex: u8, size: Option<usize>, data: Vec<u8>, toggle: bool },
}

/// The SDO server of one node: expedited and segmented transfers over its object dictionary,
/// one transfer at a time (CiA 301 has one SDO channel per server here).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct SdoServer {
    transfer: Transfer,
}

impl SdoServer {
    pub fn new() -> SdoServer {
        SdoServer::default()
    }

    /// Whether a segmented transfer is under way.
    pub fn busy(&self) -> bool {
        self.transfer != Transfer::Idle
    }

    /// One request in, the response out (None for a client's abort, which has no answer).
    /// Never panics; a protocol violation aborts the transfer with its standard code.
    pub fn serve(&mut self, od: &mut ObjectDictionary, request: &[u8; 8]) -> Option<[u8; 8]> {
        self.serve_checked(od, request, &|_, _, _, _| Ok(()))
    }

    /// As `serve`, with the device's own rules for a write (`check` sees the dictionary, the
    /// object and the bytes before they are written, expedited or segmented alike; its abort
    /// code goes to the client).
    pub fn serve_checked(&mut self, od: &mut ObjectDictionary, request: &[u8; 8], check: &dyn Fn(&ObjectDictionary, u16, u8, &[u8]) -> Result<(), AbortCode>) -> Option<[u8; 8]> {
        let (index, subindex) = mux(request);
        let fail = |server: &mut SdoServer, index: u16, subindex: u8, code: AbortCode| {
            server.transfer = Transfer::Idle;
            Some(abort(index, subindex, code as u32))
        };
        let parsed = match parse_request(request) {
            Ok(r) => r,
            Err(code) => return fail(self, index, subindex, code),
        };
        match parsed {
            SdoRequest::Abort { .. } => {
                self.transfer = Transfer::Idle;
                None
            }
            SdoRequest::Upload { index, subindex } => {
                self.transfer = Transfer::Idle;
                match od.read(index, subindex) {
                    Ok(data) if data.len() <= 4 && !data.is_empty() => Some(upload_response(index, subindex, &data)),
                    Ok(data) => {
                        let size = data.len() as u32;
                        self.transfer = Transfer::Upload { index, subindex, data, sent: 0, toggle: false };
                        Some(upload_segmented_response(index, subindex, size))
                    }
                    Err(code) => fail(self, index, subindex, code),
                }
            }
            SdoRequest::Download { index, subindex, data, len } => {
                self.transfer = Transfer::Idle;
                match check(od, index, subindex, &data[..len]).and_then(|()| od.write(index, subindex, &data[..len])) {
                    Ok(()) => Some(download_response(index, subindex)),
                    Err(code) => fail(self, index, subindex, code),
                }
            }
            SdoRequest::DownloadSegmented { index, subindex, size } => {
                if let Err(code) = od.check_writable(index, subindex) {
                    return fail(self, index, subindex, code);
                }
                let size = size.map(|s| s as usize);
                if size.is_some_and(|s| s > MAX_SEGMENTED_BYTES) {
                    return fail(self, index, subindex, AbortCode::OutOfMemory);
                }
                self.transfer = Transfer::Download { index, subindex, size, data: Vec::new(), toggle: false };
                Some(download_response(index, subindex))
            }
            SdoRequest::UploadSegment { toggle } => match &mut self.transfer {
                Transfer::Upload { index, subindex, data, sent, toggle: expected } => {
                    if toggle != *expected {
                        let (index, subindex) = (*index, *subindex);
                        return fail(self, index, subindex, AbortCode::ToggleNotAlternated);
                    }
                    let n = (data.len() - *sent).min(7);
                    let last = *sent + n == data.len();
                    let response = upload_segment_response(toggle, &data[*sent..*sent + n], last);
                    *sent += n;
                    *expected = !toggle;
                    if last {
                        self.transfer = Transfer::Idle;
                    }
                    Some(response)
                }
                _ => fail(self, index, subindex, AbortCode::InvalidCommand),
            },
            SdoRequest::DownloadSegment { toggle, data: bytes, len, last } => match &mut self.transfer {
                Transfer::Download { index, subindex, size, data, toggle: expected } => {
                    let (index, subindex) = (*index, *subindex);
                    if toggle != *expected {
                        return fail(self, index, subindex, AbortCode::ToggleNotAlternated);
                    }
                    data.extend_from_slice(&bytes[..len]);
                    if data.len() > size.unwrap_or(MAX_SEGMENTED_BYTES) {
                        return fail(self, index, subindex, AbortCode::TooLong);
                    }
                    *expected = !toggle;
                    if last {
                        if size.is_some_and(|s| data.len() < s) {
                            return fail(self, index, subindex, AbortCode::TooShort);
                        }
                        let data = std::mem::take(data);
                        self.transfer = Transfer::Idle;
                        if let Err(code) = check(od, index, subindex, &data).and_then(|()| od.write(index, subindex, &data)) {
                            return fail(self, index, subindex, code);
                        }
                    }
                    Some(download_segment_response(toggle))
                }
                _ => fail(self, index, subindex, AbortCode::InvalidCommand),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const VENDOR_ID: u32 = 0x0000_0E55;
    const NAME: &str = "hexapod leg drive, emulated";

    /// A small dictionary with one object of each kind the server treats differently.
    fn od() -> ObjectDictionary {
        let e = Entry::number;
        ObjectDictionary::new(vec![
            Entry::string(0x1008, 0, "Manufacturer device name", Access::Const, NAME),
            Entry::string(0x2000, 0, "Notes", Access::ReadWrite, ""),
            e(0x1017, 0, "test", DataType::U16, Access::ReadWrite, 100, None),
            e(0x1018, 0, "test", DataType::U8, Access::Const, 1, None),
            e(0x1018, 1, "test", DataType::U32, Access::ReadOnly, VENDOR_ID, None),
            e(0x1A00, 0, "test", DataType::U8, Access::ReadOnly, 2, None),
            e(0x1A00, 1, "test", DataType::U32, Access::ReadOnly, 0x6064_0020, None),
            e(0x1A00, 2, "test", DataType::U32, Access::ReadOnly, 0x606C_0020, None),
            e(0x6041, 0, "test", DataType::U16, Access::ReadOnly, 0, None),
            e(0x6060, 0, "test", DataType::I8, Access::ReadWrite, 0, Some((10, 10))),
            e(0x6076, 0, "test", DataType::U32, Access::ReadWrite, 10_000, None),
        ])
    }

    fn serve(server: &mut SdoServer, d: &mut ObjectDictionary, request: [u8; 8]) -> SdoResponse {
        parse_response(2, &server.serve(d, &request).expect("an answer")).unwrap()
    }

    fn aborted(r: SdoResponse) -> u32 {
        match r {
            SdoResponse::Aborted { code, .. } => code,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn expedited_upload_and_download_through_the_server() {
        let (mut d, mut server) = (od(), SdoServer::new());
        assert_eq!(serve(&mut server, &mut d, upload_request(0x1018, 1)), SdoResponse::Uploaded { index: 0x1018, subindex: 1, data: VENDOR_ID.to_le_bytes(), len: 4 });
        // A 1-byte object answers with the size bits set for one byte (0x4F).
        let r = server.serve(&mut d, &upload_request(0x1A00, 0)).unwrap();
        assert_eq!((r[0], r[4]), (0x4F, 2));
        assert_eq!(serve(&mut server, &mut d, download_request(0x6060, 0, &[10])), SdoResponse::Downloaded { index: 0x6060, subindex: 0 });
        assert_eq!(d.get(0x6060, 0), Some(10));
        serve(&mut server, &mut d, download_request(0x1017, 0, &250u16.to_le_bytes()));
        assert_eq!(d.get(0x1017, 0), Some(250));
    }

    /// CiA 301's segmented upload: initiate (size indicated), then segments of 7 bytes with the
    /// toggle bit alternating from 0, the last flagged, n = bytes without data.
    #[test]
    fn a_segmented_upload_carries_a_string_in_toggled_segments() {
        let (mut d, mut server) = (od(), SdoServer::new());
        assert_eq!(serve(&mut server, &mut d, upload_request(0x1008, 0)), SdoResponse::UploadSegmented { index: 0x1008, subindex: 0, size: Some(NAME.len() as u32) });
        let raw = server.serve(&mut d, &upload_segment_request(false)).unwrap();
        assert_eq!(raw[0], 0x00, "toggle 0, 7 bytes, not last");
        let mut got = raw[1..8].to_vec();
        let mut toggle = true;
        loop {
            match serve(&mut server, &mut d, upload_segment_request(toggle)) {
                SdoResponse::UploadSegment { toggle: t, data, len, last } => {
                    assert_eq!(t, toggle);
                    got.extend_from_slice(&data[..len]);
                    if last {
                        break;
                    }
                }
                other => panic!("{other:?}"),
            }
            toggle = !toggle;
        }
        assert_eq!(got, NAME.as_bytes());
        assert!(!server.busy());
        // A segment request with no transfer under way is not a valid command.
        assert_eq!(aborted(serve(&mut server, &mut d, upload_segment_request(false))), 0x0504_0001);
    }

    #[test]
    fn a_segmented_download_writes_a_string_and_checks_toggle_and_size() {
        let (mut d, mut server) = (od(), SdoServer::new());
        let text = b"leg 3, serial 0042";
        assert_eq!(serve(&mut server, &mut d, download_segmented_request(0x2000, 0, text.len() as u32)), SdoResponse::Downloaded { index: 0x2000, subindex: 0 });
        let chunks: Vec<&[u8]> = text.chunks(7).collect();
        for (k, c) in chunks.iter().enumerate() {
            let toggle = k % 2 == 1;
            assert_eq!(serve(&mut server, &mut d, download_segment_request(toggle, c, k + 1 == chunks.len())), SdoResponse::DownloadSegmentDone { toggle });
        }
        assert_eq!(d.read(0x2000, 0).unwrap(), text);
        // The toggle bit not alternated: aborted, and the transfer is over.
        serve(&mut server, &mut d, download_segmented_request(0x2000, 0, 14));
        serve(&mut server, &mut d, download_segment_request(false, b"1234567", false));
        assert_eq!(aborted(serve(&mut server, &mut d, download_segment_request(false, b"1234567", true))), 0x0503_0000);
        assert!(!server.busy());
        // More than the indicated size; fewer than it.
        serve(&mut server, &mut d, download_segmented_request(0x2000, 0, 3));
        assert_eq!(aborted(serve(&mut server, &mut d, download_segment_request(false, b"1234567", true))), 0x0607_0012);
        serve(&mut server, &mut d, download_segmented_request(0x2000, 0, 9));
        assert_eq!(aborted(serve(&mut server, &mut d, download_segment_request(false, b"1234", true))), 0x0607_0013);
        // A read-only target is refused at the initiate, before any data.
        assert_eq!(aborted(serve(&mut server, &mut d, download_segmented_request(0x1008, 0, 4))), 0x0601_0002);
        assert_eq!(d.read(0x2000, 0).unwrap(), text, "failed downloads changed nothing");
    }

    #[test]
    fn bad_requests_abort_with_the_standard_codes() {
        let (mut d, mut server) = (od(), SdoServer::new());
        let mut code = |r: [u8; 8]| aborted(serve(&mut server, &mut d, r));
        assert_eq!(code(upload_request(0x2345, 0)), 0x0602_0000);
        assert_eq!(code(upload_request(0x1018, 9)), 0x0609_0011);
        assert_eq!(code(download_request(0x6041, 0, &[0, 0])), 0x0601_0002);
        assert_eq!(code(download_request(0x6060, 0, &[10, 0])), 0x0607_0012);
        assert_eq!(code(download_request(0x6060, 0, &[4])), 0x0609_0030);
        assert_eq!(code([0xE0, 0, 0x10, 0, 0, 0, 0, 0]), 0x0504_0001);
        // Block download and block upload initiates are not supported: aborted cleanly.
        assert_eq!(code([0xC6, 0x08, 0x10, 0, 20, 0, 0, 0]), 0x0504_0001);
        assert_eq!(code([0xA4, 0x08, 0x10, 0, 127, 0, 0, 0]), 0x0504_0001);
        assert!(AbortCode::describe(0x0602_0000).contains("does not exist"));
        assert!(AbortCode::describe(0x0503_0000).contains("toggle"));
    }

    #[test]
    fn a_clients_abort_ends_the_transfer_without_an_answer() {
        let (mut d, mut server) = (od(), SdoServer::new());
        serve(&mut server, &mut d, upload_request(0x1008, 0));
        assert!(server.busy());
        assert_eq!(server.serve(&mut d, &abort(0x1008, 0, AbortCode::General as u32)), None);
        assert!(!server.busy());
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig { cases: crate::fuzz_cases(20_000), ..Default::default() })]
        #[test]
        fn server_answers_any_request_sequence_without_panicking(requests: Vec<[u8; 8]>) {
            let (mut d, mut server) = (od(), SdoServer::new());
            for p in requests.iter().chain(std::iter::once(&upload_request(0x1008, 0))) {
                // Always a valid response (or none, to an abort).
                if let Some(r) = server.serve(&mut d, p) {
                    proptest::prop_assert!(parse_response(2, &r).is_ok());
                }
            }
        }
    }
}
