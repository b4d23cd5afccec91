//! What the emulator's unit tests share: a bus whose clock the test sets, and the six drives'
//! configuration.

use std::time::Duration;

use bridge::frame::Frame;
use bridge::transport::{IdFilter, Received, Transport, TransportError};

use crate::emulator::EmulatorConfig;
use crate::quirks::{DriveProfile, Quirk};

/// A bus whose clock the test sets; it keeps what the drives send.
pub(crate) struct TestBus {
    pub(crate) now_ns: u64,
    pub(crate) sent: Vec<(u64, Frame)>,
}

impl Transport for TestBus {
    fn name(&self) -> String {
        "test".into()
    }
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        self.sent.push((self.now_ns, *frame));
        Ok(())
    }
    fn recv(&mut self, _: Duration) -> Result<Option<Received>, TransportError> {
        Ok(None)
    }
    fn set_filters(&mut self, _: &[IdFilter]) -> Result<(), TransportError> {
        Ok(())
    }
    fn now_ns(&self) -> u64 {
        self.now_ns
    }
    fn sleep_until_ns(&mut self, t_ns: u64) {
        self.now_ns = self.now_ns.max(t_ns);
    }
}

/// The six drives' configuration in these tests, every drive with `quirks`.
pub(crate) fn config(quirks: &[Quirk]) -> EmulatorConfig {
    EmulatorConfig {
        rig: bridge::Rig::paper(),
        bus: bridge::canopen::BusConfig::default_six(),
        mapping: Default::default(),
        lockstep: false,
        initial_pose: nalgebra::Vector6::new(0.1, 0.1, 2.5, 0.0, 0.0, 0.0),
        heartbeat_ms: 100,
        integrator_step_s: crate::dynamics::DEFAULT_STEP_S,
        exit_on_nmt_stop: false,
        watchdog_periods: 3,
        power_up_mapping: None,
        quirks: DriveProfile::every_drive(quirks.to_vec()),
        serials: Vec::new(),
        unconfigured: false,
        latch_at: Default::default(),
        lss_answer_seed: 0,
        actuator: None,
    }
}
