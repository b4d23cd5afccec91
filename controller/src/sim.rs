//! The offline closed loop: the in-process plant as a port of the one control loop. The sampled
//! controller against the RK4 plant, zero-order hold on the forces, feedback quantised as the
//! PDOs carry it and optionally delayed by N periods.

use std::sync::atomic::AtomicBool;

use bridge::cia402::State;
use bridge::telemetry::PlantSample;
use bridge::{Rig, LEGS};
use nalgebra::Vector6;
use hexapod_plant::dynamics::{DynamicsError, PlantState};
use hexapod_plant::Plant;

use crate::control_loop::{run_loop, LoopOutcome};
use crate::cycle::ControlCycle;
use crate::laws::Measurement;
use crate::port::{LegSample, PlantPort, PortError, PortKind, Readings, Wake};
use crate::supervisor::{Stop, Supervisor, SupervisorConfig};

/// Longest feedback delay the simulated bus models (periods).
pub const MAX_FEEDBACK_DELAY_CYCLES: usize = 64;

/// How the simulated plant behaves. The period is the control cycle's (`ControlCycle::period_s`):
/// there is one source for it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimOptions {
    pub integrator_step_s: f64,
    /// The feedback is this many periods old (fractions allowed: 0.3 = latched 0.3 T before t_k).
    pub feedback_delay_cycles: f64,
    /// Each period's latch moves by up to half this many periods either way about the delay's
    /// (uniformly, within that period: 0..=1), drawn per cycle from `sensor.seed`.
    pub feedback_jitter_cycles: f64,
    /// Quantise positions, velocities and forces exactly as the PDOs do.
    pub quantise: bool,
    /// The plant's masses and inertias are the rig's times this (the controller's model keeps
    /// the rig's): the model error of a robustness test.
    pub plant_mass_scale: f64,
    /// Quantise the force commands to the RPDO's resolution (with `quantise`; false takes the
    /// resolution out of a replay's attribution).
    pub quantise_forces: bool,
    /// Keep the plant's ground truth at every t_k (`SimulatedPlant::ground_truth`).
    pub record_ground_truth: bool,
    /// An actuator between each drive and its leg (None: ideal force sources, exact sensors).
    pub actuator: Option<hexapod_plant::LegActuators>,
    /// Noise on what the drives report, and feedback that never arrives.
    pub sensor: SensorNoise,
    /// A payload on the plant's platform (the controller's model has none).
    pub payload: hexapod_plant::Payload,
}

/// What a drive's report suffers on its way: Gaussian noise on its position and velocity (then
/// quantised as the PDO carries it), and a share of the cycles whose feedback is lost (the
/// supervisor holds the last, and stops the rig after `max_missed_cycles` in a row). Each
/// (cycle, leg) draws from `seed` alone, so a run replays exactly.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SensorNoise {
    pub position_sd_m: f64,
    pub velocity_sd_m_s: f64,
    pub lost_rate: f64,
    /// A coarser encoder than the PDO's count: the position reported in whole steps of this (m;
    /// 0: the PDO's resolution alone).
    pub resolution_m: f64,
    pub seed: u64,
}

impl SensorNoise {
    fn is_quiet(&self) -> bool {
        self.position_sd_m == 0.0 && self.velocity_sd_m_s == 0.0 && self.lost_rate == 0.0 && self.resolution_m == 0.0
    }

    /// (lost, position noise, velocity noise) of one leg's report in one cycle.
    fn draw(&self, cycle: u64, leg: usize) -> (bool, f64, f64) {
        let mut rng = bridge::split_mix::SplitMix64(self.seed ^ cycle.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (leg as u64 + 1).wrapping_mul(0xC2B2_AE3D_27D4_EB4F));
        // Always one draw for the loss, so the noise of a cycle is the same at any loss rate.
        let lost = rng.next_unit() < self.lost_rate;
        let (g1, g2) = rng.next_gaussian_pair();
        (lost, self.position_sd_m * g1, self.velocity_sd_m_s * g2)
    }
}

/// Plant mass scales accepted (a plant a fifth or five times the model's).
pub const PLANT_MASS_SCALE_RANGE: (f64, f64) = (0.2, 5.0);

impl Default for SimOptions {
    fn default() -> SimOptions {
        SimOptions { integrator_step_s: hexapod_plant::dynamics::DEFAULT_STEP_S, feedback_delay_cycles: 0.0, feedback_jitter_cycles: 0.0, quantise: true, plant_mass_scale: 1.0, quantise_forces: true, record_ground_truth: false, actuator: None, sensor: SensorNoise::default(), payload: hexapod_plant::Payload::default() }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("--feedback-delay-cycles: between 0 and {MAX_FEEDBACK_DELAY_CYCLES} periods, got {0}")]
    DelayTooLong(f64),
    #[error("feedback_jitter_cycles: between 0 and 1 period, got {0}")]
    Jitter(f64),
    #[error("--plant-mass-scale: between {lo} and {hi}, got {0}", lo = PLANT_MASS_SCALE_RANGE.0, hi = PLANT_MASS_SCALE_RANGE.1)]
    MassScale(f64),
    #[error("the initial state: {0}")]
    Initial(#[from] DynamicsError),
    #[error("at t = {t_s:.3} s: {stop}")]
    Stopped { t_s: f64, stop: Stop },
}

/// The plant behind a perfect bus: latches feedback at t_k, applies forces from t_k to t_k+1.
pub struct SimulatedPlant {
    pub plant: Plant,
    period_s: f64,
    period_ns: u64,
    /// Ring buffer of latched feedback, so the controller can see it N periods late: at t_k, or,
    /// with a fractional delay n + f, at t_k − f·T (latched inside the period before); each
    /// with the f it was latched at.
    latched: [(u64, Measurement, f64); MAX_FEEDBACK_DELAY_CYCLES + 2],
    whole_cycles: u64,
    fraction: f64,
    jitter: f64,
    /// The forces acting since the last write (the ground truth's).
    applied: Vector6<f64>,
    /// `(t_k ns, truth at t_k)` while room lasts (reserved by `run_from`).
    ground_truth: Vec<(u64, PlantSample)>,
    /// With actuators: the force each delivered to its leg over each period (its mean), while
    /// room lasts (reserved by `run_from`).
    delivered: Vec<Vector6<f64>>,
    /// The last period's mean delivered forces (None before the first, or ideal).
    last_delivered: Option<Vector6<f64>>,
    /// The legs whose i²t trip an EMCY has reported, a bit per leg.
    overload_reported: u8,
    /// With actuators: the drives' peak force, and the cycles in which a command reached it.
    peak_force_n: Option<[f64; 6]>,
    cycles_at_force_limit: u64,
    sensor: SensorNoise,
}

impl SimulatedPlant {
    pub fn new(rig: &Rig, initial: PlantState, period_s: f64, options: SimOptions) -> Result<SimulatedPlant, SimError> {
        let d = options.feedback_delay_cycles;
        if !(d.is_finite() && (0.0..=MAX_FEEDBACK_DELAY_CYCLES as f64).contains(&d)) {
            return Err(SimError::DelayTooLong(d));
        }
        let jitter = options.feedback_jitter_cycles;
        if !(0.0..=1.0).contains(&jitter) {
            return Err(SimError::Jitter(jitter));
        }
        let scale = options.plant_mass_scale;
        if !(scale.is_finite() && (PLANT_MASS_SCALE_RANGE.0..=PLANT_MASS_SCALE_RANGE.1).contains(&scale)) {
            return Err(SimError::MassScale(scale));
        }
        let plant = if scale == 1.0 {
            Plant::new(rig, initial, options.integrator_step_s, options.quantise)
        } else {
            Plant::new(&rig.with_masses_scaled(scale), initial, options.integrator_step_s, options.quantise)
        }
        .with_payload(options.payload)
        .with_actuators(options.actuator);
        let m0 = plant.measure()?;
        // Before the first cycle the "old" feedback is the initial state (the bus has been quiet).
        let m0 = Measurement { q: m0.q, qd: m0.qd };
        let (whole_cycles, fraction) = (d.floor() as u64, d - d.floor());
        Ok(SimulatedPlant { plant, period_s, period_ns: (period_s * 1e9).round() as u64, latched: [(0, m0, 0.0); MAX_FEEDBACK_DELAY_CYCLES + 2], whole_cycles, fraction, jitter, applied: Vector6::zeros(), ground_truth: Vec::new(), delivered: Vec::new(), last_delivered: None, overload_reported: 0, peak_force_n: options.actuator.map(|a| a.0.map(|p| p.peak_force_n)), cycles_at_force_limit: 0, sensor: options.sensor })
    }

    pub fn state(&self) -> PlantState {
        self.plant.state
    }

    /// The plant's truth at each t_k, `(ns, sample)` (`SimOptions::record_ground_truth`).
    pub fn ground_truth(&self) -> &[(u64, PlantSample)] {
        &self.ground_truth
    }

    /// With actuators: how long some drive was held at its peak force, its command beyond it
    /// (s; None: ideal, no such limit).
    pub fn time_at_force_limit_s(&self) -> Option<f64> {
        self.peak_force_n.map(|_| self.cycles_at_force_limit as f64 * self.period_s)
    }

    /// With actuators, the mean force each delivered to its leg, period by period.
    pub fn delivered_forces(&self) -> &[Vector6<f64>] {
        &self.delivered
    }

    /// Keeps the period's mean delivered forces; `earlier`: the same over the first `earlier_s`
    /// of the period, when it was advanced in two parts (a fractional feedback delay).
    fn keep_delivered(&mut self, earlier: Option<(Vector6<f64>, f64)>) {
        let Some(last) = self.plant.delivered_forces() else { return };
        let mean = match earlier {
            Some((first, first_s)) => (first * first_s + last * (self.period_s - first_s)) / self.period_s,
            None => last,
        };
        self.last_delivered = Some(mean);
        if self.delivered.len() < self.delivered.capacity() {
            self.delivered.push(mean);
        }
    }

    /// Whether a period's latch falls inside it (a fractional delay, or a jittered one) rather
    /// than at its t_k.
    fn latches_inside_periods(&self) -> bool {
        self.fraction != 0.0 || self.jitter != 0.0
    }

    /// The f of the latch for t_k: uniform over a window of the jitter's width about the delay's
    /// f, the window moved inside the period where it would leave it (a whole-period delay's
    /// jitter only ever adds to it).
    pub(crate) fn latch_fraction(&self, cycle: u64) -> f64 {
        if self.jitter == 0.0 {
            return self.fraction;
        }
        let u = bridge::split_mix::SplitMix64(self.sensor.seed ^ 0x6A09_E667_F3BC_C909 ^ cycle.wrapping_mul(0xBB67_AE85_84CA_A73B)).next_unit();
        let lo = (self.fraction - self.jitter / 2.0).max(0.0).min(1.0 - self.jitter);
        (lo + self.jitter * u).min(1.0 - 1e-9)
    }

    /// A leg's report as it arrives: with the sensors' noise (quantised again as the PDO carries
    /// it), or None when this cycle's is lost.
    fn reported(&self, cycle: u64, leg: usize, q: f64, qd: f64) -> Option<(f64, f64)> {
        if self.sensor.is_quiet() {
            return Some((q, qd));
        }
        let (lost, dq, dqd) = self.sensor.draw(cycle, leg);
        let res = self.sensor.resolution_m;
        let q = if res > 0.0 { ((q + dq) / res).round() * res } else { q + dq };
        let s = &self.plant.scaling;
        match (lost, self.plant.quantise) {
            (true, _) => None,
            (false, true) => Some((s.quantise_position(q), s.quantise_velocity(qd + dqd))),
            (false, false) => Some((q, qd + dqd)),
        }
    }

    fn keep_ground_truth(&mut self, cycle: u64) {
        if self.ground_truth.len() < self.ground_truth.capacity() {
            let operating = State::OperationEnabled.statusword_bits();
            let sample = PlantSample { sync: cycle + 1, t_s: cycle as f64 * self.period_s, pose: self.plant.state.pose.into(), rates: self.plant.state.rates.into(), applied_forces: self.applied.into(), statuswords: [operating; 6], ..PlantSample::default() };
            let sample = PlantSample { delivered_forces: self.last_delivered.or(self.plant.delivered_forces()).unwrap_or(self.applied).into(), motor_strokes: self.plant.motor_strokes().map_or([f64::NAN; 6], Into::into), ..sample };
            self.ground_truth.push((cycle * self.period_ns, sample));
        }
    }
}

impl PlantPort for SimulatedPlant {
    fn kind(&self) -> PortKind {
        PortKind::Simulation
    }

    /// Simulated time needs no waiting (no schedule); the wake time is the wall clock's, like the
    /// loop's other timestamps (the plant's own clock is in the readings).
    fn wait(&mut self, cycle: u64) -> Wake {
        Wake { scheduled_ns: None, woke_ns: bridge::timing::now_ns(), cycle }
    }

    fn read(&mut self, cycle: u64, r: &mut Readings) -> Result<(), PortError> {
        self.keep_ground_truth(cycle);
        let n = self.latched.len();
        if !self.latches_inside_periods() {
            let m = self.plant.measure()?;
            self.latched[cycle as usize % n] = (cycle, Measurement { q: m.q, qd: m.qd }, 0.0);
        }
        let delay = self.whole_cycles;
        let (latched_cycle, seen, lead) = if cycle < delay { (0, self.latched[0].1, 0.0) } else { self.latched[((cycle - delay) as usize) % n] };
        r.clear(cycle * self.period_ns);
        r.latched_cycle = latched_cycle;
        // Before the first fractional latch the feedback is the initial state (t = 0).
        r.latched_lead_s = if latched_cycle > 0 { lead * self.period_s } else { 0.0 };
        for leg in 0..LEGS {
            let latched_ns = latched_cycle * self.period_ns;
            r.feedback[leg] = self.reported(cycle, leg, seen.q[leg], seen.qd[leg]).map(|(q, qd)| LegSample { q, qd, latched_ns, received_ns: latched_ns });
            // The simulated drives are in operation, unless an actuator's i²t tripped its drive.
            let tripped = self.plant.overloaded_legs() >> leg & 1 == 1;
            r.statusword[leg] = Some(if tripped { State::Fault } else { State::OperationEnabled }.statusword_bits());
        }
        // A drive that trips says so as the emulated drives do: EMCY 0x2310 (continuous
        // over-current), once.
        let new_trips = self.plant.overloaded_legs() & !self.overload_reported;
        if new_trips != 0 {
            let leg = new_trips.trailing_zeros();
            r.emcy = Some(crate::port::EmcyReading { node: leg as u8 + 1, code: hexapod_plant::actuator::TRIP_EMCY_CODE, register: 0x01 });
            self.overload_reported |= 1 << leg;
        }
        Ok(())
    }

    fn write(&mut self, cycle: u64, forces: &Vector6<f64>) -> Result<(), PortError> {
        let applied = self.plant.applied_forces(forces);
        self.applied = applied;
        if self.peak_force_n.is_some_and(|peak| applied.iter().zip(peak).any(|(f, peak)| f.abs() >= peak)) {
            self.cycles_at_force_limit += 1;
        }
        if !self.latches_inside_periods() {
            self.plant.advance(&applied, self.period_s)?;
            self.keep_delivered(None);
            return Ok(());
        }
        // A fractional delay: latch at t_{k+1} − f·T, inside this period.
        let f = self.latch_fraction(cycle + 1);
        let before = (1.0 - f) * self.period_s;
        self.plant.advance(&applied, before)?;
        let delivered_before = self.plant.delivered_forces().map(|f| (f, before));
        let m = self.plant.measure()?;
        let n = self.latched.len();
        self.latched[(cycle + 1) as usize % n] = (cycle + 1, Measurement { q: m.q, qd: m.qd }, f);
        self.plant.advance(&applied, self.period_s - before)?;
        self.keep_delivered(delivered_before);
        Ok(())
    }
}

/// The supervisor of a simulated run: the bus's rules where they apply. Offline there are no
/// heartbeats, and the feedback is the plant's truth, not a sensor that can fail: a plant driven
/// unstable (PID with two periods of delay) is a result to report, not a fault to stop on.
pub fn supervisor_for(cycle: &ControlCycle) -> Supervisor {
    let mut cfg = SupervisorConfig::new([1, 2, 3, 4, 5, 6], cycle.period_s);
    cfg.drive_heartbeat_timeout_ns = None;
    cfg.max_leg_speed_m_s = f64::INFINITY;
    Supervisor::new(cfg, 0)
}

/// Runs `cycles` control cycles; the plant starts at rest at the reference pose of t = 0.
pub fn run(cycle: &mut ControlCycle, options: SimOptions, cycles: u64) -> Result<SimulatedPlant, SimError> {
    let initial = PlantState::at_rest(cycle.trajectory.pose(0.0).pose);
    run_from(cycle, options, cycles, initial)
}

/// Runs `cycles` control cycles from a given plant state, through the one control loop.
pub fn run_from(cycle: &mut ControlCycle, options: SimOptions, cycles: u64, initial: PlantState) -> Result<SimulatedPlant, SimError> {
    match run_from_to_stop(cycle, options, cycles, initial)? {
        (plant, None) => Ok(plant),
        (_, Some((t_s, stop))) => Err(SimError::Stopped { t_s, stop }),
    }
}

/// As `run`, a stop in the safe state being a result: the plant, and when and why it stopped.
pub fn run_to_stop(cycle: &mut ControlCycle, options: SimOptions, cycles: u64) -> Result<(SimulatedPlant, Option<(f64, Stop)>), SimError> {
    let initial = PlantState::at_rest(cycle.trajectory.pose(0.0).pose);
    run_from_to_stop(cycle, options, cycles, initial)
}

/// As `run_to_stop`, from a given plant state.
pub fn run_from_to_stop(cycle: &mut ControlCycle, options: SimOptions, cycles: u64, initial: PlantState) -> Result<(SimulatedPlant, Option<(f64, Stop)>), SimError> {
    let mut plant = SimulatedPlant::new(&cycle.rig, initial, cycle.period_s, options)?;
    if options.record_ground_truth {
        plant.ground_truth = Vec::with_capacity(cycles as usize);
    }
    if options.actuator.is_some() {
        plant.delivered = Vec::with_capacity(cycles as usize);
    }
    let held = plant.latched[0].1;
    match run_on(&mut plant, cycle, cycles, held) {
        Ok(()) => Ok((plant, None)),
        Err(SimError::Stopped { t_s, stop }) => Ok((plant, Some((t_s, stop)))),
        Err(e) => Err(e),
    }
}

/// Runs `cycles` control cycles on any simulated plant (`held`: the feedback before the first).
pub fn run_on(plant: &mut impl PlantPort, cycle: &mut ControlCycle, cycles: u64, held: Measurement) -> Result<(), SimError> {
    let mut supervisor = supervisor_for(cycle);
    let mut out = LoopOutcome::new();
    let controller = crate::control_loop::LoopController { cycle: &mut *cycle, supervisor: &mut supervisor, initial: held };
    run_loop(plant, controller, crate::control_loop::LoopBounds { cycles, stop: &AtomicBool::new(false) }, &mut out, &mut |_| {});
    match out.stop {
        Some(stop) => Err(SimError::Stopped { t_s: cycle.time_of(out.cycles_run), stop }),
        None => Ok(()),
    }
}
