//! The control laws as pure functions of (measurement, reference) → forces: the paper's
//! baselines here (ASSTC, PID), the proposed law in `ftsm`, its delay-aware variant in
//! `delay_compensated`, and the dispatch over all four.
//!
//! No I/O and no allocation: everything is a fixed-size nalgebra value. The laws that integrate
//! (ASSTC, PID) keep their integrator in the law value; `reset` clears it.

use nalgebra::{Matrix6, Vector6};

use hexapod_model::Rig;

pub use crate::delay_compensated::FtsmDc;
pub use crate::ftsm::{coupling, cyclic_laplacian, ftsm_forces, ftsm_signals, synchronisation_error, Coupling, Ftsm, FtsmSignals, LawOutput, Measurement};
use crate::gains::{AsstcGains, PidGains};
use crate::trajectory::JointReference;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LawKind {
    Ftsm,
    /// Law (20) on the state predicted over the feedback's delay (`delay_compensated`).
    FtsmDc,
    Asstc,
    Pid,
}

impl LawKind {
    pub const ALL: [LawKind; 4] = [LawKind::Ftsm, LawKind::FtsmDc, LawKind::Asstc, LawKind::Pid];
    /// The paper's three laws (Table 3).
    pub const PAPER: [LawKind; 3] = [LawKind::Ftsm, LawKind::Asstc, LawKind::Pid];

    pub fn name(self) -> &'static str {
        match self {
            LawKind::Ftsm => "ftsm",
            LawKind::FtsmDc => "ftsm-dc",
            LawKind::Asstc => "asstc",
            LawKind::Pid => "pid",
        }
    }

    pub fn parse(s: &str) -> Result<LawKind, UnknownLaw> {
        LawKind::ALL.into_iter().find(|k| k.name() == s).ok_or_else(|| UnknownLaw(s.to_string()))
    }
}

/// ASSTC (Appendix C, Sun et al. 2006). Readings of the garbled appendix, in Sun's sign
/// convention e = q_d − q (the appendix's Δq):
/// - (C1) ε̃_i = c_i·e_i − c_{i+1}·e_{i+1}, so ε̃_i − ε̃_{i−1} = (T·e)_i with T of eq. (8).
/// - (C2) e*_i = c_i·e_i + μ∫(ε̃_i − ε̃_{i−1}).
/// - (C3) u_i = c_i·q̇_d,i + ċ_i·Δq_i + μ(ε̃_i − ε̃_{i−1}) + Λ̃·e*_i: the printed "Λe_i" is read as
///   Λ̃·e*_i, so that (C4) r̃_i = u_i − c_i·q̇_i = ė*_i + Λ̃·e*_i is a linear sliding variable of
///   the coupling error (the printed "ė_i + Λe_i" would leave e* out of it).
/// - (C5) τ_i = K̃M·c_i⁻¹(u̇_i − ċ_i·q̇_i) + K̃C·c_i⁻¹·u_i + K̃G + sign(c_i⁻¹r̃_i)·K_N,i
///   + K_r·c_i⁻¹·r̃_i + c_i·K_ε·(ε̃_i − ε̃_{i−1}), with K_N,i = D^M|c_i⁻¹(u̇_i − ċ_i·q̇_i)|
///   + D^C|c_i⁻¹u_i| + D^G; the "c_i^T" of the last term is read as the scalar c_i, and sign(·) is
///   replaced by tanh(·/φ) as for the proposed law, so the comparison is like for like.
#[derive(Debug, Clone, Copy)]
pub struct Asstc {
    pub gains: AsstcGains,
    /// ∫(ε̃_i − ε̃_{i−1}) dt
    sync_integral: Vector6<f64>,
}

impl Asstc {
    pub fn new(gains: AsstcGains) -> Asstc {
        Asstc { gains, sync_integral: Vector6::zeros() }
    }

    pub fn update(&mut self, m: &Measurement, r: &JointReference, dt: f64) -> LawOutput {
        let g = &self.gains;
        let lap = cyclic_laplacian();
        let k = coupling(r);
        let e = r.q - m.q;
        let e_rate = r.qd - m.qd;
        let sync = lap * k.c.component_mul(&e);
        let sync_rate = lap * (k.c_rate.component_mul(&e) + k.c.component_mul(&e_rate));
        let e_star = k.c.component_mul(&e) + self.sync_integral * g.mu;
        let e_star_rate = k.c_rate.component_mul(&e) + k.c.component_mul(&e_rate) + sync * g.mu;
        let u = k.c.component_mul(&r.qd) + k.c_rate.component_mul(&e) + sync * g.mu + e_star * g.lambda;
        let u_rate = k.c_rate.component_mul(&r.qd)
            + k.c.component_mul(&r.qdd)
            + k.c_acc.component_mul(&e)
            + k.c_rate.component_mul(&e_rate)
            + sync_rate * g.mu
            + e_star_rate * g.lambda;
        let sliding = u - k.c.component_mul(&m.qd);
        let mut forces = Vector6::zeros();
        for i in 0..6 {
            let inv_c = 1.0 / k.c[i];
            let acc_term = inv_c * (u_rate[i] - k.c_rate[i] * m.qd[i]);
            let vel_term = inv_c * u[i];
            let robust = g.dm * acc_term.abs() + g.dc * vel_term.abs() + g.dg;
            let slide = inv_c * sliding[i];
            forces[i] = g.km * acc_term + g.kc * vel_term + g.kg + (slide / g.phi).tanh() * robust
                + g.kr * slide
                + k.c[i] * g.keps * sync[i];
        }
        self.sync_integral += sync * dt;
        LawOutput { forces, sliding }
    }
}

/// Joint-space PID on e = q_d − q (no gravity feed-forward, as in the MathWorks demo).
#[derive(Debug, Clone, Copy)]
pub struct Pid {
    pub gains: PidGains,
    integral: Vector6<f64>,
}

impl Pid {
    pub fn new(gains: PidGains) -> Pid {
        Pid { gains, integral: Vector6::zeros() }
    }

    pub fn update(&mut self, m: &Measurement, r: &JointReference, dt: f64) -> LawOutput {
        let e = r.q - m.q;
        let forces = e * self.gains.kp + self.integral * self.gains.ki + (r.qd - m.qd) * self.gains.kd;
        self.integral += e * dt;
        LawOutput { forces, sliding: Vector6::zeros() }
    }
}

/// One of the laws, dispatched without allocation (the delay-compensated law's model is built
/// once, with the law).
#[derive(Debug, Clone)]
pub enum Law {
    Ftsm(Ftsm),
    FtsmDc(Box<FtsmDc>),
    Asstc(Asstc),
    Pid(Pid),
}

impl Law {
    /// `rig` is the nominal model a model-based law may use (the rig file, not the plant).
    pub fn new(kind: LawKind, gains: &crate::gains::Gains, rig: &Rig) -> Law {
        match kind {
            LawKind::Ftsm => Law::Ftsm(Ftsm { gains: gains.ftsm }),
            LawKind::FtsmDc => Law::FtsmDc(Box::new(FtsmDc::new(gains.ftsm, gains.ftsm_dc, rig))),
            LawKind::Asstc => Law::Asstc(Asstc::new(gains.asstc)),
            LawKind::Pid => Law::Pid(Pid::new(gains.pid)),
        }
    }

    pub fn kind(&self) -> LawKind {
        match self {
            Law::Ftsm(_) => LawKind::Ftsm,
            Law::FtsmDc(_) => LawKind::FtsmDc,
            Law::Asstc(_) => LawKind::Asstc,
            Law::Pid(_) => LawKind::Pid,
        }
    }

    /// The γ of the synchronisation (0 for the laws without one).
    pub fn sync_gamma(&self) -> f64 {
        match self {
            Law::Ftsm(l) => l.gains.gamma,
            Law::FtsmDc(l) => l.gains.gamma,
            _ => 0.0,
        }
    }

    /// The law carries its feedback forward to the instant its forces act, so it is to be given
    /// the reference of that instant (the others: the reference of t_k, the cycle's).
    pub fn predicts_to_actuation(&self) -> bool {
        matches!(self, Law::FtsmDc(_))
    }

    /// Forces for cycle period `dt`; `feedback_age_s`: how old the measurement will be when the
    /// forces act (only a delay-aware law uses it).
    pub fn update(&mut self, m: &Measurement, r: &JointReference, dt: f64, feedback_age_s: f64) -> LawOutput {
        match self {
            Law::Ftsm(l) => l.update(m, r),
            Law::FtsmDc(l) => l.update(m, r, dt, feedback_age_s),
            Law::Asstc(l) => l.update(m, r, dt),
            Law::Pid(l) => l.update(m, r, dt),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown law {0:?}: expected ftsm, ftsm-dc, asstc or pid")]
pub struct UnknownLaw(pub String);

/// A reference the proposed law's assumptions exclude.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ReferenceError {
    #[error("reference: q_d of leg {leg} is zero at t = {t_s:.3} s (assumption A1)")]
    ZeroStroke { leg: usize, t_s: f64 },
    #[error("ftsm.gamma: I + γT is singular at t = {t_s:.3} s (condition {condition:.3e})")]
    Singular { t_s: f64, condition: f64 },
}

/// Checks assumptions (A1) and (A3) along a reference before anything moves: q_d ≠ 0 and
/// I + γT non-singular. `samples` yields (t, reference).
pub fn check_reference(
    gamma: f64,
    samples: impl Iterator<Item = (f64, JointReference)>,
) -> Result<(), ReferenceError> {
    for (t, r) in samples {
        if let Some(i) = (0..6).find(|&i| r.q[i].abs() < 1e-6) {
            return Err(ReferenceError::ZeroStroke { leg: i + 1, t_s: t });
        }
        let a = Matrix6::identity() + cyclic_laplacian() * Matrix6::from_diagonal(&r.q.map(|q| 1.0 / q)) * gamma;
        let cond = hexapod_model::kinematics::condition_number(&a);
        if cond > 1e10 {
            return Err(ReferenceError::Singular { t_s: t, condition: cond });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gains::Gains;

    /// A smooth synthetic reference and error, with exact derivatives.
    fn reference_at(t: f64) -> JointReference {
        let q = Vector6::from_fn(|i, _| 0.4 + 0.1 * (t + i as f64).sin());
        let qd = Vector6::from_fn(|i, _| 0.1 * (t + i as f64).cos());
        let qdd = Vector6::from_fn(|i, _| -0.1 * (t + i as f64).sin());
        JointReference { q, qd, qdd }
    }

    fn measurement_at(t: f64) -> Measurement {
        let r = reference_at(t);
        let e = Vector6::from_fn(|i, _| 0.01 * (2.0 * t + 0.7 * i as f64).cos() + 0.003);
        let ed = Vector6::from_fn(|i, _| -0.02 * (2.0 * t + 0.7 * i as f64).sin());
        Measurement { q: r.q + e, qd: r.qd + ed }
    }

    #[test]
    fn r_acc_is_the_time_derivative_of_r_rate() {
        let g = Gains::paper().ftsm;
        for &t in &[0.1, 0.9, 2.0, 3.3] {
            let s = ftsm_signals(&g, &measurement_at(t), &reference_at(t)).unwrap();
            let h = 1e-6;
            let rr = |t: f64| ftsm_signals(&g, &measurement_at(t), &reference_at(t)).unwrap().r_rate;
            let fd = (rr(t + h) - rr(t - h)) / (2.0 * h);
            assert!((s.r_acc - fd).amax() < 1e-5 * fd.amax().max(1.0), "t {t}: {} vs {fd}", s.r_acc);
            // Ė is the derivative of E too.
            let ee = |t: f64| ftsm_signals(&g, &measurement_at(t), &reference_at(t)).unwrap().coupling_error;
            let fd_e = (ee(t + h) - ee(t - h)) / (2.0 * h);
            assert!((s.coupling_error_rate - fd_e).amax() < 1e-7);
        }
    }

    #[test]
    fn zero_coupling_error_means_zero_errors_and_no_nan() {
        let g = Gains::paper().ftsm;
        let r = reference_at(0.3);
        let m = Measurement { q: r.q, qd: r.qd + Vector6::from_element(0.01) };
        let s = ftsm_signals(&g, &m, &r).unwrap();
        assert_eq!(s.coupling_error, Vector6::zeros());
        assert_eq!(s.e, Vector6::zeros());
        assert_eq!(s.epsilon, Vector6::zeros());
        let f = ftsm_forces(&g, &s);
        assert!(f.iter().all(|x| x.is_finite()) && s.r_acc.iter().all(|x| x.is_finite()));
        // And conversely a non-zero E comes from a non-zero e: I + γT is invertible.
        let m2 = Measurement { q: r.q + Vector6::from_element(1e-3), qd: r.qd };
        assert!(ftsm_signals(&g, &m2, &r).unwrap().coupling_error.amax() > 0.0);
    }

    #[test]
    fn sliding_surface_makes_e_decay_in_finite_time() {
        // On s = 0 the coupling error obeys Ė = −Λ1·E − Λ2·sig(E)^α (eq. (16)): check that ṙ is built
        // so that following q̇ = ṙ exactly drives E to zero by the time eq. (18) predicts.
        let g = Gains::paper().ftsm;
        let r = JointReference { q: Vector6::from_element(0.5), qd: Vector6::zeros(), qdd: Vector6::zeros() };
        let mut q = r.q + Vector6::new(0.02, -0.01, 0.015, 0.0, 0.01, -0.02);
        let dt = 1e-5;
        let e0 = (Matrix6::identity() + cyclic_laplacian() * 2.0 * g.gamma) * (q - r.q);
        let worst = e0.amax();
        let (l1, l2, a) = (g.lambda1, g.lambda2, g.alpha);
        let t_reach = (1.0 / (l1 * (1.0 - a))) * ((l1 * worst.powf(1.0 - a) + l2) / l2).ln();
        let mut t = 0.0;
        while t < t_reach * 1.05 {
            let s = ftsm_signals(&g, &Measurement { q, qd: Vector6::zeros() }, &r).unwrap();
            q += s.r_rate * dt;
            t += dt;
        }
        let s = ftsm_signals(&g, &Measurement { q, qd: Vector6::zeros() }, &r).unwrap();
        assert!(s.coupling_error.amax() < 1e-6, "E after {t:.3} s: {}", s.coupling_error);
    }

    #[test]
    fn synchronisation_error_vanishes_for_proportional_errors() {
        // Eq. (7): errors proportional to q_d satisfy the synchronisation goal, so ε = 0.
        let r = reference_at(1.0);
        let m = Measurement { q: r.q * 1.01, qd: r.qd };
        assert!(synchronisation_error(&m, &r).amax() < 1e-15);
        let m = Measurement { q: r.q + Vector6::new(0.01, 0.0, 0.0, 0.0, 0.0, 0.0), qd: r.qd };
        assert!(synchronisation_error(&m, &r)[0] > 0.0);
    }

    #[test]
    fn every_law_pushes_synchronously_lagging_legs_forward() {
        // Errors proportional to q_d (ε = 0, eq. (7)): every leg must be pushed forward. (A single
        // lagging leg is not enough for the proposed law: with γ = 10 the coupling can first move
        // a leg away while E decays, as E = (I + γT)e mixes the legs.)
        let gains = Gains::paper();
        let r = reference_at(0.5);
        let base = Measurement { q: r.q, qd: r.qd };
        let lag = Measurement { q: r.q * 0.98, qd: r.qd };
        for kind in LawKind::ALL {
            let rig = Rig::paper();
            let f0 = Law::new(kind, &gains, &rig).update(&base, &r, 1e-3, 0.0).forces;
            let f1 = Law::new(kind, &gains, &rig).update(&lag, &r, 1e-3, 0.0).forces;
            for i in 0..6 {
                assert!(f1[i] > f0[i] + 100.0, "{kind:?} leg {}: {} vs {}", i + 1, f1[i], f0[i]);
            }
        }
    }

    #[test]
    fn check_reference_rejects_zero_stroke_and_accepts_the_paper() {
        let mut r = reference_at(0.0);
        r.q[4] = 0.0;
        let e = check_reference(10.0, std::iter::once((0.25, r))).unwrap_err().to_string();
        assert!(e.contains("leg 5") && e.contains("A1"), "{e}");
        assert!(check_reference(10.0, std::iter::once((0.0, reference_at(0.0)))).is_ok());
        // All c_i = −0.1 puts the eigenvalue 1 of S at 1 + γ·(−0.1)·1 = 0 for γ = 10.
        let mut r = reference_at(0.0);
        r.q = Vector6::from_element(-10.0);
        let e = check_reference(10.0, std::iter::once((1.5, r))).unwrap_err().to_string();
        assert!(e.contains("ftsm.gamma") && e.contains("singular"), "{e}");
    }
}
