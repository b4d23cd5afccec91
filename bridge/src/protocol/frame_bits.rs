//! The exact length of a classic CAN frame on the wire (ISO 11898-1), from its actual bits:
//! the bit stream SOF … CRC sequence is built, its CRC-15 computed, the stuff bits counted (after
//! five equal bits the complement is inserted, and a stuff bit starts the next run), and the
//! unstuffed tail added (CRC delimiter, ACK slot, ACK delimiter, seven EOF bits, three bits of
//! interframe space). The worst-case formula of `busload` is an upper bound of this.
//!
//! (First step of the timed bus model; CAN FD frames follow.)

use crate::frame::Frame;

/// CRC delimiter, ACK slot, ACK delimiter, EOF (7) and the interframe space (3): never stuffed.
pub const UNSTUFFED_TAIL_BITS: u32 = 1 + 1 + 1 + 7 + 3;

/// CRC-15/CAN: x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1, initial value 0.
const CRC15_POLYNOMIAL: u16 = 0x4599;

/// What a classic frame costs on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExactBits {
    /// Bits from SOF to the end of the CRC sequence, before stuffing.
    pub stuffable: u32,
    /// Stuff bits inserted among them.
    pub stuff: u32,
    /// The whole frame with the interframe space: stuffable + stuff + `UNSTUFFED_TAIL_BITS`.
    pub total: u32,
    pub crc: u16,
}

/// A fixed-capacity bit stream (the longest classic frame has 118 bits before its CRC).
struct Bits {
    bits: [bool; 160],
    len: usize,
}

impl Bits {
    fn push(&mut self, value: u32, width: u32) {
        for k in (0..width).rev() {
            self.bits[self.len] = (value >> k) & 1 == 1;
            self.len += 1;
        }
    }
    fn as_slice(&self) -> &[bool] {
        &self.bits[..self.len]
    }
}

fn crc15(bits: &[bool]) -> u16 {
    let mut crc: u16 = 0;
    for &b in bits {
        let next = b ^ (crc & 0x4000 != 0);
        crc = (crc << 1) & 0x7FFF;
        if next {
            crc ^= CRC15_POLYNOMIAL;
        }
    }
    crc
}

/// Stuff bits a transmitter inserts into `bits`.
fn stuff_bits(bits: &[bool]) -> u32 {
    let mut stuff = 0;
    let mut last = None;
    let mut run = 0;
    for &b in bits {
        if Some(b) == last {
            run += 1;
        } else {
            last = Some(b);
            run = 1;
        }
        if run == 5 {
            // The complement goes on the wire and starts a run of its own.
            stuff += 1;
            last = Some(!b);
            run = 1;
        }
    }
    stuff
}

/// The exact bit count of a classic data or remote frame (None for FD and error frames, which
/// this model does not time yet).
pub fn classic_exact_bits(f: &Frame) -> Option<ExactBits> {
    if f.fd || f.error {
        return None;
    }
    let mut b = Bits { bits: [false; 160], len: 0 };
    let dominant = 0;
    let rtr = u32::from(f.remote);
    b.push(dominant, 1); // SOF
    if f.extended {
        b.push(f.id >> 18, 11); // base id
        b.push(1, 1); // SRR (recessive)
        b.push(1, 1); // IDE (recessive: extended)
        b.push(f.id & 0x3FFFF, 18);
        b.push(rtr, 1);
        b.push(dominant, 2); // r1, r0
    } else {
        b.push(f.id & 0x7FF, 11);
        b.push(rtr, 1);
        b.push(dominant, 1); // IDE (dominant: standard)
        b.push(dominant, 1); // r0
    }
    b.push(f.len() as u32 & 0xF, 4); // DLC
    if !f.remote {
        for &byte in f.data() {
            b.push(byte as u32, 8);
        }
    }
    let crc = crc15(b.as_slice());
    b.push(crc as u32, 15);
    let stuffable = b.len as u32;
    let stuff = stuff_bits(b.as_slice());
    Some(ExactBits { stuffable, stuff, total: stuffable + stuff + UNSTUFFED_TAIL_BITS, crc })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::busload::classic_frame_bits;

    /// Id 0, no data: SOF, 11 id bits, RTR, IDE, r0 and the DLC are 19 dominant bits and their
    /// CRC is 0 (a CRC of zeros from a zero start), so 34 dominant bits in a row. A stuff bit
    /// follows every fifth (after bits 5, 10, …, 30): 6 stuff bits. 34 + 6 + 13 = 53 bits.
    #[test]
    fn an_all_dominant_frame_has_a_stuff_bit_every_five_bits() {
        let e = classic_exact_bits(&Frame::standard(0x000, &[])).unwrap();
        assert_eq!((e.crc, e.stuffable, e.stuff, e.total), (0, 34, 6, 53));
    }

    /// SYNC (id 0x080, no data): SOF 0, id 000 1000 0000, RTR 0, IDE 0, r0 0, DLC 0000. Its CRC
    /// by polynomial long division, and its stuff bits by counting runs, both written out here
    /// apart from the model's code.
    #[test]
    fn the_sync_frame_by_hand() {
        // The 19 bits before the CRC.
        let head = [0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0];
        // CRC by polynomial long division of head·x^15 by x^15+x^14+x^10+x^8+x^7+x^4+x^3+1,
        // written out independently of `crc15`.
        let mut reg: Vec<u8> = head.iter().copied().chain([0u8; 15]).collect();
        let poly = [1u8, 1, 0, 0, 0, 1, 0, 1, 1, 0, 0, 1, 1, 0, 0, 1];
        for i in 0..head.len() {
            if reg[i] == 1 {
                for (k, p) in poly.iter().enumerate() {
                    reg[i + k] ^= p;
                }
            }
        }
        let crc_bits = &reg[head.len()..];
        let crc = crc_bits.iter().fold(0u16, |a, b| a << 1 | *b as u16);
        // Stuffing by hand over head + CRC: count runs of five equal bits.
        let stream: Vec<u8> = head.iter().chain(crc_bits).copied().collect();
        let mut stuff = 0;
        let (mut last, mut run) = (2u8, 0);
        for &b in &stream {
            if b == last { run += 1 } else { last = b; run = 1 }
            if run == 5 { stuff += 1; last = 1 - b; run = 1 }
        }
        let e = classic_exact_bits(&Frame::standard(0x080, &[])).unwrap();
        assert_eq!(e.crc, crc);
        assert_eq!((e.stuffable, e.stuff, e.total), (34, stuff, 34 + stuff + 13));
    }

    /// Alternating bits never stuff; five equal bits take one; the stuff bit starts the next run.
    #[test]
    fn alternating_bits_do_not_stuff() {
        assert_eq!(stuff_bits(&[false, true, false, true, false, true, false, true]), 0);
        assert_eq!(stuff_bits(&[true; 5]), 1);
        // 11111 s 1111: the stuff bit (0) starts a run of its own, so the next four 1s are a new
        // run of four; the tenth 1 makes five and takes the second stuff bit.
        assert_eq!(stuff_bits(&[true; 9]), 1);
        assert_eq!(stuff_bits(&[true; 10]), 2);
    }

    /// The exact length never exceeds the worst case of `busload` (Linux's length.h), and never
    /// falls below the unstuffed length, for any id, length and payload.
    #[test]
    fn exact_lengths_lie_between_unstuffed_and_worst_case() {
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        for _ in 0..20_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let extended = x & 1 == 1;
            let n = ((x >> 1) % 9) as usize;
            let id = if extended { (x >> 8) as u32 & 0x1FFF_FFFF } else { (x >> 8) as u32 & 0x7FF };
            let data: Vec<u8> = (0..n).map(|k| (x >> (8 * (k % 8))) as u8 ^ k as u8).collect();
            let f = Frame::build(id, extended, false, &data).unwrap();
            let e = classic_exact_bits(&f).unwrap();
            let bound = classic_frame_bits(n, extended);
            assert_eq!(e.stuffable + UNSTUFFED_TAIL_BITS, bound.nominal_unstuffed, "{f:?}");
            assert!(e.total <= bound.nominal_worst, "{f:?}: {} > {}", e.total, bound.nominal_worst);
        }
    }
}
