//! Fixed-point scaling of the cyclic PDO values (CiA 402 units), in one place so that the drives,
//! the controller and the offline simulation quantise identically.
//!
//! - position actual value 0x6064: int32 increments of `position_m_per_increment` (default 0.1 µm)
//! - velocity actual value 0x606C: int32 increments per second
//! - target torque 0x6071: int16 per mille of the rated force 0x6076 (legs are linear: force)

/// Default position factor: 0.1 µm per increment.
pub const DEFAULT_POSITION_M_PER_INCREMENT: f64 = 1e-7;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PdoScaling {
    pub position_m_per_increment: f64,
    pub rated_force_n: f64,
}

impl PdoScaling {
    pub fn new(position_m_per_increment: f64, rated_force_n: f64) -> PdoScaling {
        PdoScaling { position_m_per_increment, rated_force_n }
    }

    pub fn for_rig(rig: &crate::Rig) -> PdoScaling {
        PdoScaling::new(DEFAULT_POSITION_M_PER_INCREMENT, rig.rated_force_n)
    }

    /// Position (m) → increments, saturating at the int32 range.
    pub fn encode_position(&self, metres: f64) -> i32 {
        saturate_i32(metres / self.position_m_per_increment)
    }
    pub fn decode_position(&self, increments: i32) -> f64 {
        increments as f64 * self.position_m_per_increment
    }
    pub fn encode_velocity(&self, metres_per_s: f64) -> i32 {
        saturate_i32(metres_per_s / self.position_m_per_increment)
    }
    pub fn decode_velocity(&self, increments_per_s: i32) -> f64 {
        increments_per_s as f64 * self.position_m_per_increment
    }
    /// Force (N) → per mille of the rated force, saturating at the int16 range.
    pub fn encode_force(&self, newtons: f64) -> i16 {
        let v = (newtons / self.rated_force_n * 1000.0).round();
        if v.is_nan() {
            0
        } else {
            v.clamp(i16::MIN as f64, i16::MAX as f64) as i16
        }
    }
    pub fn decode_force(&self, per_mille: i16) -> f64 {
        per_mille as f64 * self.rated_force_n / 1000.0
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
}
