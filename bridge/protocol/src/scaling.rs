//! Fixed-point scaling of the cyclic PDO values (CiA 402 units), in one place so that the drives,
//! the controller and the offline simulation quantise identically.
//!
//! - position actual value 0x6064: int32 increments (the emulated drive: 0.1 µm each)
//! - velocity actual value 0x606C: int32 increments per second
//! - target torque 0x6071: int16 per mille of the rated torque 0x6076: for a linear drive a
//!   force (N), for a rotary drive behind a screw a torque (mNm) that the screw turns into force
//!
//! Every factor is per drive (a bus configuration file gives them); `polarity` −1 is a drive
//! whose positive direction shortens the leg.

/// Default position factor: 0.1 µm per increment.
pub const DEFAULT_POSITION_M_PER_INCREMENT: f64 = 1e-7;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PdoScaling {
    pub position_m_per_increment: f64,
    pub velocity_m_s_per_increment: f64,
    /// The leg force at 1000 ‰ of the drive's rated torque (N).
    pub rated_force_n: f64,
    /// +1, or −1 where the drive counts the other way.
    pub polarity: f64,
}

impl PdoScaling {
    /// A linear drive: positions and velocities in the same increments, force in ‰ of `rated_force_n`.
    pub fn new(position_m_per_increment: f64, rated_force_n: f64) -> PdoScaling {
        PdoScaling { position_m_per_increment, velocity_m_s_per_increment: position_m_per_increment, rated_force_n, polarity: 1.0 }
    }

    /// A rotary drive behind a screw: `increments_per_rev` per motor revolution, `lead_m` of leg
    /// travel per revolution, torque in ‰ of `rated_torque_nm` turned into leg force with
    /// `efficiency`: F = 2π·η·T / lead.
    pub fn rotary(increments_per_rev: f64, lead_m: f64, rated_torque_nm: f64, efficiency: f64) -> PdoScaling {
        let per_increment = lead_m / increments_per_rev;
        PdoScaling { position_m_per_increment: per_increment, velocity_m_s_per_increment: per_increment, rated_force_n: 2.0 * std::f64::consts::PI * efficiency * rated_torque_nm / lead_m, polarity: 1.0 }
    }

    pub fn for_rig(rig: &crate::Rig) -> PdoScaling {
        PdoScaling::new(DEFAULT_POSITION_M_PER_INCREMENT, rig.rated_force_n)
    }

    /// Position (m) → increments, saturating at the int32 range.
    pub fn encode_position(&self, metres: f64) -> i32 {
        saturate_i32(self.polarity * metres / self.position_m_per_increment)
    }
    pub fn decode_position(&self, increments: i32) -> f64 {
        self.polarity * increments as f64 * self.position_m_per_increment
    }
    pub fn encode_velocity(&self, metres_per_s: f64) -> i32 {
        saturate_i32(self.polarity * metres_per_s / self.velocity_m_s_per_increment)
    }
    pub fn decode_velocity(&self, increments_per_s: i32) -> f64 {
        self.polarity * increments_per_s as f64 * self.velocity_m_s_per_increment
    }
    /// Force (N) → per mille of the rated force, saturating at the int16 range.
    pub fn encode_force(&self, newtons: f64) -> i16 {
        let v = (self.polarity * newtons / self.rated_force_n * 1000.0).round();
        if v.is_nan() {
            0
        } else {
            v.clamp(i16::MIN as f64, i16::MAX as f64) as i16
        }
    }
    pub fn decode_force(&self, per_mille: i16) -> f64 {
        self.polarity * per_mille as f64 * self.rated_force_n / 1000.0
    }

    pub fn quantise_position(&self, m: f64) -> f64 {
        self.decode_position(self.encode_position(m))
    }
    pub fn quantise_velocity(&self, v: f64) -> f64 {
        self.decode_velocity(self.encode_velocity(v))
    }
    pub fn quantise_force(&self, f: f64) -> f64 {
        self.decode_force(self.encode_force(f))
    }
}

fn saturate_i32(v: f64) -> i32 {
    let r = v.round();
    if r.is_nan() {
        0
    } else {
        r.clamp(i32::MIN as f64, i32::MAX as f64) as i32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_within_half_an_increment_and_saturating() {
        let s = PdoScaling::new(1e-7, 10_000.0);
        for x in [0.0, 0.25474712, -0.4999, 1.2] {
            assert!((s.quantise_position(x) - x).abs() <= 0.5e-7 + 1e-15);
        }
        assert_eq!(s.encode_force(3943.6), 394);
        assert_eq!(s.decode_force(394), 3940.0);
        assert_eq!(s.encode_force(1e9), i16::MAX);
        assert_eq!(s.encode_force(f64::NAN), 0);
        assert_eq!(s.encode_position(1e6), i32::MAX);
    }

    /// The worked example of docs/bus.md: 2^17 increments per revolution, a 10 mm lead, 2500 mNm
    /// rated, 90 % efficient — from first principles, F·lead = 2π·η·T (work per revolution).
    #[test]
    fn a_rotary_drive_behind_a_screw_scales_by_its_lead_and_efficiency() {
        let s = PdoScaling::rotary(131_072.0, 0.01, 2.5, 0.9);
        assert!((1.0 / s.position_m_per_increment - 13_107_200.0).abs() < 1e-6, "increments per metre");
        let force_at_rated = 2.0 * std::f64::consts::PI * 0.9 * 2.5 / 0.01;
        assert!((s.decode_force(1000) - force_at_rated).abs() < 1e-9 && (force_at_rated - 1413.7).abs() < 0.1);
        assert_eq!(s.encode_force(3580.5), 2533, "the paper's holding force, in ‰ of 2.5 Nm");
        let reversed = PdoScaling { polarity: -1.0, ..s };
        assert_eq!(reversed.encode_position(0.1), -1_310_720);
        assert!((reversed.decode_position(-1_310_720) - 0.1).abs() < 1e-12);
        assert_eq!(reversed.encode_force(1413.7), -1000);
    }
}
