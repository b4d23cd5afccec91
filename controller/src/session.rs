//! One bus session with six drives, its lifecycle as a type (as ros2_control's hardware
//! components have explicit lifecycle states, not a convention):
//!
//! `BusSession::start` (wait for the nodes, identify and configure them, walk them to Switched
//! on) → `cyclic` (the one control loop on the bus) → `safe_stop` (quick stop, disable voltage,
//! NMT stop). The safe stop happens on every path out: when `start` fails half way, and when a
//! session is dropped without `safe_stop` (an error returned with `?`, a panic unwinding), so no
//! caller can forget it. Only `abandon` leaves the drives running, as a killed controller would
//! (for tests of the drives' own watchdogs).
//!
//! Every bus the controller runs on uses it: `controller run` (UDP, SocketCAN), the modelled bus
//! in virtual time, and the integration tests.

use std::sync::atomic::AtomicBool;

use bridge::bus_file::BusSetup;
use bridge::canopen::BusConfig;
use bridge::cia402::State;
use bridge::scaling::PdoScaling;
use bridge::telemetry::ControllerSample;
use bridge::transport::{Transport, TransportError};
use bridge::LEGS;

use crate::bus_port::{self, CyclicEnd, RunError, RunOptions};
use crate::control_loop::LoopOutcome;
use crate::cycle::ControlCycle;
use crate::boot::{self, StartUpError};

/// Six drives started on a transport `T` (a boxed or borrowed real bus, the modelled bus, or
/// fault injection in front of either); stopped safely however it ends.
pub struct BusSession<T: Transport> {
    /// `None` once stopped (or abandoned): the drop does nothing more.
    t: Option<T>,
    bus: BusConfig,
    scaling: [PdoScaling; LEGS],
    sync_counter_overflow: u8,
    /// SYNCs sent by the cyclic phases so far: the safe stop's SYNC counter continues from them.
    syncs_sent: u64,
    states: [State; LEGS],
    /// The guarded drives' guard times (None: the drive's heartbeat is watched).
    guard_times: [Option<std::time::Duration>; LEGS],
}

impl<T: Transport> BusSession<T> {
    /// Brings the drives of `setup` to Switched on. On failure the drives are put in the safe
    /// state before the error is returned.
    pub fn start(mut t: T, setup: &BusSetup, max_force_n: f64, period_s: f64, opts: &RunOptions) -> Result<BusSession<T>, StartUpError> {
        match boot::start_up(&mut t, setup, max_force_n, period_s, opts) {
            Ok(states) => Ok(BusSession {
                t: Some(t),
                bus: setup.bus.clone(),
                scaling: setup.scaling(),
                sync_counter_overflow: setup.sync_counter_overflow,
                syncs_sent: 0,
                states,
                guard_times: std::array::from_fn(|leg| setup.drives[leg].supervision.guard_time()),
            }),
            Err(e) => {
                // The boot stopped half way: whatever was started is stopped (errors of this
                // best-effort stop would only hide the boot's own).
                let _ = boot::shut_down(&mut t, &setup.bus, setup.sync_counter_overflow, 0);
                Err(e)
            }
        }
    }

    /// The drives' CiA 402 states when the start-up ended (all Switched on).
    pub fn states_at_start(&self) -> [State; LEGS] {
        self.states
    }

    pub fn bus(&self) -> &BusConfig {
        &self.bus
    }

    /// The cyclic phase: the one control loop on this bus, `cycles` periods or until the
    /// supervisor or `stop` ends it. `out` is allocated by the caller; the phase allocates nothing.
    pub fn cyclic(&mut self, cycle: &mut ControlCycle, opts: &RunOptions, cycles: u64, stop: &AtomicBool, out: &mut LoopOutcome, telemetry: &mut dyn FnMut(&ControllerSample)) -> Result<CyclicEnd, RunError> {
        let t = self.t.as_mut().expect("a session is only stopped by consuming it");
        let result = bus_port::cyclic(t, &self.bus, &self.scaling, &self.guard_times, cycle, opts, cycles, stop, out, telemetry);
        // A phase that failed sent at most one SYNC per cycle it ran.
        self.syncs_sent += result.as_ref().map_or(out.cycles_run, |end| end.syncs_sent);
        result
    }

    /// The transport, for what lies between the phases (its clock, its counters).
    pub fn transport(&mut self) -> &mut T {
        self.t.as_mut().expect("a session is only stopped by consuming it")
    }

    /// The safe state (quick stop, disable voltage, NMT stop, each followed by a SYNC for drives
    /// with a synchronous RPDO1): every step is tried; what failed is returned. Gives the
    /// transport back.
    pub fn safe_stop(mut self) -> (T, Vec<TransportError>) {
        let mut t = self.t.take().expect("a session is only stopped by consuming it");
        let errors = boot::shut_down(&mut t, &self.bus, self.sync_counter_overflow, self.syncs_sent);
        (t, errors)
    }

    /// Leaves the drives as they are, as a controller killed at this instant would: their
    /// heartbeat consumers and RPDO watchdogs must bring them to a safe state by themselves.
    pub fn abandon(mut self) -> T {
        self.t.take().expect("a session is only stopped by consuming it")
    }
}

impl<T: Transport> Drop for BusSession<T> {
    fn drop(&mut self) {
        if let Some(t) = self.t.as_mut() {
            // Left without `safe_stop` (an error or a panic is on its way out): the drives are
            // stopped all the same; what failed here cannot be reported on that path.
            let _ = boot::shut_down(t, &self.bus, self.sync_counter_overflow, self.syncs_sent);
        }
    }
}
