//! The telemetry's layout between hosts (Zenoh): batches of samples, versioned and fixed.
//!
//! A batch is a 24-byte header and `count` samples of `sample_size` bytes each. Every sample is,
//! byte for byte, what the record file holds (`#[repr(C)]`, little-endian: the layout of the
//! x86-64 and aarch64 builds; a big-endian build does not compile), so a remote monitor writes
//! its record straight from the wire. Header, little-endian:
//!
//! | bytes | field | |
//! |---|---|---|
//! | 0..4 | magic | `HXTB` |
//! | 4..6 | version | 2 |
//! | 6 | kind | 1 controller sample, 2 plant sample, 3 end-of-run report |
//! | 7 | reserved | 0 |
//! | 8..12 | count | samples in the batch (1 for a report) |
//! | 12..16 | sample_size | bytes per sample (the report's length) |
//! | 16..24 | relay_lost | samples of this kind the relay lost so far (it fell behind the publisher) |
//!
//! A report's payload is UTF-8 JSON: `{"summary": {...}, "report_md": "..."}`.

#[cfg(target_endian = "big")]
compile_error!("the telemetry wire layout is little-endian: samples are sent as they lie in memory");

use super::{ControllerSample, PlantSample};

pub const MAGIC: [u8; 4] = *b"HXTB";
/// 2: plant samples carry delivered forces and motor strokes (280 bytes, were 184).
pub const VERSION: u16 = 2;
pub const HEADER_BYTES: usize = 24;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Kind {
    Controller = 1,
    Plant = 2,
    Report = 3,
}

impl Kind {
    fn from_u8(k: u8) -> Option<Kind> {
        match k {
            1 => Some(Kind::Controller),
            2 => Some(Kind::Plant),
            3 => Some(Kind::Report),
            _ => None,
        }
    }
}

/// What a batch says about itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchHeader {
    pub kind: Kind,
    pub count: u32,
    pub sample_size: u32,
    pub relay_lost: u64,
}

/// Why bytes from the wire are not a batch this build reads; the receiver counts and drops it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    #[error("batch of {len} bytes is shorter than its {HEADER_BYTES}-byte header")]
    TooShort { len: usize },
    #[error("not a telemetry batch (magic {found:02x?})")]
    BadMagic { found: [u8; 4] },
    #[error("telemetry layout version {found}, this build reads {VERSION}")]
    Version { found: u16 },
    #[error("unknown batch kind {found}")]
    UnknownKind { found: u8 },
    #[error("{kind:?} samples of {found} bytes, this build's are {expected}")]
    SampleSize { kind: Kind, found: u32, expected: usize },
    #[error("batch says {count} samples of {sample_size} bytes but carries {payload} bytes")]
    Length { count: u32, sample_size: u32, payload: usize },
    #[error("report is not UTF-8 JSON: {0}")]
    Report(String),
}

/// A sample type that travels as its bytes: `Pod` (no padding, every bit pattern valid), so
/// reading one from the network's bytes is sound whatever they are.
pub trait WireSample: bytemuck::Pod {
    const KIND: Kind;
}
impl WireSample for ControllerSample {
    const KIND: Kind = Kind::Controller;
}
impl WireSample for PlantSample {
    const KIND: Kind = Kind::Plant;
}

fn header(kind: Kind, count: u32, sample_size: u32, relay_lost: u64, out: &mut Vec<u8>) {
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.push(kind as u8);
    out.push(0);
    out.extend_from_slice(&count.to_le_bytes());
    out.extend_from_slice(&sample_size.to_le_bytes());
    out.extend_from_slice(&relay_lost.to_le_bytes());
}

/// Appends one batch of `samples` to `out` (cleared first).
pub fn encode_batch<T: WireSample>(samples: &[T], relay_lost: u64, out: &mut Vec<u8>) {
    out.clear();
    header(T::KIND, samples.len() as u32, std::mem::size_of::<T>() as u32, relay_lost, out);
    for s in samples {
        out.extend_from_slice(bytemuck::bytes_of(s));
    }
}

/// Reads a batch's header and checks its size fields against the payload.
pub fn decode_header(bytes: &[u8]) -> Result<BatchHeader, WireError> {
    if bytes.len() < HEADER_BYTES {
        return Err(WireError::TooShort { len: bytes.len() });
    }
    let magic: [u8; 4] = bytes[0..4].try_into().unwrap();
    if magic != MAGIC {
        return Err(WireError::BadMagic { found: magic });
    }
    let version = u16::from_le_bytes([bytes[4], bytes[5]]);
    if version != VERSION {
        return Err(WireError::Version { found: version });
    }
    let kind = Kind::from_u8(bytes[6]).ok_or(WireError::UnknownKind { found: bytes[6] })?;
    let u32_at = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().unwrap());
    let (count, sample_size) = (u32_at(8), u32_at(12));
    let relay_lost = u64::from_le_bytes(bytes[16..24].try_into().unwrap());
    let payload = bytes.len() - HEADER_BYTES;
    if (count as u64) * (sample_size as u64) != payload as u64 {
        return Err(WireError::Length { count, sample_size, payload });
    }
    Ok(BatchHeader { kind, count, sample_size, relay_lost })
}

/// The samples of a batch of kind `T::KIND`, appended to `out`.
pub fn decode_samples<T: WireSample>(bytes: &[u8], out: &mut Vec<T>) -> Result<BatchHeader, WireError> {
    let h = decode_header(bytes)?;
    let size = std::mem::size_of::<T>();
    if h.kind != T::KIND || h.sample_size as usize != size {
        return Err(WireError::SampleSize { kind: h.kind, found: h.sample_size, expected: size });
    }
    out.extend(bytes[HEADER_BYTES..].chunks_exact(size).map(bytemuck::pod_read_unaligned::<T>));
    Ok(h)
}

/// The end-of-run report as one batch.
pub fn encode_report(summary: &serde_json::Value, report_md: Option<&str>) -> Vec<u8> {
    let json = serde_json::json!({ "summary": summary, "report_md": report_md }).to_string();
    let mut out = Vec::with_capacity(HEADER_BYTES + json.len());
    header(Kind::Report, 1, json.len() as u32, 0, &mut out);
    out.extend_from_slice(json.as_bytes());
    out
}

pub fn decode_report(bytes: &[u8]) -> Result<serde_json::Value, WireError> {
    let h = decode_header(bytes)?;
    if h.kind != Kind::Report {
        return Err(WireError::SampleSize { kind: h.kind, found: h.sample_size, expected: 0 });
    }
    serde_json::from_slice(&bytes[HEADER_BYTES..]).map_err(|e| WireError::Report(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample(cycle: u64) -> ControllerSample {
        ControllerSample { cycle, t_s: cycle as f64 * 1e-3, q: [0.25; 6], forces: [cycle as f64; 6], flags: 3, ..Default::default() }
    }

    #[test]
    fn a_batch_round_trips_and_its_samples_are_the_record_files_bytes() {
        let samples: Vec<_> = (10..17).map(sample).collect();
        let mut wire = Vec::new();
        encode_batch(&samples, 5, &mut wire);
        let mut record = Vec::new();
        for s in &samples {
            super::super::write_record(&mut record, s).unwrap();
        }
        assert_eq!(&wire[HEADER_BYTES..], &record[..], "the wire carries the record layout");
        let mut back = Vec::new();
        let h = decode_samples::<ControllerSample>(&wire, &mut back).unwrap();
        assert_eq!((h.kind, h.count, h.relay_lost), (Kind::Controller, 7, 5));
        assert_eq!(back, samples);
    }

    #[test]
    fn foreign_batches_are_refused_with_the_reason() {
        let mut wire = Vec::new();
        encode_batch(&[sample(1)], 0, &mut wire);
        let mut v1 = wire.clone();
        v1[4] = 1;
        assert_eq!(decode_header(&v1), Err(WireError::Version { found: 1 }), "the layout before the plant's delivered forces");
        assert_eq!(decode_header(&wire[..10]), Err(WireError::TooShort { len: 10 }));
        assert!(matches!(decode_header(b"HXTA-and-more-than-24-bytes"), Err(WireError::BadMagic { .. })));
        assert!(matches!(decode_header(&wire[..wire.len() - 1]), Err(WireError::Length { .. })));
        let mut plant = Vec::new();
        assert!(matches!(decode_samples::<PlantSample>(&wire, &mut plant), Err(WireError::SampleSize { kind: Kind::Controller, .. })));
        let mut unknown = wire.clone();
        unknown[6] = 9;
        assert_eq!(decode_header(&unknown), Err(WireError::UnknownKind { found: 9 }));
    }

    #[test]
    fn a_report_round_trips() {
        let summary = serde_json::json!({ "law": "ftsm", "cycles": 6000 });
        let wire = encode_report(&summary, Some("**loop met**"));
        let back = decode_report(&wire).unwrap();
        assert_eq!(back["summary"], summary);
        assert_eq!(back["report_md"], "**loop met**");
    }

    /// Every byte a plant sample puts on the wire is a field's (the 4 former padding bytes are
    /// `_reserved`, zero).
    #[test]
    fn a_plant_sample_sends_only_its_fields() {
        assert_eq!(std::mem::size_of::<PlantSample>(), 280);
        let s = PlantSample { sync: u64::MAX, brakes: 0x3f, faults_total: 7, ..PlantSample::default() };
        let mut wire = Vec::new();
        encode_batch(&[s], 0, &mut wire);
        assert_eq!(&wire[HEADER_BYTES + 276..], &[0u8; 4], "the reserved bytes");
        let mut back = Vec::new();
        decode_samples::<PlantSample>(&wire, &mut back).unwrap();
        assert_eq!(back, [s]);
    }

    proptest! {
        /// Any payload bytes of the right length decode to samples (all bit patterns are valid
        /// `Pod` values), which re-encode to the same bytes.
        #[test]
        fn any_payload_bytes_are_samples(payload in proptest::collection::vec(any::<u8>(), 280 * 3)) {
            let mut wire = Vec::new();
            header(Kind::Plant, 3, 280, 0, &mut wire);
            wire.extend_from_slice(&payload);
            let mut back = Vec::<PlantSample>::new();
            decode_samples(&wire, &mut back).unwrap();
            let mut again = Vec::new();
            encode_batch(&back, 0, &mut again);
            prop_assert_eq!(&again[HEADER_BYTES..], &payload[..]);
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            let _ = decode_header(&bytes);
            let _ = decode_samples::<ControllerSample>(&bytes, &mut Vec::new());
            let _ = decode_samples::<PlantSample>(&bytes, &mut Vec::new());
            let _ = decode_report(&bytes);
        }
    }
}
