//! The cyclic PDOs: RPDO1 (controlword and target torque: the command, on arrival or at the
//! SYNC), TPDO2 (the statusword on change), and the lockstep step ahead.

use bridge::canopen::{object, Message, NmtState};
use bridge::cia402::{self, State};
use bridge::transport::Transport;

use super::cia402_drive::Drive;
use super::{Emulator, EmulatorError};
use crate::emcy_code;

impl Emulator {
    /// TPDO2 on change (and, from `send_heartbeats`, on its 100 ms event timer, so a lost
    /// status frame is repeated).
    pub(super) fn send_status_changes(&mut self, t: &mut dyn Transport) -> Result<(), EmulatorError> {
        for i in 0..self.drives.len() {
            let d = &self.drives[i];
            let sw = d.statusword();
            if d.nmt == NmtState::Operational && d.pdo.sent_statusword != Some(sw) {
                let node = d.node;
                if let Some(pdos) = &self.drives[i].pdo.layout {
                    t.send(&pdos.encode(&Message::Status { node, statusword: sw }))?;
                }
                self.drives[i].pdo.sent_statusword = Some(sw);
            }
        }
        Ok(())
    }

    /// An RPDO1 that reached the drive at `at_ns`.
    pub(super) fn on_command(&mut self, t: &mut dyn Transport, leg: usize, cw: u16, torque: i16, at_ns: u64) -> Result<(), EmulatorError> {
        if self.drives[leg].nmt != NmtState::Operational {
            return Ok(());
        }
        self.report.commands += 1;
        if !self.cfg.lockstep && self.drives[leg].state.applies_force() {
            let gap_us = at_ns.saturating_sub(self.drives[leg].pdo.last_command_ns) as f64 * 1e-3;
            self.report.max_command_gap_us = self.report.max_command_gap_us.max(gap_us);
        }
        self.drives[leg].pdo.cyclic_command_since_sync = cw & 0x8F == cia402::command::ENABLE_OPERATION && cw & crate::dictionary::HALT_BIT == 0;
        if self.drives[leg].pdo.commands_at_sync {
            // The latest one before the SYNC is the one that acts. Its staleness is judged to here.
            self.catch_up_to(t, at_ns)?;
            self.drives[leg].pdo.pending_command = Some((cw, torque));
            self.drives[leg].pdo.last_command_ns = at_ns;
        } else {
            self.actuate(t, leg, cw, torque, at_ns)?;
        }
        self.step_ahead_in_lockstep(t, at_ns)
    }

    /// Lockstep: once all six drives in Operation enabled have their command for the period to
    /// the next SYNC (in effect on arrival, or held for the SYNC when RPDO1 is synchronous), the
    /// forces over that period are known, so the plant is carried over it now, while the
    /// controller finishes its cycle, rather than after the SYNC: the same forces over the same
    /// period (the same trace, to the bit), with the plant's step off the SYNC's round trip.
    /// Only cyclic commands (Enable operation, no halt) step ahead; a further command before the
    /// same SYNC (the safe stop's) then acts from that SYNC on.
    pub(super) fn step_ahead_in_lockstep(&mut self, t: &mut dyn Transport, at_ns: u64) -> Result<(), EmulatorError> {
        let ready = |d: &Drive| d.state == State::OperationEnabled && d.pdo.cyclic_command_since_sync && (!d.pdo.commands_at_sync || d.pdo.pending_command.is_some());
        if !self.cfg.lockstep || self.sync.stepped_ahead || self.sync.syncs == 0 || self.drives.len() < 6 || !self.drives[..6].iter().all(ready) {
            return Ok(());
        }
        for leg in 0..6 {
            if let Some((cw, torque)) = self.drives[leg].pdo.pending_command.take() {
                self.actuate(t, leg, cw, torque, at_ns)?;
            }
        }
        self.advance_plant_by(self.sync.period_s)?;
        self.sync.stepped_ahead = true;
        self.report.periods_stepped_ahead += 1;
        Ok(())
    }

    /// A command takes effect at `at_ns`: the controlword's transition, the force from then on.
    pub(super) fn actuate(&mut self, t: &mut dyn Transport, leg: usize, cw: u16, torque: i16, at_ns: u64) -> Result<(), EmulatorError> {
        self.catch_up_to(t, at_ns)?;
        let acted_ns = self.acting_instant_ns(at_ns);
        let now = at_ns;
        let d = &mut self.drives[leg];
        d.apply_controlword(cw, now);
        d.pdo.last_command_ns = now;
        if d.state.applies_force() {
            self.report.ever_enabled.resize(self.cfg.bus.nodes.len(), false);
            self.report.ever_enabled[leg] = true;
        }
        d.pdo.command_n = self.plant.scaling.decode_force(torque);
        if !self.cfg.lockstep && self.instruments.timing_current && d.state.applies_force() {
            if let Some(row) = self.instruments.timing.last_mut() {
                row.actuation_ns[leg].get_or_insert(acted_ns);
            }
        }
        // The limit is the drive's own (0x6072, ‰ of the rated force 0x6076), as a controller set it.
        let rated_n = d.od.get(object::MOTOR_RATED_TORQUE, 0).map_or(self.cfg.rig.rated_force_n, |v| v as f64);
        let max_n = d.od.get(object::MAX_TORQUE, 0).map_or(self.cfg.rig.max_force_n, |pm| pm as f64 * rated_n / 1000.0);
        if d.state.applies_force() && d.pdo.command_n.abs() > max_n {
            d.pdo.over_force_periods += 1;
        } else {
            d.pdo.over_force_periods = 0;
        }
        if d.pdo.over_force_periods > self.cfg.watchdog_periods {
            return self.fault(t, leg, emcy_code::OVER_FORCE, now);
        }
        d.od.set(object::TARGET_TORQUE, 0, torque as u16 as u32);
        let enabled = d.state.applies_force();
        self.plant.set_brake(leg, !enabled)?;
        self.send_status_changes(t)
    }
}
