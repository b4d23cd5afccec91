//! Faults and EMCY (CiA 301): a drive's fault reaction, the stroke limits, error passive. The
//! codes are `crate::emcy_code`, which the dictionary uses too.

use std::time::Duration;

use bridge::canopen::{object, Message, NodeId};
use bridge::cia402::State;
use bridge::transport::Transport;

use super::cia402_drive::QUICK_STOP_RAMP;
use super::report::FaultRecord;
use super::{Emulator, EmulatorError};
use crate::emcy_code;

impl Emulator {
    /// `detected_ns`: when the fault was found (the plant has been brought to that instant).
    pub(super) fn fault(&mut self, t: &mut dyn Transport, leg: usize, code: u16, detected_ns: u64) -> Result<(), EmulatorError> {
        // Fault reaction (0x605E): the brake engages now (the emulated leg has no deceleration
        // ramp of its own); with a ramp option the drive shows Fault reaction active for the ramp.
        let ramp = matches!(self.drives[leg].od.get(object::FAULT_REACTION_OPTION_CODE, 0), Some(1 | 2));
        let was_faulted = self.drives[leg].state == State::Fault;
        self.drives[leg].state = self.drives[leg].state.fault();
        self.drives[leg].cia402.fault_reset_done_ns = None;
        self.drives[leg].cia402.quick_stop_done_ns = None;
        let _ = self.plant.set_brake(leg, true);
        if ramp && !was_faulted {
            self.drives[leg].cia402.fault_reaction_done_ns = Some(detected_ns + QUICK_STOP_RAMP.as_nanos() as u64);
        } else {
            self.drives[leg].state = State::Fault;
        }
        self.drives[leg].od.set(object::ERROR_REGISTER, 0, 0x01);
        self.drives[leg].od.set(object::ERROR_CODE, 0, code as u32);
        self.drives[leg].sync_objects();
        self.report.faults += 1;
        self.report.fault_log.push(FaultRecord { leg, at_ns: detected_ns, code, since_last_sync: Duration::from_nanos(detected_ns.saturating_sub(self.drives[leg].sync.last_sync_ns)), held_for: self.watchdog.held });
        let node = self.drives[leg].node;
        self.send(t, Message::Emcy { node, code, register: 0x01, vendor: [0; 5] })
    }

    /// Stroke limits and i²t at `at_ns` (where the plant is): a leg outside its stroke, or whose
    /// actuator's i²t tripped, faults its drive (brake, EMCY).
    pub(super) fn check_limits(&mut self, t: &mut dyn Transport, at_ns: u64) -> Result<(), EmulatorError> {
        let q = self.plant.legs()?.q;
        let (lo, hi) = (self.cfg.rig.stroke_min_m, self.cfg.rig.stroke_max_m);
        let overloaded = self.plant.overloaded_legs();
        for i in 0..self.drives.len().min(6) {
            if matches!(self.drives[i].state, State::Fault | State::FaultReactionActive) {
                continue;
            }
            if q[i] < lo || q[i] > hi {
                self.fault(t, i, emcy_code::STROKE_LIMIT, at_ns)?;
            } else if overloaded >> i & 1 == 1 && self.drives[i].state.applies_force() {
                self.fault(t, i, emcy_code::CONTINUOUS_OVER_CURRENT, at_ns)?;
            }
        }
        Ok(())
    }

    /// CiA 301: a node whose CAN controller went error passive says so by EMCY (error register:
    /// generic + communication); a bus-off node can say nothing.
    pub(super) fn on_error_passive(&mut self, t: &mut dyn Transport, node: u8) -> Result<(), EmulatorError> {
        match NodeId::new(node) {
            Ok(node) => self.send(t, Message::Emcy { node, code: emcy_code::CAN_ERROR_PASSIVE, register: 0x11, vendor: [0; 5] }),
            Err(_) => Ok(()),
        }
    }
}
