//! The drives' watchdogs: a stale SYNC or command (connection loss, each at the instant it went
//! stale), the SYNC alarm, the heartbeat consumer, and how often they are judged.

use std::time::Duration;

use bridge::canopen::{object, Message, NmtState};
use bridge::cia402::State;
use bridge::transport::Transport;

use super::cia402_drive::Drive;
use super::report::FaultRecord;
use super::{Emulator, EmulatorError};
use crate::emcy_code;

impl Emulator {
    /// Every connection loss before `before_ns`, each at its instant (the plant carried there).
    pub(super) fn react_to_connection_losses(&mut self, t: &mut dyn Transport, before_ns: u64) -> Result<(), EmulatorError> {
        while let Some((at_ns, leg, code)) = self.first_connection_loss(before_ns) {
            self.advance_plant_to(at_ns)?;
            self.connection_lost(t, leg, code, at_ns)?;
        }
        Ok(())
    }

    /// A drive's stale-command and stale-SYNC limits (ns): the RPDO1 event timer 0x1400:05 when
    /// set, otherwise `watchdog_periods` periods; the SYNC's `watchdog_periods` (or sync-alarm's).
    pub(super) fn stale_limits_ns(&self, d: &Drive) -> (u64, u64) {
        let periods = (self.sync.period_s * self.cfg.watchdog_periods as f64 * 1e9) as u64;
        let sync = match d.quirks.sync_alarm_periods {
            Some(p) => periods.min((self.sync.period_s * p as f64 * 1e9) as u64),
            None => periods,
        };
        let command = match d.od.get(object::RPDO1_COMMUNICATION, object::PDO_EVENT_TIMER).unwrap_or(0) {
            0 => periods,
            ms => ms as u64 * 1_000_000,
        };
        (command, sync)
    }

    /// The earliest instant before `to_ns` at which an enabled drive's SYNC or command goes
    /// stale, if its abort connection option says to act on it.
    pub(super) fn first_connection_loss(&self, to_ns: u64) -> Option<(u64, usize, u16)> {
        let mut first: Option<(u64, usize, u16)> = None;
        for (leg, d) in self.drives.iter().enumerate().take(6) {
            if d.nmt != NmtState::Operational || !d.state.applies_force() || d.abort_connection_option() == 0 {
                continue;
            }
            let (command_ns, sync_ns) = self.stale_limits_ns(d);
            for (at, code) in [(d.sync.last_sync_ns + sync_ns, emcy_code::SYNC_TIMEOUT), (d.pdo.last_command_ns + command_ns, emcy_code::RPDO_TIMEOUT)] {
                if at < to_ns && first.is_none_or(|(f, _, _)| at < f) {
                    first = Some((at, leg, code));
                }
            }
        }
        first
    }

    /// A drive lost its SYNC or its commands at `at_ns` (the plant is there): it does what its
    /// abort connection option code 0x6007 says (1 fault, 2 disable voltage, 3 quick stop) and
    /// says why by EMCY. The leg comes to rest by its holding brake in each case.
    pub(super) fn connection_lost(&mut self, t: &mut dyn Transport, leg: usize, code: u16, at_ns: u64) -> Result<(), EmulatorError> {
        self.report.connection_aborts += 1;
        match self.drives[leg].abort_connection_option() {
            1 => return self.fault(t, leg, code, at_ns),
            2 => self.drives[leg].state = State::SwitchOnDisabled,
            _ => self.drives[leg].quick_stop(at_ns),
        }
        self.drives[leg].sync_objects();
        self.plant.set_brake(leg, true)?;
        self.report.fault_log.push(FaultRecord { leg, at_ns, code, since_last_sync: Duration::from_nanos(at_ns.saturating_sub(self.drives[leg].sync.last_sync_ns)), held_for: self.watchdog.held });
        let node = self.drives[leg].node;
        self.send(t, Message::Emcy { node, code, register: 0x11, vendor: [0; 5] })?;
        self.send_status_changes(t)
    }

    /// How often the watchdogs are judged: every quarter period while a drive is enabled.
    pub(super) fn judge_every_ns(&self) -> u64 {
        if self.drives.iter().any(|d| d.state.applies_force() || (d.quirks.sync_alarm_periods.is_some() && d.nmt == NmtState::Operational) || d.life_time_ns().is_some()) {
            (self.sync.period_s / 4.0 * 1e9) as u64
        } else {
            20_000_000
        }
    }

    /// Watchdogs of drives in Operation enabled: SYNC and RPDO1 within N periods, the consumer
    /// heartbeat within its time. A tripped watchdog faults the drive (brake, EMCY).
    pub(super) fn check_watchdogs(&mut self, t: &mut dyn Transport) -> Result<(), EmulatorError> {
        if self.cfg.lockstep {
            return Ok(());
        }
        let now = t.now_ns();
        for leg in 0..self.drives.len().min(6) {
            if self.judge_life_guarding(t, leg, now)? {
                continue;
            }
            let d = &self.drives[leg];
            // sync-alarm: an operational drive watches the SYNC in every state but Fault.
            if let Some(periods) = d.quirks.sync_alarm_periods {
                let alarm_ns = (self.sync.period_s * periods as f64 * 1e9) as u64;
                if d.nmt == NmtState::Operational && !matches!(d.state, State::Fault | State::FaultReactionActive) && !d.state.applies_force() && now.saturating_sub(d.sync.last_sync_ns) > alarm_ns {
                    self.catch_up_to(t, now)?;
                    self.fault(t, leg, emcy_code::SYNC_TIMEOUT, now)?;
                    continue;
                }
            }
            if d.nmt != NmtState::Operational || !d.state.applies_force() {
                continue;
            }
            if let Some((_, ms)) = d.consumer() {
                let since = d.heartbeat_consumer.last_heard_ns.map_or(0, |h| now.saturating_sub(h));
                if since > ms * 1_000_000 {
                    self.catch_up_to(t, now)?;
                    self.fault(t, leg, emcy_code::HEARTBEAT_LOST, now)?;
                }
            }
        }
        // A stale SYNC or command: each drive reacts at the instant it went stale. The plant is
        // not carried to now: a frame stamped since the last empty read still acts at its stamp.
        if !self.cfg.lockstep {
            self.react_to_connection_losses(t, now)?;
        }
        self.send_status_changes(t)
    }
}
