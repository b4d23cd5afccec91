//! Bus timing: frame lengths in bit times, as Linux's include/linux/can/length.h and can-utils'
//! canbusload count them (3-bit interframe space included).
//!
//! Classic CAN, n data bytes: 47 + 8n bits unstuffed (11-bit id), 67 + 8n (29-bit); worst-case
//! stuffing adds one bit per four of the 34 + 8n − 1 (54 + 8n − 1) stuffable bits, which gives
//! 55 + 10n and 80 + 10n. CAN FD (ISO 11898-1:2015): the arbitration phase and ACK/EOF/IFS at the
//! nominal rate; ESI, DLC, data, stuff count, CRC (17 bits up to 16 bytes, else 21) with its fixed
//! stuff bits, and the CRC delimiter at the data rate when the bit rate is switched.

use serde::Serialize;

use crate::canopen::PdoLayout;

/// Bit times of one frame, split by the rate they are sent at.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrameBits {
    pub nominal_worst: u32,
    pub nominal_unstuffed: u32,
    pub data_worst: u32,
    pub data_unstuffed: u32,
}

impl FrameBits {
    pub fn worst(&self) -> u32 {
        self.nominal_worst + self.data_worst
    }
    pub fn unstuffed(&self) -> u32 {
        self.nominal_unstuffed + self.data_unstuffed
    }
    /// Duration (s) at the given rates.
    pub fn seconds(&self, bitrate: f64, data_bitrate: f64, worst: bool) -> f64 {
        if worst {
            self.nominal_worst as f64 / bitrate + self.data_worst as f64 / data_bitrate
        } else {
            self.nominal_unstuffed as f64 / bitrate + self.data_unstuffed as f64 / data_bitrate
        }
    }
}

/// A classic CAN data frame with `n` bytes (n ≤ 8).
pub fn classic_frame_bits(n: usize, extended: bool) -> FrameBits {
    let n = n as u32;
    let (unstuffed, stuffable) = if extended { (67 + 8 * n, 54 + 8 * n) } else { (47 + 8 * n, 34 + 8 * n) };
    let worst = unstuffed + (stuffable - 1) / 4;
    FrameBits { nominal_worst: worst, nominal_unstuffed: unstuffed, data_worst: 0, data_unstuffed: 0 }
}

/// A CAN FD frame with `n` bytes (a valid FD length), bit rate switched if `brs`.
pub fn fd_frame_bits(n: usize, extended: bool, brs: bool) -> FrameBits {
    let n = n as u32;
    // SOF, id, (SRR, IDE, id ext,) RRS, IDE/FDF, res, BRS
    let arbitration = if extended { 36 } else { 17 };
    let crc = if n > 16 { 21 } else { 17 };
    let stuff_count = 4;
    // Fixed stuff bits: one before the stuff count and one after every four bits of it and the CRC.
    let fixed_stuff = 1 + (stuff_count + crc) / 4;
    let data_phase = 1 + 4 + 8 * n + stuff_count + crc + fixed_stuff + 1; // ESI, DLC, data, SC, CRC, FSB, CRC delimiter
    let tail = 1 + 1 + 7 + 3; // ACK slot, ACK delimiter, EOF, IFS
    // Dynamic stuffing up to the stuff count: one bit per four, split by phase.
    let dynamic_total = (arbitration + 1 + 4 + 8 * n - 1) / 4;
    let dynamic_arbitration = (arbitration - 1) / 4;
    let dynamic_data = dynamic_total - dynamic_arbitration;
    let nominal_unstuffed = arbitration + tail;
    let nominal_worst = nominal_unstuffed + dynamic_arbitration;
    let data_unstuffed = data_phase;
    let data_worst = data_phase + dynamic_data;
    if brs {
        FrameBits { nominal_worst, nominal_unstuffed, data_worst, data_unstuffed }
    } else {
        FrameBits { nominal_worst: nominal_worst + data_worst, nominal_unstuffed: nominal_unstuffed + data_unstuffed, data_worst: 0, data_unstuffed: 0 }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct CycleFrame {
    pub name: String,
    pub bytes: usize,
    pub count: usize,
    pub worst_bits: u32,
    pub unstuffed_bits: u32,
}

#[derive(Debug, Clone, Serialize)]
pub struct BusLoad {
    pub bitrate: f64,
    pub data_bitrate: Option<f64>,
    pub rate_hz: f64,
    pub drives: usize,
    pub frames: Vec<CycleFrame>,
    pub cycle_worst_us: f64,
    pub cycle_unstuffed_us: f64,
    pub period_us: f64,
    pub load_worst_percent: f64,
    pub load_unstuffed_percent: f64,
    pub fits: bool,
    /// What would fit when the cycle does not (empty when it does).
    pub suggestions: Vec<String>,
}

/// One control cycle: SYNC, then per drive an RPDO1 and a TPDO1 (TPDO2 is sent on change only).
/// With `data_bitrate`, the PDOs are CAN FD frames with bit rate switch (SYNC stays classic).
pub fn cycle_load(layout: &PdoLayout, drives: usize, bitrate: f64, data_bitrate: Option<f64>, rate_hz: f64) -> BusLoad {
    let pdo_bits = |n: usize| match data_bitrate {
        // FD needs a valid FD length: round up.
        Some(_) => fd_frame_bits(crate::frame::FD_LENGTHS.iter().copied().find(|l| *l >= n).unwrap_or(64), false, true),
        None => classic_frame_bits(n, false),
    };
    let dr = data_bitrate.unwrap_or(bitrate);
    let mut worst = 0.0;
    let mut unstuffed = 0.0;
    let mut frames = Vec::new();
    // The cyclic frames of the one frame table: SYNC once, the PDOs once per drive.
    for kind in crate::cob::FRAMES.iter().filter(|k| k.cyclic) {
        let (bytes, count, bits) = match kind.function {
            crate::cob::Function::Rpdo1 => (layout.rpdo1_len, drives, pdo_bits(layout.rpdo1_len)),
            crate::cob::Function::Tpdo1 => (layout.tpdo1_len, drives, pdo_bits(layout.tpdo1_len)),
            _ => (0, 1, classic_frame_bits(0, false)),
        };
        let name = kind.name;
        worst += count as f64 * bits.seconds(bitrate, dr, true);
        unstuffed += count as f64 * bits.seconds(bitrate, dr, false);
        frames.push(CycleFrame { name: name.into(), bytes, count, worst_bits: bits.worst(), unstuffed_bits: bits.unstuffed() });
    }
    let period = 1.0 / rate_hz;
    let fits = worst <= period;
    let mut suggestions = Vec::new();
    if !fits {
        suggestions.push(format!("a lower rate: at most {:.0} Hz fits this bus (worst case)", (1.0 / worst).floor()));
        if data_bitrate.is_none() {
            let fd = cycle_load(layout, drives, bitrate, Some(5.0 * bitrate), rate_hz);
            suggestions.push(format!(
                "CAN FD with a {:.0} Mbit/s data phase: {:.0} µs worst case per cycle ({})",
                5.0 * bitrate / 1e6,
                fd.cycle_worst_us,
                if fd.fits { "fits" } else { "does not fit" }
            ));
        }
        let half = drives.div_ceil(2);
        let two = cycle_load(layout, half, bitrate, data_bitrate, rate_hz);
        suggestions.push(format!(
            "two buses of {half} drives each: {:.0} µs worst case per cycle on each ({})",
            two.cycle_worst_us,
            if two.fits { "fits" } else { "does not fit" }
        ));
    }
    BusLoad {
        bitrate,
        data_bitrate,
        rate_hz,
        drives,
        frames,
        cycle_worst_us: worst * 1e6,
        cycle_unstuffed_us: unstuffed * 1e6,
        period_us: period * 1e6,
        load_worst_percent: worst / period * 100.0,
        load_unstuffed_percent: unstuffed / period * 100.0,
        fits,
        suggestions,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canopen::PdoMapping;

    #[test]
    fn classic_frame_lengths_match_linux_can_length_h() {
        assert_eq!(classic_frame_bits(8, false).worst(), 135);
        assert_eq!(classic_frame_bits(8, false).unstuffed(), 111);
        for n in 0..=8 {
            assert_eq!(classic_frame_bits(n, false).worst(), 55 + 10 * n as u32);
            assert_eq!(classic_frame_bits(n, true).worst(), 80 + 10 * n as u32);
            assert_eq!(classic_frame_bits(n, false).unstuffed(), 47 + 8 * n as u32);
        }
    }

    #[test]
    fn default_mapping_at_1khz_does_not_fit_1_mbit_classic_but_fits_fd() {
        let layout = PdoMapping::default().layout().unwrap();
        let classic = cycle_load(&layout, 6, 1e6, None, 1000.0);
        // SYNC 55 + 6 × (4-byte RPDO 95 + 8-byte TPDO 135) = 1435 bit times.
        assert!((classic.cycle_worst_us - 1435.0).abs() < 1e-9, "{}", classic.cycle_worst_us);
        assert!(!classic.fits && classic.load_worst_percent > 100.0);
        assert!(classic.suggestions.iter().any(|s| s.contains("CAN FD") && s.contains("(fits)")), "{:?}", classic.suggestions);
        let fd = cycle_load(&layout, 6, 1e6, Some(5e6), 1000.0);
        assert!(fd.fits && fd.cycle_worst_us > 600.0 && fd.cycle_worst_us < 720.0, "{}", fd.cycle_worst_us);
        // FD frames are never shorter than the same payload at the nominal rate without BRS... but
        // without BRS an FD frame is longer than a classic one (bigger CRC).
        assert!(fd_frame_bits(8, false, false).worst() > classic_frame_bits(8, false).worst());
    }
}
