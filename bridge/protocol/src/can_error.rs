//! SocketCAN's error frames (linux/can/error.h) as this project reads them: the class bits in the
//! identifier, the controller's state in data[1] of a controller-problem frame.

use crate::frame::Frame;

/// Class bits of an error frame's identifier.
pub const CRTL: u32 = 0x0004;
pub const BUSOFF: u32 = 0x0040;
pub const RESTARTED: u32 = 0x0100;

/// data[1] of a controller-problem (CRTL) error frame.
pub mod crtl {
    /// The receiver's FIFO overflowed: frames were lost before software could read them.
    pub const RX_OVERFLOW: u8 = 0x01;
    pub const TX_OVERFLOW: u8 = 0x02;
    pub const RX_WARNING: u8 = 0x04;
    pub const TX_WARNING: u8 = 0x08;
    pub const RX_PASSIVE: u8 = 0x10;
    pub const TX_PASSIVE: u8 = 0x20;
    /// Back to error active (after a warning or passive state).
    pub const ACTIVE: u8 = 0x40;
}

/// What an error frame says about the interface's fault-confinement state (ISO 11898-1), if it
/// says anything: bus-off, error passive (a count ≥ 128), warning (≥ 96), or error active again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControllerState {
    Active,
    Warning,
    Passive,
    BusOff,
}

impl ControllerState {
    pub fn of(frame: &Frame) -> Option<ControllerState> {
        if !frame.error {
            return None;
        }
        if frame.id & BUSOFF != 0 {
            return Some(ControllerState::BusOff);
        }
        if frame.id & CRTL == 0 || frame.len() < 2 {
            return None;
        }
        let status = frame.data()[1];
        Some(if status & (crtl::RX_PASSIVE | crtl::TX_PASSIVE) != 0 {
            ControllerState::Passive
        } else if status & (crtl::RX_WARNING | crtl::TX_WARNING) != 0 {
            ControllerState::Warning
        } else if status & crtl::ACTIVE != 0 {
            ControllerState::Active
        } else {
            return None;
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_frames_name_the_controller_state() {
        let crtl_frame = |status: u8| Frame::error_frame(CRTL, &[0, status, 0, 0, 0, 0, 0, 0]);
        assert_eq!(ControllerState::of(&crtl_frame(crtl::TX_PASSIVE)), Some(ControllerState::Passive));
        assert_eq!(ControllerState::of(&crtl_frame(crtl::RX_PASSIVE | crtl::TX_WARNING)), Some(ControllerState::Passive));
        assert_eq!(ControllerState::of(&crtl_frame(crtl::TX_WARNING)), Some(ControllerState::Warning));
        assert_eq!(ControllerState::of(&crtl_frame(crtl::ACTIVE)), Some(ControllerState::Active));
        assert_eq!(ControllerState::of(&crtl_frame(0)), None);
        assert_eq!(ControllerState::of(&Frame::error_frame(BUSOFF | CRTL, &[0; 8])), Some(ControllerState::BusOff));
        // A protocol violation frame (class 0x08) says nothing about the state; nor does a data frame.
        assert_eq!(ControllerState::of(&Frame::error_frame(0x08, &[0; 8])), None);
        assert_eq!(ControllerState::of(&Frame::standard(CRTL as u16, &[0, crtl::TX_PASSIVE])), None);
        // Too short to carry data[1].
        assert_eq!(ControllerState::of(&Frame::error_frame(CRTL, &[0])), None);
    }
}
