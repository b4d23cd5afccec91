//! A CAN frame (classic or FD) as plain data: Copy, fixed size, no allocation.

use std::fmt;

/// Largest payload of a CAN FD frame.
pub const MAX_FD_DATA: usize = 64;
pub const MAX_CLASSIC_DATA: usize = 8;
pub const MAX_STANDARD_ID: u32 = 0x7FF;
pub const MAX_EXTENDED_ID: u32 = 0x1FFF_FFFF;

/// Valid CAN FD payload lengths.
pub const FD_LENGTHS: [usize; 16] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64];

#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    pub id: u32,
    pub extended: bool,
    pub remote: bool,
    pub error: bool,
    pub fd: bool,
    pub bitrate_switch: bool,
    len: u8,
    data: [u8; MAX_FD_DATA],
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("id {id:#x} does not fit an {} identifier", if *.extended { "extended (29-bit)" } else { "standard (11-bit)" })]
    IdOutOfRange { id: u32, extended: bool },
    #[error("{len} data bytes do not fit a {} frame", if *.fd { "CAN FD" } else { "classic CAN" })]
    BadLength { len: usize, fd: bool },
}

impl Frame {
    /// A classic data frame with an 11-bit id.
    pub fn new(id: u32, data: &[u8]) -> Result<Frame, FrameError> {
        Frame::build(id, false, false, data)
    }

    pub fn build(id: u32, extended: bool, fd: bool, data: &[u8]) -> Result<Frame, FrameError> {
        let max_id = if extended { MAX_EXTENDED_ID } else { MAX_STANDARD_ID };
        if id > max_id {
            return Err(FrameError::IdOutOfRange { id, extended });
        }
        let ok = if fd { FD_LENGTHS.contains(&data.len()) } else { data.len() <= MAX_CLASSIC_DATA };
        if !ok {
            return Err(FrameError::BadLength { len: data.len(), fd });
        }
        let mut f = Frame { id, extended, remote: false, error: false, fd, bitrate_switch: fd, len: data.len() as u8, data: [0; MAX_FD_DATA] };
        f.data[..data.len()].copy_from_slice(data);
        Ok(f)
    }

    /// A classic frame from a compile-time-known id and payload (protocol encoders).
    pub fn standard(id: u16, data: &[u8]) -> Frame {
        debug_assert!(id as u32 <= MAX_STANDARD_ID && data.len() <= MAX_CLASSIC_DATA);
        let mut f = Frame { id: id as u32, extended: false, remote: false, error: false, fd: false, bitrate_switch: false, len: data.len() as u8, data: [0; MAX_FD_DATA] };
        f.data[..data.len()].copy_from_slice(data);
        f
    }

    pub fn remote_request(id: u32, extended: bool, dlc: u8) -> Result<Frame, FrameError> {
        let mut f = Frame::build(id, extended, false, &[])?;
        if dlc as usize > MAX_CLASSIC_DATA {
            return Err(FrameError::BadLength { len: dlc as usize, fd: false });
        }
        f.remote = true;
        f.len = dlc;
        Ok(f)
    }

    pub fn data(&self) -> &[u8] {
        if self.remote {
            &[]
        } else {
            &self.data[..self.len as usize]
        }
    }

    /// Data length (for a remote frame: the requested length).
    pub fn len(&self) -> usize {
        self.len as usize
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// A frame for an error report (SocketCAN error frames), id = error class bits.
    pub fn error_frame(class: u32, data: &[u8]) -> Frame {
        let mut f = Frame::standard(0, &[]);
        f.id = class & MAX_EXTENDED_ID;
        f.error = true;
        f.len = data.len().min(8) as u8;
        f.data[..f.len as usize].copy_from_slice(&data[..f.len as usize]);
        f
    }

    /// candump's text form: `123#DEADBEEF`, `12345678#...`, `123##1...` (FD, flags nibble), `123#R`.
    pub fn to_candump(&self) -> String {
        let id = if self.extended { format!("{:08X}", self.id) } else { format!("{:03X}", self.id) };
        let hex: String = self.data().iter().map(|b| format!("{b:02X}")).collect();
        if self.fd {
            let flags = if self.bitrate_switch { 1 } else { 0 };
            format!("{id}##{flags:X}{hex}")
        } else if self.remote {
            if self.len > 0 {
                format!("{id}#R{}", self.len)
            } else {
                format!("{id}#R")
            }
        } else {
            format!("{id}#{hex}")
        }
    }

    /// Parses cansend's syntax (see `to_candump`); 3 hex digits or fewer is a standard id,
    /// 8 an extended one. Data bytes may be separated by '.'.
    pub fn parse_candump(text: &str) -> Result<Frame, CandumpError> {
        let bad = |reason: String| CandumpError { text: text.trim().to_string(), reason };
        let text = text.trim();
        let (id_text, rest) = text.split_once('#').ok_or_else(|| bad("expected <id>#<data>".into()))?;
        let extended = match id_text.len() {
            1..=3 => false,
            8 => true,
            _ => return Err(bad("the id must have 3 (standard) or 8 (extended) hex digits".into())),
        };
        let id = Some(id_text).filter(|t| t.chars().all(|c| c.is_ascii_hexdigit())).and_then(|t| u32::from_str_radix(t, 16).ok()).ok_or_else(|| bad(format!("id {id_text:?} is not hex")))?;
        // By characters, not bytes: text is anything a user types, not only ASCII.
        let hex_bytes = |s: &str| -> Result<Vec<u8>, CandumpError> {
            let digits: Vec<char> = s.chars().filter(|c| *c != '.').collect();
            if digits.len() % 2 != 0 {
                return Err(bad("data must be whole bytes (an even number of hex digits)".into()));
            }
            digits
                .chunks(2)
                .map(|pair| {
                    let byte: String = pair.iter().collect();
                    u8::from_str_radix(&byte, 16).ok().filter(|_| pair.iter().all(char::is_ascii_hexdigit)).ok_or_else(|| bad(format!("{byte:?} is not a hex byte")))
                })
                .collect()
        };
        if let Some(fd_rest) = rest.strip_prefix('#') {
            let mut chars = fd_rest.chars();
            let flags = chars.next().and_then(|c| c.to_digit(16)).ok_or_else(|| bad("CAN FD frames need a flags nibble after ##".into()))?;
            let data = hex_bytes(chars.as_str())?;
            let mut f = Frame::build(id, extended, true, &data).map_err(|e| bad(e.to_string()))?;
            f.bitrate_switch = flags & 1 != 0;
            return Ok(f);
        }
        if let Some(r) = rest.strip_prefix('R') {
            let dlc = if r.is_empty() { 0 } else { r.parse::<u8>().map_err(|_| bad("bad remote length".into()))? };
            return Frame::remote_request(id, extended, dlc).map_err(|e| bad(e.to_string()));
        }
        let data = hex_bytes(rest)?;
        Frame::build(id, extended, false, &data).map_err(|e| bad(e.to_string()))
    }
}

/// A candump/cansend text that is not a frame, and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{text:?}: {reason}")]
pub struct CandumpError {
    pub text: String,
    pub reason: String,
}

impl fmt::Debug for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Frame({}{})", self.to_candump(), if self.error { " error" } else { "" })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candump_text_round_trips() {
        for text in ["123#DEADBEEF", "181#0011223344556677", "000#", "12345678#01", "123##1112233", "080#R", "7FF#R8"] {
            let f = Frame::parse_candump(text).unwrap();
            assert_eq!(f.to_candump(), text, "{text}");
        }
        assert_eq!(Frame::parse_candump("123#DE.AD").unwrap().data(), &[0xDE, 0xAD]);
    }

    #[test]
    fn bad_frames_are_rejected_with_a_reason() {
        assert!(Frame::parse_candump("800#00").unwrap_err().reason.contains("standard"));
        assert!(Frame::parse_candump("123#001122334455667788").unwrap_err().reason.contains("classic"));
        assert!(Frame::parse_candump("123#0").unwrap_err().reason.contains("whole bytes"));
        assert!(Frame::parse_candump("12#").is_ok());
        assert!(Frame::parse_candump("123##1001122334455667788").unwrap_err().reason.contains("CAN FD"));
        assert!(Frame::parse_candump("xyz#00").is_err());
        assert!(Frame::parse_candump("123").is_err());
        // Multi-byte characters are text, not bytes to slice.
        assert!(Frame::parse_candump("123#aé0").unwrap_err().reason.contains("whole bytes"));
        assert!(Frame::parse_candump("123#aé").unwrap_err().reason.contains("not a hex byte"));
        assert!(Frame::parse_candump("é#00").is_err());
        assert!(Frame::parse_candump("+12#00").is_err(), "a sign is not a hex digit");
    }

    proptest::proptest! {
        #[test]
        fn parse_candump_never_panics_and_what_parses_prints_back(text in ".*") {
            if let Ok(f) = Frame::parse_candump(&text) {
                proptest::prop_assert_eq!(Frame::parse_candump(&f.to_candump()).unwrap(), f);
            }
        }

        #[test]
        fn parse_candump_of_frame_like_text_never_panics(text in "[0-9a-fA-F]{0,9}#{1,2}[0-9a-fA-FR.é]{0,20}") {
            let _ = Frame::parse_candump(&text);
        }
    }
}
