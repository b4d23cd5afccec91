//! The exact length of a classic CAN frame on the wire (ISO 11898-1), from its actual bits:
//! the bit stream SOF … CRC sequence is built, its CRC-15 computed, the stuff bits counted (after
//! five equal bits the complement is inserted, and a stuff bit starts the next run), and the
//! unstuffed tail added (CRC delimiter, ACK slot, ACK delimiter, seven EOF bits, three bits of
//! interframe space). The worst-case formula of `busload` is an upper bound of this.
//!
//! CAN FD frames (ISO 11898-1:2015) are timed by phase: dynamic stuffing from SOF to the end of
//! the data field (counted on the actual bits; none after its last bit, where the fixed stuff
//! bit before the stuff count stands), then the stuff count and the CRC with their fixed
//! stuff bits (one before the stuff count and one after every fourth bit of stuff count and CRC,
//! whatever their values, so the CRC's value does not change the length); with bit rate switching
//! ESI … CRC delimiter go at the data rate, the rest at the nominal rate.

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

/// A fixed-capacity bit stream (the longest: a 64-byte FD frame, 41 + 512 bits before its CRC).
struct Bits {
    bits: [bool; 600],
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

/// Stuff bits a transmitter inserts into `bits` (classic: a stuff condition on the CRC
/// sequence's last bit inserts one too).
fn stuff_bits(bits: &[bool]) -> u32 {
    let (before, after) = stuff_bits_split(bits, bits.len(), true);
    before + after
}

/// Stuff bits inserted after the bits before index `split`, and after the rest; `at_end`: whether
/// a stuff condition on the last bit inserts one (CAN FD: no, the stuff count's fixed stuff bit
/// takes its place, ISO 11898-1:2015 §10.5).
fn stuff_bits_split(bits: &[bool], split: usize, at_end: bool) -> (u32, u32) {
    let (mut before, mut after) = (0, 0);
    let mut last = None;
    let mut run = 0;
    for (i, &b) in bits.iter().enumerate() {
        if Some(b) == last {
            run += 1;
        } else {
            last = Some(b);
            run = 1;
        }
        if run == 5 {
            if i + 1 == bits.len() && !at_end {
                break;
            }
            // The complement goes on the wire and starts a run of its own.
            if i < split {
                before += 1;
            } else {
                after += 1;
            }
            last = Some(!b);
            run = 1;
        }
    }
    (before, after)
}

/// What a CAN FD frame costs on the wire, by the rate each part is sent at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FdExactBits {
    /// Bits at the nominal rate: SOF … BRS with their stuff bits, ACK slot and delimiter, EOF,
    /// interframe space (all of the frame without bit rate switching).
    pub nominal: u32,
    /// Bits at the data rate (with bit rate switching): ESI … CRC delimiter.
    pub data: u32,
    /// Dynamic stuff bits (SOF to the end of the data field), of both phases.
    pub dynamic_stuff: u32,
}

/// ACK slot, ACK delimiter, EOF (7) and the interframe space (3) of an FD frame.
const FD_NOMINAL_TAIL_BITS: u32 = 1 + 1 + 7 + 3;

/// The exact bit counts of a CAN FD data frame (None for a classic frame).
pub fn fd_exact_bits(f: &Frame) -> Option<FdExactBits> {
    if !f.fd || f.error || f.remote {
        return None;
    }
    let mut b = Bits { bits: [false; 600], len: 0 };
    b.push(0, 1); // SOF
    if f.extended {
        b.push(f.id >> 18, 11);
        b.push(1, 1); // SRR
        b.push(1, 1); // IDE
        b.push(f.id & 0x3FFFF, 18);
    } else {
        b.push(f.id & 0x7FF, 11);
    }
    b.push(0, 1); // RRS
    if !f.extended {
        b.push(0, 1); // IDE
    }
    b.push(1, 1); // FDF
    b.push(0, 1); // res
    b.push(u32::from(f.bitrate_switch), 1); // BRS
    let arbitration = b.len;
    b.push(0, 1); // ESI (error active)
    b.push(crate::frame::FD_LENGTHS.iter().position(|l| *l == f.len()).unwrap_or(0) as u32, 4); // DLC
    for &byte in f.data() {
        b.push(byte as u32, 8);
    }
    // Dynamic stuffing ends with the data field: a stuff condition on its last bit inserts no
    // dynamic stuff bit (ISO 11898-1:2015 §10.5: the fixed stuff bit before the stuff count,
    // the complement of that bit anyway, takes its place, and the stuff count does not count it).
    let (stuff_nominal, stuff_data) = stuff_bits_split(b.as_slice(), arbitration, false);
    let crc = if f.len() > 16 { 21 } else { 17 };
    let stuff_count = 4;
    let fixed_stuff = 1 + (stuff_count + crc) / 4;
    let nominal = arbitration as u32 + stuff_nominal + FD_NOMINAL_TAIL_BITS;
    let data = (b.len - arbitration) as u32 + stuff_data + stuff_count + crc + fixed_stuff + 1; // + CRC delimiter
    Some(if f.bitrate_switch {
        FdExactBits { nominal, data, dynamic_stuff: stuff_nominal + stuff_data }
    } else {
        FdExactBits { nominal: nominal + data, data: 0, dynamic_stuff: stuff_nominal + stuff_data }
    })
}

/// The exact bit count of a classic data or remote frame (None for FD and error frames, which
/// this model does not time yet).
pub fn classic_exact_bits(f: &Frame) -> Option<ExactBits> {
    if f.fd || f.error {
        return None;
    }
    let mut b = Bits { bits: [false; 600], len: 0 };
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

    /// CAN FD, id 0, no data, with BRS: SOF and the 11 id bits, RRS and IDE are 14 dominant bits
    /// (stuff bits after the 5th and 10th; the 11th–14th zeros follow the second stuff bit: a run
    /// of four), then FDF 1, res 0, BRS 1 — 17 arbitration bits and 2 stuff bits at the nominal
    /// rate. Then ESI 0 and DLC 0000: after BRS's 1 that is five zeros, ending with the (empty)
    /// data field: no dynamic stuff bit there, the fixed one before the stuff count stands in its
    /// place. Data phase: ESI + DLC 5, stuff count 4, CRC-17, fixed stuff bits
    /// 1 + (4 + 17)/4 = 6, CRC delimiter 1: 33. Nominal: 17 + 2 + ACK 2 + EOF 7 + IFS 3 = 31.
    #[test]
    fn an_empty_fd_frame_by_hand() {
        let f = Frame::build(0x000, false, true, &[]).map(|mut f| {
            f.bitrate_switch = true;
            f
        });
        let e = fd_exact_bits(&f.unwrap()).unwrap();
        assert_eq!((e.nominal, e.data, e.dynamic_stuff), (31, 33, 2));
    }

    /// CAN FD with BRS, id 0x555 (alternating), one data byte. SOF 0, id 10101010101, RRS 0,
    /// IDE 0, FDF 1, res 0, BRS 1: 17 arbitration bits, no run of five. ESI 0, DLC 0001: four
    /// zeros and a one. Data 0xA0 = 1010 0000: its last five bits are equal and end the data
    /// field: no dynamic stuff bit (ISO 11898-1:2015 §10.5). Data phase: 1 + 4 + 8 = 13, stuff
    /// count 4, CRC-17, 6 fixed stuff bits, CRC delimiter: 41. Nominal: 17 + 12 = 29. With 0xC1
    /// = 1100 0001 the five zeros end one bit before the end: a dynamic stuff bit, 42.
    #[test]
    fn five_equal_bits_ending_an_fd_data_field_insert_no_dynamic_stuff_bit_by_hand() {
        let fd = |data: &[u8]| {
            let mut f = Frame::build(0x555, false, true, data).unwrap();
            f.bitrate_switch = true;
            let e = fd_exact_bits(&f).unwrap();
            (e.nominal, e.data, e.dynamic_stuff)
        };
        assert_eq!(fd(&[0xA0]), (29, 41, 0));
        assert_eq!(fd(&[0x50]), (29, 41, 0), "four zeros at the end: nothing to stuff");
        assert_eq!(fd(&[0xC1]), (29, 42, 1), "five zeros before the last bit: stuffed");
        // Without bit rate switching all at the nominal rate, and BRS 0 makes res, BRS, ESI and
        // the DLC's three zeros a run of six: one stuff bit after its fifth, 29 + 41 + 1.
        let mut f = Frame::build(0x555, false, true, &[0xA0]).unwrap();
        f.bitrate_switch = false;
        assert_eq!(fd_exact_bits(&f).map(|e| (e.nominal, e.data, e.dynamic_stuff)), Some((71, 0, 1)));
    }

    /// Classic frames stuff to the CRC sequence's end: a stuff condition on its last bit inserts
    /// a bit (the 34 dominant bits of an empty frame with id 0 end in one: bits 30..34 are the
    /// sixth run of five, stuffed).
    #[test]
    fn a_classic_frame_is_stuffed_to_its_last_crc_bit() {
        let e = classic_exact_bits(&Frame::standard(0x000, &[])).unwrap();
        assert_eq!(e.stuff, 6);
    }

    /// FD lengths lie between the unstuffed and the worst-case counts of `busload`, phase by
    /// phase, for any id, length and payload.
    #[test]
    fn fd_lengths_lie_between_unstuffed_and_worst_case() {
        use crate::busload::fd_frame_bits;
        let mut x: u64 = 0x2545_F491_4F6C_DD1D;
        for _ in 0..5_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let extended = x & 1 == 1;
            let brs = x & 2 == 2;
            let n = crate::frame::FD_LENGTHS[((x >> 2) % 16) as usize];
            let id = if extended { (x >> 8) as u32 & 0x1FFF_FFFF } else { (x >> 8) as u32 & 0x7FF };
            let data: Vec<u8> = (0..n).map(|k| ((x >> (8 * (k % 8))) as u8).wrapping_mul(k as u8 | 1)).collect();
            let mut f = Frame::build(id, extended, true, &data).unwrap();
            f.bitrate_switch = brs;
            let e = fd_exact_bits(&f).unwrap();
            let bound = fd_frame_bits(n, extended, brs);
            assert!(e.nominal >= bound.nominal_unstuffed && e.nominal <= bound.nominal_worst, "{f:?}: nominal {} not in [{}, {}]", e.nominal, bound.nominal_unstuffed, bound.nominal_worst);
            assert!(e.data >= bound.data_unstuffed && e.data <= bound.data_worst, "{f:?}: data {} not in [{}, {}]", e.data, bound.data_unstuffed, bound.data_worst);
        }
        // All zeros and all ones stuff the most.
        let f = Frame::build(0x000, false, true, &[0; 64]).unwrap();
        assert!(fd_exact_bits(&f).unwrap().dynamic_stuff > 100);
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
