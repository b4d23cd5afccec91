//! `ftsm-dc`: the proposed law (20) applied to the state the legs will have when its force acts.
//!
//! Why a predictor: law (20) is a sampled sliding-mode law whose switching and power terms have a
//! very high gain near s = 0. Fed feedback one period old it acts on where the legs were, not
//! where they are, and chatters (154 N → 6.7 kN mean force step per cycle). The delay is known
//! (the simulation's, or the bus's measured latch-to-actuation lag), and so are the forces the law
//! itself commanded over it, so the nominal rigid-body model of the rig (the same dynamics the
//! emulator integrates, with the rig file's nominal masses) can carry the measured state forward
//! over the delay: a predictor-based (Smith/Artstein-style) sliding mode. The law then sees an
//! undelayed state up to the model's error over the few milliseconds of delay; with no delay it is
//! exactly law (20).
//!
//! Pure like the other laws: no I/O, no clock, no allocation after construction (the nominal
//! model is built once; the force history is a fixed ring).

use nalgebra::Vector6;

use hexapod_model::dynamics::{PlantState, PlatformDynamics, Rk4Integrator};
use hexapod_model::kinematics;
use hexapod_model::Rig;

use crate::gains::{FtsmDcGains, FtsmGains};
use crate::implicit_step::{self, SlidingFeedback};
use crate::ftsm::{ftsm_forces, ftsm_signals, FtsmSignals, LawOutput, Measurement};
use crate::trajectory::JointReference;

/// The longest delay the predictor spans (periods): beyond it the model's error over the window,
/// not the delay, limits the law, and the cost of the prediction grows with the window.
pub const MAX_COMPENSATED_DELAY_CYCLES: usize = 8;

const HISTORY: usize = MAX_COMPENSATED_DELAY_CYCLES + 1;

/// The implicit step is solved to this change in s per sweep (m/s): far below the PDO's
/// velocity resolution.
const IMPLICIT_TOLERANCE_M_S: f64 = 1e-9;

/// The delay-compensated law and its memory.
#[derive(Debug, Clone)]
pub struct FtsmDc {
    pub gains: FtsmGains,
    pub compensation: FtsmDcGains,
    model: Rk4Integrator,
    max_force_n: f64,
    /// Forces the law commanded, newest at `(cycles - 1) % HISTORY`.
    past_forces: [Vector6<f64>; HISTORY],
    cycles: u64,
    pose_guess: Vector6<f64>,
    /// Cycles whose prediction failed (forward kinematics or the model): law (20) on the delayed
    /// feedback instead.
    pub prediction_failures: u64,
    /// Most Gauss–Seidel sweeps an implicit step took so far (bounded by
    /// `implicit_step::MAX_SWEEPS`: the cycle's time is bounded).
    pub max_sweeps: usize,
    /// Cycles in which the overshoot bound moved the forces.
    pub bounded_cycles: u64,
}

impl FtsmDc {
    /// `rig`: the nominal model (the rig file); never the plant's true state or parameters.
    pub fn new(gains: FtsmGains, compensation: FtsmDcGains, rig: &Rig) -> FtsmDc {
        FtsmDc {
            gains,
            compensation,
            model: Rk4Integrator::new(PlatformDynamics::new(rig.clone()), compensation.predictor_step_s),
            max_force_n: rig.max_force_n,
            past_forces: [Vector6::zeros(); HISTORY],
            cycles: 0,
            pose_guess: rig.home_pose,
            prediction_failures: 0,
            max_sweeps: 0,
            bounded_cycles: 0,
        }
    }

    /// The force the law commanded `back` cycles ago (1: the last one); zero before it began.
    fn force_back(&self, back: usize) -> Vector6<f64> {
        if back as u64 > self.cycles {
            Vector6::zeros()
        } else {
            self.past_forces[((self.cycles - back as u64) % HISTORY as u64) as usize]
        }
    }

    /// The legs' state `age_s` after the measurement, under the forces the law commanded since:
    /// over the last whole periods the last forces, before them a fraction of a period of the
    /// one before (the force of cycle j acts for one period from its actuation). Also the
    /// platform's state there, for the model's terms.
    pub fn predict(&mut self, m: &Measurement, age_s: f64, period_s: f64) -> Option<(Measurement, PlantState)> {
        let rig = self.model.dynamics.rig();
        let pose = kinematics::forward_kinematics(rig, &m.q, &self.pose_guess).ok()?;
        self.pose_guess = pose;
        let rates = kinematics::jacobian(rig, &pose).lu().solve(&m.qd)?;
        let mut state = PlantState { pose, rates };
        if age_s <= 0.0 {
            return Some((*m, state));
        }
        let age_s = age_s.min(MAX_COMPENSATED_DELAY_CYCLES as f64 * period_s);
        let whole = ((age_s / period_s) * (1.0 + 1e-12)).floor() as usize;
        let fraction_s = (age_s - whole as f64 * period_s).max(0.0);
        if fraction_s > 1e-12 * period_s {
            state = self.model.advance(&state, &self.force_back(whole + 1), fraction_s).ok()?;
        }
        for back in (1..=whole).rev() {
            state = self.model.advance(&state, &self.force_back(back), period_s).ok()?;
        }
        let g = kinematics::inverse_kinematics(self.model.dynamics.rig(), &state.pose).ok()?;
        let qd = kinematics::jacobian_from_geometry(&g, &state.pose) * state.rates;
        let predicted = Measurement { q: g.strokes, qd };
        predicted.q.iter().chain(predicted.qd.iter()).all(|v| v.is_finite()).then_some((predicted, state))
    }

    /// Law (20)'s forces, kept from overshooting the surface: on the nominal model (its
    /// joint-space form at the predicted state, ṙ held over the period) the explicit law's s at
    /// the period's end may lie at most `max_overshoot`·|s| beyond s = 0; where it would lie
    /// further, the forces move toward the implicit (backward-Euler) step's, which does not cross,
    /// just far enough. (r̈ is left out of the one-step model: right after a reference corner the
    /// terminal surface's r̈ ∝ |E|^(α−1)·Ė is huge for an instant and says nothing about the
    /// period.)
    fn bounded_forces(&mut self, signals: &FtsmSignals, state: &PlantState, period_s: f64) -> Option<Vector6<f64>> {
        let g = &self.gains;
        let explicit = ftsm_forces(g, signals);
        let kappa = self.compensation.max_overshoot;
        if kappa.is_infinite() {
            return Some(explicit);
        }
        let form = self.model.dynamics.joint_space_form(state).ok()?;
        let mass = form.mass_matrix.cholesky()?;
        let s = &signals.s;
        let after = |forces: &Vector6<f64>| s + mass.solve(&(forces - form.bias)) * period_s;
        let s_explicit = after(&explicit);
        let crosses = (0..6).any(|i| s[i].signum() * s_explicit[i] < -kappa * s[i].abs());
        if !crosses {
            return Some(explicit);
        }
        let feedback = SlidingFeedback {
            k1: g.k1,
            k2: g.k2,
            beta: g.beta,
            robust: g.delta_m * signals.r_acc.norm() + g.delta_c * signals.r_rate.norm() + g.delta_g,
            phi: g.phi,
        };
        let equivalent = signals.r_acc * g.km + signals.r_rate * g.kc + Vector6::from_element(g.kg);
        let a = form.mass_matrix / period_s;
        let c = a * s + equivalent - form.bias;
        let step = implicit_step::solve(&[feedback; 6], &a, &c, s, IMPLICIT_TOLERANCE_M_S);
        self.max_sweeps = self.max_sweeps.max(step.sweeps);
        let implicit = equivalent - step.x.map(|x| feedback.value(x));
        // s after the blend is affine in the blend: the largest share of the explicit forces
        // that keeps every leg within its bound.
        let mut share: f64 = 1.0;
        for i in 0..6 {
            let side = s[i].signum();
            let (near, far, bound) = (side * step.x[i], side * s_explicit[i], -kappa * s[i].abs());
            if far < bound && near > far {
                share = share.min(((near - bound) / (near - far)).clamp(0.0, 1.0));
            }
        }
        self.bounded_cycles += 1;
        let forces = implicit + (explicit - implicit) * share;
        forces.iter().all(|f| f.is_finite()).then_some(forces)
    }

    /// Forces for feedback `age_s` old at the instant they act (cycle period `period_s`).
    pub fn update(&mut self, m: &Measurement, r: &JointReference, period_s: f64, age_s: f64) -> LawOutput {
        let predicted = self.predict(m, age_s, period_s);
        let seen = predicted.map_or(*m, |p| p.0);
        if predicted.is_none() {
            self.prediction_failures += 1;
        }
        let out = match ftsm_signals(&self.gains, &seen, r) {
            Some(signals) => {
                let bounded = predicted.and_then(|(_, state)| self.bounded_forces(&signals, &state, period_s));
                LawOutput { forces: bounded.unwrap_or_else(|| ftsm_forces(&self.gains, &signals)), sliding: signals.s }
            }
            None => LawOutput { forces: Vector6::from_element(f64::NAN), sliding: Vector6::from_element(f64::NAN) },
        };
        // The drive saturates at the rig's peak force: the model is carried with what acts.
        let max = self.max_force_n;
        self.past_forces[(self.cycles % HISTORY as u64) as usize] = out.forces.map(|f| f.clamp(-max, max));
        self.cycles += 1;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gains::Gains;
    use nalgebra::Vector6;

    fn measurement_of(model: &PlatformDynamics, s: &PlantState) -> Measurement {
        let g = kinematics::inverse_kinematics(model.rig(), &s.pose).unwrap();
        Measurement { q: g.strokes, qd: kinematics::jacobian_from_geometry(&g, &s.pose) * s.rates }
    }

    /// The predictor carries the measured state over the delay under exactly the forces the law
    /// commanded, oldest first, a fraction of a period of the older one first: against an
    /// independent fine-step integration of the same model.
    #[test]
    fn the_prediction_is_the_model_driven_by_the_laws_own_forces() {
        let rig = Rig::paper();
        let gains = Gains::paper();
        let model = PlatformDynamics::new(rig.clone());
        let start = PlantState { pose: Vector6::new(0.12, 0.08, 2.6, 0.02, -0.01, 0.01), rates: Vector6::new(0.05, -0.02, 0.1, 0.01, 0.0, -0.02) };
        let m0 = measurement_of(&model, &start);
        let period = 1e-3;
        for age_cycles in [2.0, 1.4, 0.3] {
            let mut law = FtsmDc::new(gains.ftsm, gains.ftsm_dc, &rig);
            // Two cycles of the law from a state 5 mm off: forces f1 then f2.
            let r = crate::trajectory::JointReference { q: m0.q + Vector6::from_element(0.005), qd: Vector6::zeros(), qdd: Vector6::zeros() };
            let f1 = law.update(&m0, &r, period, 0.0).forces;
            let f2 = law.update(&m0, &r, period, 0.0).forces;
            assert!((f1 - f2).amax() < 1e-9 && f1.amax() > 1e3, "the same input gives the same forces: {f1} {f2}");
            let fine = Rk4Integrator::new(model.clone(), 1e-5);
            let whole = (age_cycles as f64).floor();
            let mut truth = start;
            let fraction = (age_cycles - whole) * period;
            if fraction > 0.0 {
                // The force before the last `whole` periods: f1 if whole == 1, none (zero) if whole == 2.
                let before = if whole >= 2.0 { Vector6::zeros() } else { f1 };
                truth = fine.advance(&truth, &before, fraction).unwrap();
            }
            let forces = [f1, f2];
            for back in (1..=whole as usize).rev() {
                truth = fine.advance(&truth, &forces[2 - back], period).unwrap();
            }
            let (predicted, state) = law.predict(&m0, age_cycles * period, period).unwrap();
            let expected = measurement_of(&model, &truth);
            assert!((state.pose - truth.pose).amax() < 1e-9, "age {age_cycles}: {} vs {}", state.pose, truth.pose);
            assert!((predicted.q - expected.q).amax() < 1e-9 && (predicted.qd - expected.qd).amax() < 1e-7, "age {age_cycles}");
            // And it moved: the prediction is not the measurement.
            assert!((predicted.qd - m0.qd).amax() > 1e-3, "age {age_cycles}");
        }
    }

    #[test]
    fn with_no_delay_and_no_bound_it_is_law_20_exactly() {
        let rig = Rig::paper();
        let mut gains = Gains::paper();
        gains.ftsm_dc.max_overshoot = f64::INFINITY;
        let mut law = FtsmDc::new(gains.ftsm, gains.ftsm_dc, &rig);
        let model = PlatformDynamics::new(rig.clone());
        for k in 0..20 {
            let t = k as f64 * 0.05;
            let s = PlantState { pose: Vector6::new(0.1 + 0.01 * t, 0.1, 2.5 + 0.02 * t, 0.0, 0.01 * t, 0.0), rates: Vector6::new(0.01, 0.0, 0.02, 0.0, 0.01, 0.0) };
            let m = measurement_of(&model, &s);
            let r = crate::trajectory::JointReference { q: m.q + Vector6::from_element(0.001 * (t - 0.5)), qd: Vector6::from_element(0.01), qdd: Vector6::zeros() };
            let expected = ftsm_forces(&gains.ftsm, &ftsm_signals(&gains.ftsm, &m, &r).unwrap());
            assert_eq!(law.update(&m, &r, 1e-3, 0.0).forces, expected, "cycle {k}");
        }
        assert_eq!(law.bounded_cycles, 0);
    }

    #[test]
    fn the_bound_keeps_the_models_sliding_variable_from_crossing_further_than_allowed() {
        // Near the surface the explicit law's gain overshoots s = 0 many times over in one period;
        // bounded, the nominal model's s at the period's end lies at most κ·|s| beyond it. (At
        // the centred pose, with K^G holding the weight, the model has no drift of its own that
        // could carry s across: what crosses is the feedback's overshoot.)
        let rig = Rig::paper();
        let mut gains = Gains::paper();
        let model = PlatformDynamics::new(rig.clone());
        let state = PlantState::at_rest(Vector6::new(0.0, 0.0, 2.5, 0.0, 0.0, 0.0));
        let hold = model.holding_forces(&state.pose).unwrap();
        assert!((hold.max() - hold.min()) < 1e-4 * hold.max(), "the centred pose loads the legs equally (to Table 1's rounding): {hold}");
        gains.ftsm.kg = hold[0];
        gains.ftsm_dc.max_overshoot = 1.0;
        let m = measurement_of(&model, &state);
        let form = model.joint_space_form(&state).unwrap();
        let kappa = gains.ftsm_dc.max_overshoot;
        for offset in [1e-5, 5e-5, 2e-4] {
            let r = crate::trajectory::JointReference { q: m.q + Vector6::new(offset, -offset, 0.5 * offset, 0.0, offset, -0.3 * offset), qd: Vector6::zeros(), qdd: Vector6::zeros() };
            let signals = ftsm_signals(&gains.ftsm, &m, &r).unwrap();
            let mut law = FtsmDc::new(gains.ftsm, gains.ftsm_dc, &rig);
            let forces = law.update(&m, &r, 1e-3, 0.0).forces;
            let after = |f: &Vector6<f64>| signals.s + form.mass_matrix.cholesky().unwrap().solve(&(f - form.bias)) * 1e-3;
            let explicit = after(&ftsm_forces(&gains.ftsm, &signals));
            let bounded = after(&forces);
            let crossed = |s_next: &Vector6<f64>| (0..6).map(|i| -signals.s[i].signum() * s_next[i] / signals.s[i].abs()).fold(f64::MIN, f64::max);
            assert!(crossed(&explicit) > kappa, "offset {offset}: the explicit step should overshoot ({})", crossed(&explicit));
            assert!(crossed(&bounded) <= kappa + 1e-6, "offset {offset}: crossed by {} of |s|", crossed(&bounded));
            assert_eq!(law.bounded_cycles, 1);
        }
    }
}
