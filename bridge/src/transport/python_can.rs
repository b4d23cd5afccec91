//! python-can's `udp_multicast` wire format without allocation: each datagram is one msgpack
//! map (`use_bin_type=True`) with the keys timestamp, arbitration_id, is_extended_id,
//! is_remote_frame, is_error_frame, channel, dlc, data, is_fd, bitrate_switch,
//! error_state_indicator. Only the msgpack subset those values use is read (nil, bool, int,
//! float, str, bin); anything else is an error, never a panic.

use crate::frame::Frame;

/// Largest datagram we produce: an FD frame with 64 bytes and all keys fits in well under this.
pub const MAX_DATAGRAM: usize = 320;

struct Writer<'a> {
    buf: &'a mut [u8],
    at: usize,
}

impl Writer<'_> {
    fn byte(&mut self, b: u8) -> Option<()> {
        *self.buf.get_mut(self.at)? = b;
        self.at += 1;
        Some(())
    }
    fn bytes(&mut self, b: &[u8]) -> Option<()> {
        self.buf.get_mut(self.at..self.at + b.len())?.copy_from_slice(b);
        self.at += b.len();
        Some(())
    }
    fn key(&mut self, k: &str) -> Option<()> {
        self.byte(0xa0 | k.len() as u8)?; // every key is shorter than 32 bytes: fixstr
        self.bytes(k.as_bytes())
    }
    fn bool(&mut self, v: bool) -> Option<()> {
        self.byte(if v { 0xc3 } else { 0xc2 })
    }
    fn uint(&mut self, v: u32) -> Option<()> {
        match v {
            0..=0x7f => self.byte(v as u8),
            0x80..=0xff => self.bytes(&[0xcc, v as u8]),
            0x100..=0xffff => {
                self.byte(0xcd)?;
                self.bytes(&(v as u16).to_be_bytes())
            }
            _ => {
                self.byte(0xce)?;
                self.bytes(&v.to_be_bytes())
            }
        }
    }
}

/// Encodes a frame into `buf` as python-can does; returns the datagram length.
pub fn encode(frame: &Frame, timestamp_s: f64, buf: &mut [u8; MAX_DATAGRAM]) -> usize {
    let mut w = Writer { buf, at: 0 };
    let data = frame.data();
    let ok = (|| {
        w.byte(0x8b)?; // fixmap of 11
        w.key("timestamp")?;
        w.byte(0xcb)?;
        w.bytes(&timestamp_s.to_be_bytes())?;
        w.key("arbitration_id")?;
        w.uint(frame.id)?;
        w.key("is_extended_id")?;
        w.bool(frame.extended)?;
        w.key("is_remote_frame")?;
        w.bool(frame.remote)?;
        w.key("is_error_frame")?;
        w.bool(frame.error)?;
        w.key("channel")?;
        w.byte(0xc0)?;
        w.key("dlc")?;
        w.uint(frame.len() as u32)?;
        w.key("data")?;
        w.bytes(&[0xc4, data.len() as u8])?;
        w.bytes(data)?;
        w.key("is_fd")?;
        w.bool(frame.fd)?;
        w.key("bitrate_switch")?;
        w.bool(frame.bitrate_switch)?;
        w.key("error_state_indicator")?;
        w.bool(false)
    })();
    debug_assert!(ok.is_some(), "MAX_DATAGRAM holds every frame");
    w.at
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Value<'a> {
    Nil,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(&'a [u8]),
    Bin(&'a [u8]),
}

struct Reader<'a> {
    d: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], &'static str> {
        let s = self.d.get(self.at..self.at + n).ok_or("truncated")?;
        self.at += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, &'static str> {
        Ok(self.take(1)?[0])
    }
    fn be<const N: usize>(&mut self) -> Result<[u8; N], &'static str> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }
    fn value(&mut self) -> Result<Value<'a>, &'static str> {
        let m = self.u8()?;
        Ok(match m {
            0x00..=0x7f => Value::Int(m as i64),
            0xe0..=0xff => Value::Int(m as i8 as i64),
            0xa0..=0xbf => Value::Str(self.take((m & 0x1f) as usize)?),
            0xc0 => Value::Nil,
            0xc2 => Value::Bool(false),
            0xc3 => Value::Bool(true),
            0xc4 => {
                let n = self.u8()? as usize;
                Value::Bin(self.take(n)?)
            }
            0xc5 => {
                let n = u16::from_be_bytes(self.be()?) as usize;
                Value::Bin(self.take(n)?)
            }
            0xca => Value::Float(f32::from_be_bytes(self.be()?) as f64),
            0xcb => Value::Float(f64::from_be_bytes(self.be()?)),
            0xcc => Value::Int(self.u8()? as i64),
            0xcd => Value::Int(u16::from_be_bytes(self.be()?) as i64),
            0xce => Value::Int(u32::from_be_bytes(self.be()?) as i64),
            0xcf => Value::Int(u64::from_be_bytes(self.be()?).min(i64::MAX as u64) as i64),
            0xd0 => Value::Int(self.u8()? as i8 as i64),
            0xd1 => Value::Int(i16::from_be_bytes(self.be()?) as i64),
            0xd2 => Value::Int(i32::from_be_bytes(self.be()?) as i64),
            0xd3 => Value::Int(i64::from_be_bytes(self.be()?)),
            0xd9 => {
                let n = self.u8()? as usize;
                Value::Str(self.take(n)?)
            }
            0xda => {
                let n = u16::from_be_bytes(self.be()?) as usize;
                Value::Str(self.take(n)?)
            }
            _ => return Err("unsupported msgpack type"),
        })
    }
}

/// Decodes one datagram into a frame and its sender's timestamp (s since the epoch).
pub fn decode(datagram: &[u8]) -> Result<(Frame, f64), NotPythonCan> {
    decode_fields(datagram).map_err(NotPythonCan)
}

/// A datagram that is not a python-can message, and what gave it away.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("not a python-can message: {0}")]
pub struct NotPythonCan(pub &'static str);

fn decode_fields(datagram: &[u8]) -> Result<(Frame, f64), &'static str> {
    let mut r = Reader { d: datagram, at: 0 };
    let m = r.u8()?;
    let entries = match m {
        0x80..=0x8f => (m & 0x0f) as usize,
        0xde => u16::from_be_bytes(r.be()?) as usize,
        _ => return Err("not a msgpack map"),
    };
    let (mut id, mut extended, mut remote, mut error, mut fd, mut brs) = (None, false, false, false, false, false);
    let (mut dlc, mut data, mut timestamp) = (None, None, 0.0);
    for _ in 0..entries {
        let Value::Str(key) = r.value()? else { return Err("map key is not a string") };
        let v = r.value()?;
        let flag = |v: Value| match v {
            Value::Bool(b) => Ok(b),
            _ => Err("a flag is not a bool"),
        };
        match key {
            b"timestamp" => {
                timestamp = match v {
                    Value::Float(f) => f,
                    Value::Int(i) => i as f64,
                    _ => return Err("timestamp is not a number"),
                }
            }
            b"arbitration_id" => match v {
                Value::Int(i) if (0..=0x1FFF_FFFF).contains(&i) => id = Some(i as u32),
                _ => return Err("arbitration_id is not a 29-bit integer"),
            },
            b"is_extended_id" => extended = flag(v)?,
            b"is_remote_frame" => remote = flag(v)?,
            b"is_error_frame" => error = flag(v)?,
            b"is_fd" => fd = flag(v)?,
            b"bitrate_switch" => brs = flag(v)?,
            b"dlc" => match v {
                Value::Int(i) if (0..=64).contains(&i) => dlc = Some(i as u8),
                _ => return Err("dlc is not in 0..=64"),
            },
            b"data" => match v {
                Value::Bin(b) | Value::Str(b) => data = Some(b),
                Value::Nil => data = Some(&[]),
                _ => return Err("data is not bytes"),
            },
            // channel, error_state_indicator and unknown keys carry nothing we use.
            _ => {}
        }
    }
    let id = id.ok_or("no arbitration_id")?;
    let data = data.unwrap_or(&[]);
    let mut frame = if error {
        Frame::error_frame(id, data)
    } else if remote {
        Frame::remote_request(id, extended, dlc.unwrap_or(0)).map_err(|_| "bad remote frame")?
    } else {
        Frame::build(id, extended, fd, data).map_err(|_| "id or length does not fit the frame kind")?
    };
    frame.bitrate_switch = fd && brs;
    Ok((frame, timestamp))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_every_frame_kind() {
        let mut buf = [0u8; MAX_DATAGRAM];
        for text in ["181#0011223344556677", "12345678#DEAD", "123##1", "080#", "7FF#R8"] {
            let f = Frame::parse_candump(text).unwrap();
            let n = encode(&f, 1.5, &mut buf);
            let (g, t) = decode(&buf[..n]).unwrap();
            assert_eq!((f, t), (g, 1.5), "{text}");
        }
        let big = Frame::build(0x1ABCDEF0, true, true, &[7u8; 64]).unwrap();
        let n = encode(&big, 0.0, &mut buf);
        assert_eq!(decode(&buf[..n]).unwrap().0, big);
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig { cases: crate::fuzz_cases(20_000), ..Default::default() })]
        #[test]
        fn decoder_never_panics(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..200)) {
            let _ = decode(&bytes);
        }
    }
}
