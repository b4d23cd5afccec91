//! What the drives record of themselves, apart from what they do: stamp lags, the longest SYNC
//! and command handlings, each SYNC's latch and actuation instants (the replay's input), the
//! plant's ground truth, its telemetry.

use bridge::loop_timing::DriveSyncTiming;
use bridge::telemetry::{PlantSample, TelemetryPublisher};
use bridge::transport::Transport;

use super::{Emulator, EmulatorError};

impl Emulator {
    /// Record the timing of up to `max_syncs` SYNCs in real time (room reserved now).
    pub fn record_timing(mut self, max_syncs: usize) -> Emulator {
        self.instruments.timing = Vec::with_capacity(max_syncs);
        self
    }

    /// The SYNCs recorded so far (`record_timing`).
    pub fn timing(&self) -> &[DriveSyncTiming] {
        &self.instruments.timing
    }

    /// Keep the plant's ground truth at up to `max_syncs` SYNCs (room reserved now).
    pub fn record_ground_truth(mut self, max_syncs: usize) -> Emulator {
        self.instruments.ground_truth = Vec::with_capacity(max_syncs);
        self
    }

    /// The ground truth kept so far, `(bus clock ns, sample)` (`record_ground_truth`).
    pub fn ground_truth(&self) -> &[(u64, PlantSample)] {
        &self.instruments.ground_truth
    }

    /// Publish the plant's ground truth at every SYNC.
    pub fn with_telemetry(mut self, publisher: TelemetryPublisher<PlantSample>) -> Emulator {
        self.instruments.telemetry = Some(publisher);
        self
    }

    pub(super) fn publish_ground_truth(&mut self) {
        let keep = self.instruments.ground_truth.len() < self.instruments.ground_truth.capacity();
        if self.instruments.telemetry.is_none() && !keep {
            return;
        }
        let f = self.applied_forces();
        let mut sample = PlantSample {
            sync: self.sync.syncs,
            t_s: self.clock.plant_time,
            pose: self.plant.state.pose.into(),
            rates: self.plant.state.rates.into(),
            applied_forces: f.into(),
            delivered_forces: self.plant.delivered_forces().unwrap_or(f).into(),
            motor_strokes: self.plant.motor_strokes().map_or([f64::NAN; 6], Into::into),
            faults_total: self.report.faults as u32,
            ..PlantSample::default()
        };
        for (i, d) in self.drives.iter().enumerate().take(6) {
            sample.statuswords[i] = d.statusword();
            if self.plant.brake_engaged(i) {
                sample.brakes |= 1 << i;
            }
        }
        if keep {
            self.instruments.ground_truth.push((self.plant_ns(), sample));
        }
        if let Some(p) = self.instruments.telemetry.as_mut() {
            p.publish(&sample);
        }
    }

    /// A SYNC, measured: its stamp lag, and the longest handling's time, plant time, CPU time
    /// and phases.
    pub(super) fn on_sync_measured(&mut self, t: &mut dyn Transport, counter: Option<u8>, heard: u64, at_ns: u64, lag_ns: u64) -> Result<(), EmulatorError> {
        let (start, cpu_start, plant_before) = (bridge::timing::now_ns(), bridge::timing::thread_cpu_ns(), self.clock.plant_time);
        if !self.cfg.lockstep {
            let _ = self.instruments.stamp_lags.sync.record(lag_ns);
        }
        self.check_sync_counter(t, counter, heard)?;
        self.on_sync(t, heard, at_ns)?;
        let took_us = bridge::timing::now_ns().saturating_sub(start) as f64 * 1e-3;
        if took_us > self.report.max_sync_handling_us {
            self.report.max_sync_handling_us = took_us;
            self.report.max_sync_handling_plant_us = (self.clock.plant_time - plant_before) * 1e6;
            self.report.max_sync_handling_cpu_us = bridge::timing::thread_cpu_ns().saturating_sub(cpu_start) as f64 * 1e-3;
            let end = bridge::timing::now_ns();
            let p = self.instruments.sync_phase_ns;
            self.report.max_sync_handling_phases_us = [p[0].saturating_sub(start), p[1].saturating_sub(p[0]), p[2].saturating_sub(p[1]), p[3].saturating_sub(p[2]), end.saturating_sub(p[3])].map(|ns| ns as f64 * 1e-3);
        }
        Ok(())
    }

    /// An RPDO1 heard by drive `leg`, measured: its stamp lag, the longest handling.
    pub(super) fn on_command_measured(&mut self, t: &mut dyn Transport, leg: usize, cw: u16, torque: i16, at_ns: u64, lag_ns: u64) -> Result<(), EmulatorError> {
        if !self.cfg.lockstep {
            let _ = self.instruments.stamp_lags.rpdo.record(lag_ns);
        }
        let (start, plant_before) = (bridge::timing::now_ns(), self.clock.plant_time);
        self.on_command(t, leg, cw, torque, at_ns)?;
        let took_us = bridge::timing::now_ns().saturating_sub(start) as f64 * 1e-3;
        if took_us > self.report.max_command_handling_us {
            self.report.max_command_handling_us = took_us;
            self.report.max_command_handling_plant_us = (self.clock.plant_time - plant_before) * 1e6;
        }
        Ok(())
    }

    /// SYNCs that found no room in the timing record (`record_timing`).
    pub fn timing_dropped(&self) -> u64 {
        self.instruments.timing_dropped
    }

    /// The stamp lags' percentiles into the report.
    pub(super) fn report_stamp_lags(&mut self) {
        self.report.stamp_lag.sync = bridge::timing::percentiles_us(&self.instruments.stamp_lags.sync);
        self.report.stamp_lag.rpdo = bridge::timing::percentiles_us(&self.instruments.stamp_lags.rpdo);
    }
}
