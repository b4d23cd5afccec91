//! The proposed law of the paper: the synchronisation error (eq. (8)), the coupling error and
//! the non-singular fast terminal sliding surface (eqs. (9)–(14)), and law (20). Pure: no I/O, no
//! allocation.

use nalgebra::{Matrix6, Vector6};

use crate::gains::FtsmGains;
use crate::trajectory::JointReference;

/// What the controller knows about the legs in one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    pub q: Vector6<f64>,
    pub qd: Vector6<f64>,
}

/// Forces plus the law's internal signals worth recording.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawOutput {
    pub forces: Vector6<f64>,
    /// The law's sliding variable (s for FTSM, r̃ for ASSTC, zero for PID).
    pub sliding: Vector6<f64>,
}

/// The cyclic neighbour matrix of eq. (8): 2 on the diagonal, −1 for the two neighbours.
pub fn cyclic_laplacian() -> Matrix6<f64> {
    let mut s = Matrix6::zeros();
    for i in 0..6 {
        s[(i, i)] = 2.0;
        s[(i, (i + 1) % 6)] = -1.0;
        s[(i, (i + 5) % 6)] = -1.0;
    }
    s
}

/// Coupling coefficients c = 1/q_d and their first two time derivatives.
#[derive(Debug, Clone, Copy)]
pub struct Coupling {
    pub c: Vector6<f64>,
    pub c_rate: Vector6<f64>,
    pub c_acc: Vector6<f64>,
}

pub fn coupling(r: &JointReference) -> Coupling {
    let c = r.q.map(|q| 1.0 / q);
    let c_rate = Vector6::from_fn(|i, _| -r.qd[i] / (r.q[i] * r.q[i]));
    let c_acc = Vector6::from_fn(|i, _| -r.qdd[i] / (r.q[i] * r.q[i]) + 2.0 * r.qd[i] * r.qd[i] / r.q[i].powi(3));
    Coupling { c, c_rate, c_acc }
}

/// The synchronisation error of eq. (8)/(9): ε = T·e, T = S·diag(1/q_d), e = q − q_d.
pub fn synchronisation_error(m: &Measurement, r: &JointReference) -> Vector6<f64> {
    let e = m.q - r.q;
    cyclic_laplacian() * e.component_div(&r.q)
}

/// |x|^p·sign(x), elementwise.
fn sig(v: &Vector6<f64>, p: f64) -> Vector6<f64> {
    // f64::signum(0.0) is 1, so zero needs its own case.
    v.map(|x| if x == 0.0 { 0.0 } else { x.abs().powf(p).copysign(x) })
}

/// The signals of the proposed law at one instant (eqs. (8)–(14)).
#[derive(Debug, Clone, Copy)]
pub struct FtsmSignals {
    pub e: Vector6<f64>,
    pub epsilon: Vector6<f64>,
    /// Coupling position error E = (I + γT)·e.
    pub coupling_error: Vector6<f64>,
    pub coupling_error_rate: Vector6<f64>,
    pub r_rate: Vector6<f64>,
    pub r_acc: Vector6<f64>,
    pub s: Vector6<f64>,
}

/// Computes E, ṙ, r̈ and s. `None` if I + γT is singular (rejected before a run starts).
///
/// r̈ is the true time derivative of ṙ: with A = I + γT and w = γṪe + Λ1·E + Λ2·sig(E)^α,
/// ṙ = q̇_d − A⁻¹w, so r̈ = q̈_d + A⁻¹·γṪ·A⁻¹·w − A⁻¹·ẇ with ẇ = γ(T̈e + Ṫė) + Λ1·Ė + Λ2·E_r
/// (eq. (13) as printed has γT̈ė in place of γ(T̈e + Ṫė)).
pub fn ftsm_signals(g: &FtsmGains, m: &Measurement, r: &JointReference) -> Option<FtsmSignals> {
    let lap = cyclic_laplacian();
    let k = coupling(r);
    let t = lap * Matrix6::from_diagonal(&k.c);
    let t_rate = lap * Matrix6::from_diagonal(&k.c_rate);
    let t_acc = lap * Matrix6::from_diagonal(&k.c_acc);
    let e = m.q - r.q;
    let e_rate = m.qd - r.qd;
    let a = Matrix6::identity() + t * g.gamma;
    let a_inv = a.try_inverse()?;
    let big_e = a * e;
    let big_e_rate = a * e_rate + t_rate * e * g.gamma;
    // E_r of eq. (12): α|E|^(α−1)·Ė, zero where E_i = 0.
    let e_r = Vector6::from_fn(|i, _| {
        if big_e[i] == 0.0 {
            0.0
        } else {
            g.alpha * big_e[i].abs().powf(g.alpha - 1.0) * big_e_rate[i]
        }
    });
    let w = t_rate * e * g.gamma + big_e * g.lambda1 + sig(&big_e, g.alpha) * g.lambda2;
    let w_rate = (t_acc * e + t_rate * e_rate) * g.gamma + big_e_rate * g.lambda1 + e_r * g.lambda2;
    let r_rate = r.qd - a_inv * w;
    let r_acc = r.qdd + a_inv * (t_rate * (a_inv * w)) * g.gamma - a_inv * w_rate;
    Some(FtsmSignals {
        e,
        epsilon: t * e,
        coupling_error: big_e,
        coupling_error_rate: big_e_rate,
        r_rate,
        r_acc,
        s: m.qd - r_rate,
    })
}

/// Law (20), with tanh(s/φ) for sign(s) (Remark 15).
pub fn ftsm_forces(g: &FtsmGains, sig_s: &FtsmSignals) -> Vector6<f64> {
    let s = &sig_s.s;
    let robust = g.delta_m * sig_s.r_acc.norm() + g.delta_c * sig_s.r_rate.norm() + g.delta_g;
    -sig(s, g.beta) * g.k1 - s * g.k2 + sig_s.r_acc * g.km + sig_s.r_rate * g.kc + Vector6::from_element(g.kg)
        - s.map(|x| (x / g.phi).tanh()) * robust
}

/// The proposed law (20) as a stateless law value.
#[derive(Debug, Clone, Copy)]
pub struct Ftsm {
    pub gains: FtsmGains,
}

impl Ftsm {
    pub fn update(&mut self, m: &Measurement, r: &JointReference) -> LawOutput {
        match ftsm_signals(&self.gains, m, r) {
            Some(s) => LawOutput { forces: ftsm_forces(&self.gains, &s), sliding: s.s },
            // Excluded by `check_reference` before a run; NaN forces are caught by the caller.
            None => LawOutput { forces: Vector6::from_element(f64::NAN), sliding: Vector6::from_element(f64::NAN) },
        }
    }
}
