//! The plant port: where the control loop's feedback comes from and its forces go. Three
//! implementations run the same loop: the in-process plant (`sim::SimulatedPlant`), the bus in
//! lockstep and the bus in real time (`bus_port::BusPort`), plus a null port for `loop-bench`.
//! The loop never sees the bus; a port never sees the law.

use bridge::transport::TransportError;
use bridge::LEGS;
use nalgebra::Vector6;


/// One leg's feedback sample as it arrived.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegSample {
    pub q: f64,
    pub qd: f64,
    /// The earliest it can have been latched, on the port's clock (ns): the SYNC's send time on
    /// a bus.
    pub latched_ns: u64,
    /// The latest it can have been latched: when it arrived (ns). A host stall between the SYNC
    /// and the drive's answer shows as the distance between the two.
    pub received_ns: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EmcyReading {
    pub node: u8,
    pub code: u16,
    pub register: u8,
}

/// What a port read in one cycle: fixed size, so reading allocates nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Readings {
    /// The cycle whose state the feedback is (k, or earlier with a modelled delay).
    pub latched_cycle: u64,
    /// The feedback was latched this long before t of `latched_cycle` (s): a fractional delay;
    /// negative where it was latched after (a real-time SYNC goes out after t_k).
    pub latched_lead_s: f64,
    /// The port's estimate of how long after this cycle's t_k the forces computed now begin to
    /// act (s): 0 where they act at t_k (simulation, lockstep); on a bus in real time the SYNC's
    /// lateness, its SYNC → feedback in, the compute and send as they took lately, and the
    /// RPDO1s' transit.
    pub actuation_lag_s: f64,
    /// The first feedback of each leg this cycle (None: missing).
    pub feedback: [Option<LegSample>; LEGS],
    /// The latest statusword of each leg seen since the last cycle.
    pub statusword: [Option<u16>; LEGS],
    /// The latest heartbeat arrival of each leg since the last cycle (port clock, ns).
    pub heartbeat_ns: [Option<u64>; LEGS],
    /// The first EMCY since the last cycle.
    pub emcy: Option<EmcyReading>,
    /// The class of a bus-off error frame, if one came.
    pub bus_off: Option<u32>,
    /// The interface reported error passive (the controller status byte, data[1]).
    pub error_passive: Option<u8>,
    /// Error frames of any class.
    pub error_frames: u64,
    /// Feedback of earlier cycles that came after its deadline.
    pub late_feedback: u64,
    /// SYNC sent → the sixth feedback in (ns), when all six came.
    pub bus_rtt_ns: Option<u64>,
    /// The port's clock when reading ended (ns).
    pub now_ns: u64,
    /// When this cycle's SYNC went out (the port's clock, ns; None where no SYNC is sent).
    pub sync_sent_ns: Option<u64>,
    /// A guarded drive's node guarding failed this cycle (no answer, a wrong toggle or state).
    pub guarding: Option<GuardingFailure>,
}

/// How a guarded drive's node guarding failed (CiA 301).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GuardingFailure {
    pub node: u8,
    pub fault: GuardingFault,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GuardingFault {
    /// The request went unanswered until the next was due (half the guard time).
    NoAnswer { waited_ms: u64 },
    /// The answer's toggle bit did not alternate.
    WrongToggle,
    /// The answer said another NMT state than operational (its state byte).
    NotOperational { state: u8 },
}

impl std::fmt::Display for GuardingFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            GuardingFault::NoAnswer { waited_ms } => write!(f, "no answer to a guard request for {waited_ms} ms"),
            GuardingFault::WrongToggle => write!(f, "the guard answer's toggle bit did not alternate"),
            GuardingFault::NotOperational { state } => write!(f, "the guard answer says NMT state {state:#04x}, not operational"),
        }
    }
}

impl Readings {
    pub fn empty(now_ns: u64) -> Readings {
        Readings {
            latched_cycle: 0,
            latched_lead_s: 0.0,
            actuation_lag_s: 0.0,
            feedback: [None; LEGS],
            statusword: [None; LEGS],
            heartbeat_ns: [None; LEGS],
            emcy: None,
            bus_off: None,
            error_passive: None,
            error_frames: 0,
            late_feedback: 0,
            bus_rtt_ns: None,
            now_ns,
            sync_sent_ns: None,
            guarding: None,
        }
    }

    pub fn clear(&mut self, now_ns: u64) {
        *self = Readings::empty(now_ns);
    }
}

/// When a cycle began: its scheduled start on a real-time clock (None where the port keeps no
/// clock: simulation and lockstep run as fast as they can) and the moment it woke.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wake {
    pub scheduled_ns: Option<u64>,
    pub woke_ns: u64,
    /// The cycle that begins: the one asked for, or a later one when a whole period or more
    /// went by before the wait (the periods between were missed, not caught up).
    pub cycle: u64,
}

/// What kind of port the loop runs on (for telemetry flags and reports).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PortKind {
    Simulation,
    Lockstep,
    RealTime,
    /// Real-time pacing on a modelled bus's virtual clock.
    Modelled,
    Null,
}

#[derive(Debug, thiserror::Error)]
pub enum PortError {
    #[error("{what} not sent: {source}")]
    Send { what: SendWhat, source: TransportError },
    #[error("receive failed: {0}")]
    Receive(#[source] TransportError),
    #[error("plant: {0}")]
    Plant(#[from] hexapod_plant::dynamics::DynamicsError),
}

/// Which frame a failed send carried.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SendWhat {
    Sync,
    Heartbeat,
    /// The cycle's six RPDO1 (one burst).
    Rpdo1,
    /// A node guarding request.
    GuardRequest,
}

impl std::fmt::Display for SendWhat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SendWhat::Sync => write!(f, "SYNC"),
            SendWhat::GuardRequest => write!(f, "node guarding request"),
            SendWhat::Heartbeat => write!(f, "heartbeat"),
            SendWhat::Rpdo1 => write!(f, "the six RPDO1"),
        }
    }
}

pub trait PlantPort {
    fn kind(&self) -> PortKind;
    /// Waits (never without a deadline) until cycle k may begin.
    fn wait(&mut self, cycle: u64) -> Wake;
    /// Feedback and events for cycle k into `readings` (cleared by the port).
    fn read(&mut self, cycle: u64, readings: &mut Readings) -> Result<(), PortError>;
    /// Forces for cycle k, to act until the next write.
    fn write(&mut self, cycle: u64, forces: &Vector6<f64>) -> Result<(), PortError>;
    /// The port's clock (ns): CLOCK_MONOTONIC, or a modelled bus's virtual time.
    fn now_ns(&self) -> u64 {
        bridge::timing::now_ns()
    }
    /// The law has computed: a port on a virtual clock lets it run for the node's modelled
    /// compute time here (on a real clock the computation took its own time).
    fn compute_done(&mut self) {}
}

/// A fixed-period grid on CLOCK_MONOTONIC: cycle k begins at t0 + k·period (absolute sleeps,
/// so a late cycle does not shift the ones after it).
#[derive(Debug, Clone, Copy)]
pub struct PeriodClock {
    t0_ns: u64,
    period_ns: u64,
}

impl PeriodClock {
    /// The first cycle begins one period from now.
    pub fn starting_now(period_ns: u64) -> PeriodClock {
        PeriodClock::starting_after(bridge::timing::now_ns(), period_ns)
    }

    /// The first cycle begins one period after `now_ns` (on whichever clock the caller keeps).
    pub fn starting_after(now_ns: u64, period_ns: u64) -> PeriodClock {
        PeriodClock { t0_ns: now_ns + period_ns, period_ns }
    }

    pub fn start_of(&self, cycle: u64) -> u64 {
        self.t0_ns.saturating_add(cycle.saturating_mul(self.period_ns))
    }

    /// The cycle to begin when `cycle` is due and the clock reads `now_ns`: `cycle` itself
    /// unless its whole period has passed already; then the next one on the grid (a cycle that
    /// starts on time), never a burst of back-to-back catch-up cycles.
    pub fn resume_at(&self, cycle: u64, now_ns: u64) -> u64 {
        if self.period_ns == 0 || now_ns < self.start_of(cycle.saturating_add(1)) {
            return cycle;
        }
        (now_ns - self.t0_ns) / self.period_ns + 1
    }

    pub fn wait(&self, cycle: u64) -> Wake {
        let cycle = self.resume_at(cycle, bridge::timing::now_ns());
        let target = self.start_of(cycle);
        bridge::timing::sleep_until_ns(target);
        Wake { scheduled_ns: Some(target), woke_ns: bridge::timing::now_ns(), cycle }
    }

    /// Waits on the bus's clock; `latency_ns` is a modelled wake-up latency (0 on a real clock,
    /// where the OS brings its own).
    pub fn wait_on(&self, cycle: u64, t: &mut dyn bridge::transport::Transport, latency_ns: u64) -> Wake {
        let cycle = self.resume_at(cycle, t.now_ns());
        let target = self.start_of(cycle);
        t.sleep_until_ns(target.saturating_add(latency_ns));
        Wake { scheduled_ns: Some(target), woke_ns: t.now_ns(), cycle }
    }
}

/// No plant at all: the loop's timing and the law, as `controller loop-bench` measures them. The
/// feedback is the reference 1 mm off, so the law does the arithmetic of a real run.
pub struct NullPort {
    clock: PeriodClock,
    rig: bridge::Rig,
    trajectory: crate::trajectory::PaperTrajectory,
    period_s: f64,
    /// Cycles are mapped onto the scenario's length, so a long bench stays on the trajectory.
    scenario_cycles: u64,
}

impl NullPort {
    pub fn new(cycle: &crate::cycle::ControlCycle, scenario_cycles: u64) -> NullPort {
        NullPort {
            clock: PeriodClock::starting_now(cycle.period_ns()),
            rig: cycle.rig.clone(),
            trajectory: cycle.trajectory.clone(),
            period_s: cycle.period_s,
            scenario_cycles: scenario_cycles.max(1),
        }
    }
}

impl PlantPort for NullPort {
    fn kind(&self) -> PortKind {
        PortKind::Null
    }
    fn wait(&mut self, cycle: u64) -> Wake {
        self.clock.wait(cycle)
    }
    fn read(&mut self, cycle: u64, r: &mut Readings) -> Result<(), PortError> {
        let now = bridge::timing::now_ns();
        r.clear(now);
        let t = (cycle % self.scenario_cycles) as f64 * self.period_s;
        let reference = self.trajectory.joints(&self.rig, t).map_err(|e| PortError::Plant(e.into()))?;
        r.latched_cycle = cycle;
        for leg in 0..LEGS {
            r.feedback[leg] = Some(LegSample { q: reference.q[leg] + 1e-3, qd: reference.qd[leg], latched_ns: now, received_ns: now });
            r.statusword[leg] = Some(bridge::cia402::State::OperationEnabled.statusword_bits());
        }
        Ok(())
    }
    fn write(&mut self, _cycle: u64, _forces: &Vector6<f64>) -> Result<(), PortError> {
        Ok(())
    }
}
