//! Frames as a pcap capture Wireshark and tshark open (`LINKTYPE_CAN_SOCKETCAN`, nanosecond time
//! stamps): each frame laid out as SocketCAN's `struct can_frame` (16 bytes) or `struct
//! canfd_frame` (72 bytes), the CAN id in network byte order as that link type prescribes, with
//! SocketCAN's flags for extended (EFF), remote (RTR) and error (ERR) frames. Pure encoding and
//! decoding of bytes; the caller writes the file.

use crate::frame::{Frame, MAX_CLASSIC_DATA, MAX_EXTENDED_ID, MAX_FD_DATA};

/// The link type of SocketCAN captures (tcpdump.org's registry).
pub const LINKTYPE_CAN_SOCKETCAN: u32 = 227;
/// pcap's magic for nanosecond time stamps (0xa1b2c3d4 is microseconds).
pub const MAGIC_NANOSECONDS: u32 = 0xa1b2_3c4d;

const CAN_EFF_FLAG: u32 = 0x8000_0000;
const CAN_RTR_FLAG: u32 = 0x4000_0000;
const CAN_ERR_FLAG: u32 = 0x2000_0000;
/// `canfd_frame.flags`: bit rate switch, and "this is an FD frame" (CANFD_FDF).
const CANFD_BRS: u8 = 0x01;
const CANFD_FDF: u8 = 0x04;
const CLASSIC_BYTES: usize = 8 + MAX_CLASSIC_DATA;
const FD_BYTES: usize = 8 + MAX_FD_DATA;
const FILE_HEADER_BYTES: usize = 24;
const RECORD_HEADER_BYTES: usize = 16;

/// The file header: nanosecond magic, version 2.4, little-endian fields, SocketCAN link type.
pub fn file_header() -> [u8; FILE_HEADER_BYTES] {
    let mut h = [0u8; FILE_HEADER_BYTES];
    h[0..4].copy_from_slice(&MAGIC_NANOSECONDS.to_le_bytes());
    h[4..6].copy_from_slice(&2u16.to_le_bytes());
    h[6..8].copy_from_slice(&4u16.to_le_bytes());
    // thiszone and sigfigs stay 0; snaplen: the largest record (a CAN FD frame).
    h[16..20].copy_from_slice(&(FD_BYTES as u32).to_le_bytes());
    h[20..24].copy_from_slice(&LINKTYPE_CAN_SOCKETCAN.to_le_bytes());
    h
}

/// SocketCAN's bytes of `frame`: 16 for a classic frame, 72 for an FD one.
pub fn socketcan_bytes(frame: &Frame) -> ([u8; FD_BYTES], usize) {
    let mut b = [0u8; FD_BYTES];
    let mut id = frame.id;
    if frame.error {
        id |= CAN_ERR_FLAG;
    } else {
        if frame.extended {
            id |= CAN_EFF_FLAG;
        }
        if frame.remote {
            id |= CAN_RTR_FLAG;
        }
    }
    b[0..4].copy_from_slice(&id.to_be_bytes());
    // A remote frame's length is the length it asks for; its data stays zero.
    b[4] = frame.len() as u8;
    let data = frame.data();
    b[8..8 + data.len()].copy_from_slice(data);
    if frame.fd {
        b[5] = CANFD_FDF | if frame.bitrate_switch { CANFD_BRS } else { 0 };
        (b, FD_BYTES)
    } else {
        (b, CLASSIC_BYTES)
    }
}

/// Appends one record: `t_ns` since the Unix epoch (a virtual run: since its start).
pub fn append_record(out: &mut Vec<u8>, t_ns: u64, frame: &Frame) {
    let (bytes, len) = socketcan_bytes(frame);
    out.extend_from_slice(&((t_ns / 1_000_000_000) as u32).to_le_bytes());
    out.extend_from_slice(&((t_ns % 1_000_000_000) as u32).to_le_bytes());
    out.extend_from_slice(&(len as u32).to_le_bytes());
    out.extend_from_slice(&(len as u32).to_le_bytes());
    out.extend_from_slice(&bytes[..len]);
}

/// A whole capture of `(t_ns, frame)` in the given order.
pub fn capture<'a>(frames: impl IntoIterator<Item = (u64, &'a Frame)>) -> Vec<u8> {
    let mut out = file_header().to_vec();
    for (t_ns, frame) in frames {
        append_record(&mut out, t_ns, frame);
    }
    out
}

/// A capture that is not one this module writes; `offset` is the byte where it went wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("pcap at byte {offset}: {reason}")]
pub struct PcapError {
    pub offset: usize,
    pub reason: String,
}

/// Reads a capture of this link type (little-endian, nanosecond magic) back into frames.
pub fn parse(bytes: &[u8]) -> Result<Vec<(u64, Frame)>, PcapError> {
    let bad = |offset: usize, reason: String| PcapError { offset, reason };
    let u32_at = |at: usize| u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes"));
    if bytes.len() < FILE_HEADER_BYTES {
        return Err(bad(0, format!("{} bytes are shorter than a file header", bytes.len())));
    }
    if u32_at(0) != MAGIC_NANOSECONDS {
        return Err(bad(0, format!("magic {:#010x} is not the little-endian nanosecond magic", u32_at(0))));
    }
    if u32_at(20) != LINKTYPE_CAN_SOCKETCAN {
        return Err(bad(20, format!("link type {} is not LINKTYPE_CAN_SOCKETCAN (227)", u32_at(20))));
    }
    let mut frames = Vec::new();
    let mut at = FILE_HEADER_BYTES;
    while at < bytes.len() {
        if bytes.len() - at < RECORD_HEADER_BYTES {
            return Err(bad(at, "a record header is cut short".into()));
        }
        let (seconds, nanos, len) = (u32_at(at) as u64, u32_at(at + 4) as u64, u32_at(at + 8) as usize);
        if nanos >= 1_000_000_000 {
            return Err(bad(at + 4, format!("{nanos} ns is not below a second")));
        }
        if len != CLASSIC_BYTES && len != FD_BYTES {
            return Err(bad(at + 8, format!("a record of {len} bytes is neither a classic (16) nor an FD (72) frame")));
        }
        let body = bytes.get(at + RECORD_HEADER_BYTES..at + RECORD_HEADER_BYTES + len).ok_or_else(|| bad(at, "a record is cut short".into()))?;
        let frame = frame_of(body, len == FD_BYTES).map_err(|reason| bad(at + RECORD_HEADER_BYTES, reason))?;
        frames.push((seconds * 1_000_000_000 + nanos, frame));
        at += RECORD_HEADER_BYTES + len;
    }
    Ok(frames)
}

fn frame_of(body: &[u8], fd: bool) -> Result<Frame, String> {
    let id = u32::from_be_bytes(body[0..4].try_into().expect("4 bytes"));
    let len = body[4] as usize;
    let max = if fd { MAX_FD_DATA } else { MAX_CLASSIC_DATA };
    if len > max {
        return Err(format!("length {len} exceeds {max}"));
    }
    let data = &body[8..8 + len];
    if id & CAN_ERR_FLAG != 0 {
        return Ok(Frame::error_frame(id & MAX_EXTENDED_ID, data));
    }
    let extended = id & CAN_EFF_FLAG != 0;
    let raw = id & MAX_EXTENDED_ID;
    if id & CAN_RTR_FLAG != 0 {
        return Frame::remote_request(raw, extended, len as u8).map_err(|e| e.to_string());
    }
    let mut frame = Frame::build(raw, extended, fd, data).map_err(|e| e.to_string())?;
    frame.bitrate_switch = fd && body[5] & CANFD_BRS != 0;
    Ok(frame)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn every_kind() -> Vec<Frame> {
        let mut fd_no_brs = Frame::build(0x1A5, false, true, &[7; 12]).unwrap();
        fd_no_brs.bitrate_switch = false;
        vec![
            Frame::standard(0x080, &[]),
            Frame::standard(0x181, &[1, 2, 3, 4, 5, 6, 7, 8]),
            Frame::build(0x1234_5678, true, false, &[0xDE, 0xAD]).unwrap(),
            Frame::remote_request(0x701, false, 1).unwrap(),
            Frame::remote_request(0x1FFF_FFFF, true, 0).unwrap(),
            Frame::build(0x281, false, true, &[9; 64]).unwrap(),
            fd_no_brs,
            Frame::error_frame(0x0000_0004, &[0, 0x10, 0, 0, 0, 0, 0, 0]),
        ]
    }

    /// SocketCAN's layout, byte for byte, against the kernel headers' definitions.
    #[test]
    fn frames_are_laid_out_as_socketcan_writes_them() {
        let (b, n) = socketcan_bytes(&Frame::standard(0x181, &[1, 2, 3]));
        assert_eq!(&b[..n], &[0, 0, 0x01, 0x81, 3, 0, 0, 0, 1, 2, 3, 0, 0, 0, 0, 0]);
        let (b, n) = socketcan_bytes(&Frame::build(0x1234_5678, true, false, &[]).unwrap());
        assert_eq!(&b[..8], &[0x92, 0x34, 0x56, 0x78, 0, 0, 0, 0]);
        assert_eq!(n, 16);
        let (b, _) = socketcan_bytes(&Frame::remote_request(0x701, false, 1).unwrap());
        assert_eq!(&b[..5], &[0x40, 0, 0x07, 0x01, 1]);
        let (b, n) = socketcan_bytes(&Frame::build(0x281, false, true, &[9; 64]).unwrap());
        assert_eq!((n, b[4], b[5], b[71]), (72, 64, CANFD_FDF | CANFD_BRS, 9));
        let (b, n) = socketcan_bytes(&Frame::error_frame(0x4, &[0, 0x10, 0, 0, 0, 0, 0, 0]));
        assert_eq!((&b[..5], n, b[9]), (&[0x20, 0, 0, 0x04, 8][..], 16, 0x10));
    }

    #[test]
    fn the_file_header_is_pcaps_with_nanoseconds() {
        let h = file_header();
        assert_eq!(&h[..4], &[0x4d, 0x3c, 0xb2, 0xa1]);
        assert_eq!((u16::from_le_bytes([h[4], h[5]]), u16::from_le_bytes([h[6], h[7]])), (2, 4));
        assert_eq!(u32::from_le_bytes(h[20..24].try_into().unwrap()), 227);
    }

    #[test]
    fn every_kind_of_frame_reads_back_with_its_nanoseconds() {
        let frames = every_kind();
        let stamped: Vec<(u64, Frame)> = frames.iter().enumerate().map(|(i, f)| (1_766_000_000_123_456_789 + i as u64 * 1_000_000_007, *f)).collect();
        let bytes = capture(stamped.iter().map(|(t, f)| (*t, f)));
        assert_eq!(parse(&bytes).unwrap(), stamped);
    }

    #[test]
    fn a_broken_capture_is_refused_at_its_byte() {
        let bytes = capture([(5, &Frame::standard(0x080, &[]))]);
        assert_eq!(parse(&bytes[..10]).unwrap_err().offset, 0);
        let cut = parse(&bytes[..bytes.len() - 1]).unwrap_err();
        assert_eq!((cut.offset, cut.reason.as_str()), (24, "a record is cut short"));
        let mut wrong_len = bytes.clone();
        wrong_len[24 + 8] = 20;
        assert!(parse(&wrong_len).unwrap_err().to_string().starts_with("pcap at byte 32: a record of 20 bytes"));
        let mut micro = bytes;
        micro[..4].copy_from_slice(&0xa1b2_c3d4u32.to_le_bytes());
        assert!(parse(&micro).unwrap_err().reason.contains("nanosecond"));
    }
}
