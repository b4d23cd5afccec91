//! The plant on the bus clock: carried to the instants frames act at, kept current while the
//! drives' thread is idle, and the forces the legs carry meanwhile.

use bridge::transport::Transport;
use nalgebra::Vector6;

use super::{Emulator, EmulatorError, LatchAt, PLANT_LEAD};

impl Emulator {
    /// The instant something acts on the plant that reached the drives at `at_ns`: then, or
    /// where the plant already is if it was carried past (a catch-up).
    pub(super) fn acting_instant_ns(&self, at_ns: u64) -> u64 {
        at_ns.max(self.plant_ns())
    }

    /// Forces the legs carry now: commands of drives in Operation enabled; braked legs zero.
    pub(super) fn applied_forces(&self) -> Vector6<f64> {
        let mut f = Vector6::zeros();
        for (i, d) in self.drives.iter().enumerate().take(6) {
            if d.state.applies_force() {
                f[i] = self.plant.applied_force(d.pdo.command_n);
            }
        }
        f
    }

    /// Advances the plant by `dt` with the forces the legs carry now.
    pub(super) fn advance_plant_by(&mut self, dt: f64) -> Result<(), EmulatorError> {
        if dt > 0.0 {
            let f = self.applied_forces();
            self.plant.advance(&f, dt)?;
            self.clock.plant_time += dt;
        }
        Ok(())
    }

    /// Real time: bring the plant to the bus clock's `to_ns`. A drive whose SYNC or command goes
    /// stale on the way reacts at that instant (its abort connection option, 0x6007), as a drive
    /// with its own clock would, however late this thread got here: a host stall that held the
    /// emulator cannot keep a stale force on the plant.
    pub(super) fn catch_up_to(&mut self, t: &mut dyn Transport, to_ns: u64) -> Result<(), EmulatorError> {
        if self.cfg.lockstep {
            return Ok(());
        }
        // Latching at handling instants, a drive judges staleness only when nothing is queued
        // (`check_watchdogs`), as it did before: its own lateness would otherwise trip it.
        if self.cfg.latch_at == LatchAt::Stamp {
            self.react_to_connection_losses(t, to_ns)?;
        }
        self.advance_plant_to(to_ns)
    }

    /// Real time, nothing queued at `idle_at_ns`: the plant is carried towards it in whole
    /// integrator steps while the drives' thread has nothing else to do. The next frame then
    /// finds the plant less than a step behind: a SYNC's latch and TPDO1s follow the SYNC at
    /// once (not after a period's integration on its round trip), and the first frame after a
    /// quiet spell (the boot's seconds of SDO traffic) does not integrate the spell whole
    /// (seen: 15 ms holding the drives' thread, the first cycles' feedback missed).
    pub(crate) fn keep_plant_current(&mut self, t: &mut dyn Transport, idle_at_ns: u64) -> Result<(), EmulatorError> {
        if self.cfg.lockstep {
            return Ok(());
        }
        let step_ns = self.step_ns();
        let plant_ns = self.plant_ns();
        let steps = idle_at_ns.saturating_sub(plant_ns) / step_ns;
        if steps == 0 {
            return Ok(());
        }
        self.catch_up_to(t, plant_ns + steps * step_ns)
    }

    /// The integrator's step on the bus clock (ns, at least 1).
    pub(super) fn step_ns(&self) -> u64 {
        (self.cfg.integrator_step_s * 1e9).max(1.0) as u64
    }

    /// The bus clock's instant the plant has been carried to.
    pub(super) fn plant_ns(&self) -> u64 {
        self.clock.origin_ns + (self.clock.plant_time * 1e9).round() as u64
    }

    /// Real time with a drive enabled: when the drives' loop wakes to carry the plant up to
    /// `PLANT_LEAD` before the next SYNC is due (None: no such wake-up).
    pub(crate) fn plant_lead_due_ns(&self) -> Option<u64> {
        if self.cfg.lockstep || self.sync.syncs == 0 || !self.drives.iter().any(|d| d.state.applies_force()) {
            return None;
        }
        let last_sync_ns = self.drives.iter().map(|d| d.sync.last_sync_ns).max()?;
        let due = (last_sync_ns + (self.sync.period_s * 1e9) as u64).checked_sub(PLANT_LEAD.as_nanos() as u64)?;
        (self.plant_ns() + self.step_ns() <= due).then_some(due)
    }

    pub(super) fn advance_plant_to(&mut self, to_ns: u64) -> Result<(), EmulatorError> {
        let t = to_ns.saturating_sub(self.clock.origin_ns) as f64 * 1e-9;
        if t < self.clock.plant_time {
            // Carried past this instant already (a catch-up to a later one): it acts now.
            self.report.stamp_lag.behind_plant += 1;
            self.report.stamp_lag.max_behind_plant_us = self.report.stamp_lag.max_behind_plant_us.max((self.clock.plant_time - t) * 1e6);
        }
        self.advance_plant_by(t - self.clock.plant_time)
    }
}
