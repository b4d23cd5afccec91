//! The controller's part of a cycle (reference → law → metrics), the same for every port of the
//! control loop (`control_loop`), plus the Table 3 metrics.
//!
//! Nothing here allocates after construction (the optional trace has its capacity reserved).

use bridge::kinematics;
use bridge::Rig;
use nalgebra::Vector6;
use serde::Serialize;

use crate::laws::{self, Law, LawOutput, Measurement};
use crate::trajectory::{JointReference, PaperTrajectory};

/// Maxima of |error| over the samples with t ≥ `after_s`, like the paper's Table 3.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrackingMetrics {
    pub after_s: f64,
    pub max_abs_joint_error_m: [f64; 6],
    pub max_abs_sync_error: [f64; 6],
    /// X, Y, Z in m; α, β, γ in rad.
    pub max_abs_pose_error: [f64; 6],
    pub max_abs_force_n: [f64; 6],
    /// Mean |τ_k − τ_k−1| over the same samples: a measure of chattering (N per cycle).
    pub mean_abs_force_step_n: f64,
    /// Samples at which forward kinematics of the measured strokes failed (never expected).
    pub fk_failures: u64,
    /// Samples with t ≥ `after_s` (0: the maxima are no data, not zeros).
    pub samples: u64,
    /// Mean age of the feedback when the forces computed from it act, as the law was told (s),
    /// and the largest, over every cycle.
    pub mean_feedback_age_s: f64,
    pub max_feedback_age_s: f64,
}

impl TrackingMetrics {
    pub fn new(after_s: f64) -> TrackingMetrics {
        TrackingMetrics {
            after_s,
            max_abs_joint_error_m: [0.0; 6],
            max_abs_sync_error: [0.0; 6],
            max_abs_pose_error: [0.0; 6],
            max_abs_force_n: [0.0; 6],
            mean_abs_force_step_n: 0.0,
            fk_failures: 0,
            samples: 0,
            mean_feedback_age_s: 0.0,
            max_feedback_age_s: 0.0,
        }
    }
}

fn raise(max: &mut [f64; 6], v: &Vector6<f64>) {
    for i in 0..6 {
        // NaN must show, not vanish in a max().
        if v[i].is_nan() || v[i].abs() > max[i] {
            max[i] = v[i].abs();
        }
    }
}

/// One recorded cycle (for plots and telemetry).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleRecord {
    pub cycle: u64,
    pub t: f64,
    pub q: Vector6<f64>,
    pub qd: Vector6<f64>,
    pub q_desired: Vector6<f64>,
    pub joint_error: Vector6<f64>,
    pub sync_error: Vector6<f64>,
    pub pose_error: Vector6<f64>,
    pub sliding: Vector6<f64>,
    pub forces: Vector6<f64>,
}

/// A cycle's law output and what it was computed from, until its metrics are taken.
#[derive(Debug, Clone, Copy)]
struct Computed {
    cycle: u64,
    latched: u64,
    lead_s: f64,
    law_t: f64,
    reference: JointReference,
    measurement: Measurement,
    out: LawOutput,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CycleError {
    #[error("cycle {cycle}: the reference is not reachable: {reason}")]
    Reference { cycle: u64, reason: String },
    #[error("cycle {cycle}: the law produced a non-finite force {forces:?}")]
    NonFiniteForce { cycle: u64, forces: [f64; 6] },
    #[error("the reference violates the law's assumptions: {0}")]
    Assumption(#[from] crate::laws::ReferenceError),
}

/// The controller's per-cycle state: law, reference, metrics and forward-kinematics warm start.
pub struct ControlCycle {
    pub rig: Rig,
    pub law: Law,
    pub trajectory: PaperTrajectory,
    pub period_s: f64,
    pub metrics: TrackingMetrics,
    fk_guess: Vector6<f64>,
    previous_forces: Option<Vector6<f64>>,
    force_steps: u64,
    cycles_computed: u64,
    trace: Option<Vec<CycleRecord>>,
    /// The cycle computed last, until its metrics and record are taken (`record_computed`).
    computed: Option<Computed>,
    pub last: Option<CycleRecord>,
    /// How old the law was told its last feedback is when its forces act (s).
    pub last_feedback_age_s: f64,
}

impl ControlCycle {
    pub fn new(rig: Rig, law: Law, trajectory: PaperTrajectory, period_s: f64, after_s: f64) -> ControlCycle {
        let fk_guess = trajectory.pose(0.0).pose;
        ControlCycle { rig, law, trajectory, period_s, metrics: TrackingMetrics::new(after_s), fk_guess, previous_forces: None, force_steps: 0, cycles_computed: 0, trace: None, computed: None, last: None, last_feedback_age_s: 0.0 }
    }

    /// Keep every cycle's record (capacity reserved now, so recording allocates nothing later).
    pub fn with_trace(mut self, cycles: usize) -> ControlCycle {
        self.trace = Some(Vec::with_capacity(cycles));
        self
    }

    pub fn trace(&self) -> &[CycleRecord] {
        self.trace.as_deref().unwrap_or(&[])
    }

    /// The period in ns, as the clocks of the ports count it.
    pub fn period_ns(&self) -> u64 {
        (self.period_s * 1e9).round() as u64
    }

    pub fn time_of(&self, cycle: u64) -> f64 {
        cycle as f64 * self.period_s
    }

    pub fn reference(&self, cycle: u64) -> Result<JointReference, CycleError> {
        self.reference_at(cycle, self.time_of(cycle))
    }

    /// The reference of instant `t_s` (s), for cycle `cycle`.
    fn reference_at(&self, cycle: u64, t_s: f64) -> Result<JointReference, CycleError> {
        self.trajectory.joints(&self.rig, t_s).map_err(|e| CycleError::Reference { cycle, reason: e.to_string() })
    }

    /// Checks (A1) and (A3) along the whole run before anything moves (streamed: a long run
    /// costs time here, not memory).
    pub fn check_run(&self, cycles: u64) -> Result<(), CycleError> {
        let gamma = self.law.sync_gamma();
        let mut unreachable = None;
        let references = (0..=cycles).map_while(|k| match self.reference(k) {
            Ok(r) => Some((self.time_of(k), r)),
            Err(e) => {
                unreachable = Some(e);
                None
            }
        });
        laws::check_reference(gamma, references)?;
        match unreachable {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    /// The law's part of a cycle and its record: forces for cycle k from feedback latched at
    /// cycle `latched`.
    pub fn compute(&mut self, cycle: u64, latched: u64, m: &Measurement) -> Result<LawOutput, CycleError> {
        let out = self.compute_latched(cycle, latched, 0.0, 0.0, m)?;
        self.record_computed()?;
        Ok(out)
    }

    /// As `compute`'s law part, for feedback latched `lead_s` before t of cycle `latched` (a
    /// fractional delay; negative: after it) whose forces act `actuation_lag_s` after t_k of this
    /// cycle (the bus's lag): the law is told the feedback's age when its forces act, and the
    /// metrics compare the feedback with the reference of its own instant. The metrics and the
    /// record follow in `record_computed`, once the forces are out: they change nothing the
    /// drives get, so they stay off the way from feedback to command.
    pub fn compute_latched(&mut self, cycle: u64, latched: u64, lead_s: f64, actuation_lag_s: f64, m: &Measurement) -> Result<LawOutput, CycleError> {
        // A law that predicts to the instant its forces act compares with the reference there:
        // a jitter of the latch or of the lag moves both alike, not the error it acts on.
        let law_t = self.time_of(cycle) + if self.law.predicts_to_actuation() { actuation_lag_s } else { 0.0 };
        let reference = self.reference_at(cycle, law_t)?;
        let age_s = cycle.saturating_sub(latched) as f64 * self.period_s + lead_s + actuation_lag_s;
        let out = self.law.update(m, &reference, self.period_s, age_s);
        self.last_feedback_age_s = age_s;
        self.cycles_computed += 1;
        self.metrics.mean_feedback_age_s += (age_s - self.metrics.mean_feedback_age_s) / self.cycles_computed as f64;
        self.metrics.max_feedback_age_s = self.metrics.max_feedback_age_s.max(age_s);
        if out.forces.iter().any(|f| !f.is_finite()) {
            return Err(CycleError::NonFiniteForce { cycle, forces: out.forces.into() });
        }
        self.computed = Some(Computed { cycle, latched, lead_s, law_t, reference, measurement: *m, out });
        Ok(out)
    }

    /// The metrics and the record of the cycle `compute_latched` computed last (none: nothing).
    pub fn record_computed(&mut self) -> Result<(), CycleError> {
        match self.computed.take() {
            Some(c) => self.record(&c),
            None => Ok(()),
        }
    }

    /// Metrics compare the measurement with the reference of the instant it was latched (the
    /// law's own reference when that is of the same instant: no second inverse kinematics).
    fn record(&mut self, c: &Computed) -> Result<(), CycleError> {
        let Computed { cycle, latched, lead_s, law_t, reference: law_reference, measurement: ref m, ref out } = *c;
        let t = (self.time_of(latched) - lead_s).max(0.0);
        let reference = if t == law_t {
            law_reference
        } else {
            self.trajectory.joints(&self.rig, t).map_err(|e| CycleError::Reference { cycle, reason: e.to_string() })?
        };
        let desired_pose = self.trajectory.pose(t).pose;
        let joint_error = m.q - reference.q;
        let sync_error = laws::synchronisation_error(m, &reference);
        let pose_error = match kinematics::forward_kinematics(&self.rig, &m.q, &self.fk_guess) {
            Ok(p) => {
                self.fk_guess = p;
                p - desired_pose
            }
            Err(_) => {
                self.metrics.fk_failures += 1;
                Vector6::from_element(f64::NAN)
            }
        };
        if t >= self.metrics.after_s - 1e-9 {
            self.metrics.samples += 1;
            raise(&mut self.metrics.max_abs_joint_error_m, &joint_error);
            raise(&mut self.metrics.max_abs_sync_error, &sync_error);
            if pose_error.iter().all(|v| v.is_finite()) {
                raise(&mut self.metrics.max_abs_pose_error, &pose_error);
            }
            raise(&mut self.metrics.max_abs_force_n, &out.forces);
            if let Some(prev) = self.previous_forces {
                let step = (out.forces - prev).abs().sum() / 6.0;
                self.force_steps += 1;
                self.metrics.mean_abs_force_step_n += (step - self.metrics.mean_abs_force_step_n) / self.force_steps as f64;
            }
        }
        self.previous_forces = Some(out.forces);
        let rec = CycleRecord {
            cycle,
            t,
            q: m.q,
            qd: m.qd,
            q_desired: reference.q,
            joint_error,
            sync_error,
            pose_error,
            sliding: out.sliding,
            forces: out.forces,
        };
        self.last = Some(rec);
        if let Some(trace) = &mut self.trace {
            if trace.len() < trace.capacity() {
                trace.push(rec);
            }
        }
        Ok(())
    }

}

/// Writes a trace as CSV: one row per cycle, every signal of `CycleRecord`; with `delivered`
/// (a simulation through actuators) the force each actuator delivered to its leg over the cycle
/// after it, `delivered1`..`delivered6`, beside the commanded `force1`..`force6`.
pub fn write_trace_csv(path: &std::path::Path, trace: &[CycleRecord], delivered: Option<&[Vector6<f64>]>) -> std::io::Result<()> {
    use std::io::Write;
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    // The same columns as a telemetry record's CSV (`hil-bridge csv`).
    write!(f, "{}", bridge::telemetry::signal_header())?;
    if delivered.is_some() {
        (1..=6).try_for_each(|i| write!(f, ",delivered{i}"))?;
    }
    writeln!(f)?;
    for r in trace {
        let groups = [r.q, r.qd, r.q_desired, r.joint_error, r.sync_error, r.sliding, r.forces, r.pose_error].map(Into::into);
        bridge::telemetry::write_signal_row(&mut f, r.cycle, r.t, groups)?;
        if let Some(d) = delivered {
            let row = d.get(r.cycle as usize).copied().unwrap_or_else(|| Vector6::repeat(f64::NAN));
            row.iter().try_for_each(|v| write!(f, ",{v:e}"))?;
        }
        writeln!(f)?;
    }
    f.flush()
}
