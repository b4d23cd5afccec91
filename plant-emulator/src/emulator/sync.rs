//! SYNC (CiA 301): the counter check (0x1019), the latch of every drive's feedback at the
//! SYNC's instant and the TPDO1 burst, synchronous commands taking effect, the lockstep period.

use bridge::canopen::{object, Message, NmtState};
use bridge::loop_timing::DriveSyncTiming;
use bridge::transport::Transport;

use super::{Emulator, EmulatorError};
use crate::emcy_code;

impl Emulator {
    /// CiA 301 0x1019: a drive that expects a counter checks it follows the last one (1 after
    /// the overflow value); a SYNC of the wrong length is an EMCY 0x8240, once per drive until
    /// SYNCs are right again.
    pub(super) fn check_sync_counter(&mut self, t: &mut dyn Transport, counter: Option<u8>, heard: u64) -> Result<(), EmulatorError> {
        for i in 0..self.drives.len() {
            if heard >> i.min(63) & 1 == 0 || self.drives[i].nmt != NmtState::Operational {
                continue;
            }
            let overflow = self.drives[i].od.get(object::SYNC_COUNTER_OVERFLOW, 0).unwrap_or(0) as u8;
            match (overflow, counter) {
                (0, None) => self.drives[i].sync.length_wrong = false,
                (0, Some(_)) | (_, None) => {
                    self.report.sync_length_errors += 1;
                    if !self.drives[i].sync.length_wrong {
                        self.drives[i].sync.length_wrong = true;
                        let node = self.drives[i].node;
                        self.send(t, Message::Emcy { node, code: emcy_code::SYNC_LENGTH, register: 0x11, vendor: [0; 5] })?;
                    }
                }
                (overflow, Some(c)) => {
                    self.drives[i].sync.length_wrong = false;
                    if let Some(last) = self.drives[i].sync.last_counter {
                        let expected = if last >= overflow { 1 } else { last + 1 };
                        if c != expected {
                            self.report.sync_counter_gaps += 1;
                        }
                    }
                    self.drives[i].sync.last_counter = Some(c);
                }
            }
        }
        Ok(())
    }

    /// `heard`: the drives (bit per drive index) on the bus the SYNC came on; `at_ns`: the
    /// instant it reached them, where the plant is latched.
    pub(super) fn on_sync(&mut self, t: &mut dyn Transport, heard: u64, at_ns: u64) -> Result<(), EmulatorError> {
        // Synchronous RPDO1s take effect now. In real time the plant has been carried up to
        // this instant with the forces before (catch_up_to inside); lockstep has no time of its
        // own, so there the command acts over the period it was computed for, like on arrival.
        for leg in 0..self.drives.len().min(6) {
            if heard >> leg & 1 == 1 {
                if let Some((cw, torque)) = self.drives[leg].pdo.pending_command.take() {
                    self.actuate(t, leg, cw, torque, at_ns)?;
                }
            }
        }
        if self.cfg.lockstep {
            // Exactly one period (not a difference of times, which rounds differently), unless
            // the six commands carried the plant over it already.
            if self.sync.syncs > 0 && !std::mem::take(&mut self.sync.stepped_ahead) {
                self.advance_plant_by(self.sync.period_s)?;
            }
        } else {
            self.catch_up_to(t, at_ns)?;
            self.instruments.timing_current = self.instruments.timing.len() < self.instruments.timing.capacity();
            if self.instruments.timing_current {
                self.instruments.timing.push(DriveSyncTiming { latch_ns: self.acting_instant_ns(at_ns), actuation_ns: [None; 6] });
            } else if self.instruments.timing.capacity() > 0 {
                self.instruments.timing_dropped += 1;
            }
        }
        self.instruments.sync_phase_ns[0] = bridge::timing::now_ns();
        self.sync.syncs += 1;
        self.report.syncs += 1;
        for (i, d) in self.drives.iter_mut().enumerate() {
            if heard >> i.min(63) & 1 == 1 {
                d.sync.last_sync_ns = at_ns;
                d.pdo.cyclic_command_since_sync = false;
            }
        }
        self.check_limits(t, at_ns)?;
        let m = self.plant.measure()?;
        let s = self.plant.scaling;
        // The TPDO1 of every operational drive as one burst (one sendmmsg on the UDP bus).
        let mut burst = [bridge::frame::Frame::standard(0, &[]); 6];
        let mut n = 0;
        for i in 0..self.drives.len().min(6) {
            if self.drives[i].nmt == NmtState::Operational && heard >> i & 1 == 1 {
                let node = self.drives[i].node;
                if let Some(pdos) = &self.drives[i].pdo.layout {
                    burst[n] = pdos.encode(&Message::Feedback { node, position: s.encode_position(m.q[i]), velocity: s.encode_velocity(m.qd[i]) });
                    n += 1;
                }
            }
        }
        self.instruments.sync_phase_ns[1] = bridge::timing::now_ns();
        t.send_all(&burst[..n])?;
        self.instruments.sync_phase_ns[2] = bridge::timing::now_ns();
        self.publish_ground_truth();
        self.instruments.sync_phase_ns[3] = bridge::timing::now_ns();
        self.send_status_changes(t)
    }
}
