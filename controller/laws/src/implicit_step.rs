//! The implicit (backward-Euler) discretisation of law (20)'s sliding-variable feedback, after
//! Acary & Brogliato (2010): the feedback is evaluated at the sliding variable it produces at the
//! end of the sampling period, not at the one measured at its start.
//!
//! Over one period T under the nominal model M·q̈ + b = τ (b: velocity products and gravity),
//! with ṙ held over the period and τ = u_eq − F(s_next), F the law's feedback, s_next solves
//!
//!   F(x) + A·x = c,   A = M/T,   c = A·s + u_eq − b.
//!
//! F is diagonal and strictly increasing and A is symmetric positive definite, so the solution is
//! unique (it minimises a strictly convex function) and lies on the near side of s = 0, where
//! the explicit law's high gain near the surface overshoots it: that overshoot is the
//! discretisation chattering which a delay, or a plant lighter than the model, turns into kN per
//! cycle.

use nalgebra::{Matrix6, Vector6};

/// Law (20)'s feedback on the sliding variable, one leg: F(x) = K1·sig(x)^β + K2·x + R·tanh(x/φ).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlidingFeedback {
    pub k1: f64,
    pub k2: f64,
    pub beta: f64,
    /// R = Δ^M·‖r̈‖ + Δ^C·‖ṙ‖ + Δ^G at this instant.
    pub robust: f64,
    /// The boundary layer of tanh(x/φ) for sign(x) (Remark 15).
    pub phi: f64,
}

impl SlidingFeedback {
    pub fn value(&self, x: f64) -> f64 {
        let power = if x == 0.0 { 0.0 } else { x.abs().powf(self.beta).copysign(x) };
        self.k1 * power + self.k2 * x + self.robust * (x / self.phi).tanh()
    }

    /// dF/dx for x > 0 (F is odd, so |x| gives the slope anywhere but 0).
    fn slope(&self, y: f64) -> f64 {
        let sech = 1.0 / (y / self.phi).cosh();
        self.k1 * self.beta * y.powf(self.beta - 1.0) + self.k2 + self.robust / self.phi * sech * sech
    }

    /// Solves F(y) + a·y = b (a > 0). g(y) = F(y) + a·y − |b| is increasing and concave for
    /// y > 0, so Newton started left of the root climbs to it without overshooting; the root has
    /// the sign of b.
    pub fn solve_scalar(&self, a: f64, b: f64) -> f64 {
        let z = b.abs();
        if z == 0.0 {
            return 0.0;
        }
        let g = |y: f64| self.value(y) + a * y - z;
        // Left of the root: there K1·y^β < z/2 and (K2 + a + R/φ)·y < z/2 (tanh x ≤ x), so g < 0.
        let linear = self.k2 + a + self.robust / self.phi;
        let mut y = (z / (2.0 * self.k1)).powf(1.0 / self.beta).min(z / (2.0 * linear));
        for _ in 0..MAX_SCALAR_ITERATIONS {
            let gy = g(y);
            if gy >= 0.0 {
                break;
            }
            let step = -gy / (self.slope(y) + a);
            y += step;
            if step <= 1e-13 * y {
                break;
            }
        }
        y.copysign(b)
    }
}

const MAX_SCALAR_ITERATIONS: usize = 100;
/// Gauss–Seidel sweeps at most (the coupled legs' mass matrix is well conditioned at the rig's
/// poses: a handful suffice; the bound keeps the cycle's time bounded).
pub const MAX_SWEEPS: usize = 200;

/// The solution of F(x) + A·x = c and how it was reached.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImplicitStep {
    pub x: Vector6<f64>,
    pub sweeps: usize,
    /// max |F(x) + A·x − c| per leg (N) at the end.
    pub residual_n: f64,
}

/// Nonlinear Gauss–Seidel on F(x) + A·x = c from `start`: each sweep solves leg i's scalar
/// equation with the other legs' latest values. Converges for symmetric positive definite A
/// (it is coordinate descent on a strictly convex function).
pub fn solve(f: &[SlidingFeedback; 6], a: &Matrix6<f64>, c: &Vector6<f64>, start: &Vector6<f64>, tolerance: f64) -> ImplicitStep {
    let mut x = *start;
    let mut sweeps = 0;
    while sweeps < MAX_SWEEPS {
        sweeps += 1;
        let mut change: f64 = 0.0;
        for i in 0..6 {
            let coupling: f64 = (0..6).filter(|&j| j != i).map(|j| a[(i, j)] * x[j]).sum();
            let xi = f[i].solve_scalar(a[(i, i)], c[i] - coupling);
            change = change.max((xi - x[i]).abs());
            x[i] = xi;
        }
        if change <= tolerance {
            break;
        }
    }
    let residual = Vector6::from_fn(|i, _| f[i].value(x[i])) + a * x - c;
    ImplicitStep { x, sweeps, residual_n: residual.amax() }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feedback(robust: f64) -> SlidingFeedback {
        SlidingFeedback { k1: 50_000.0, k2: 50_000.0, beta: 0.6, robust, phi: 1e-3 }
    }

    #[test]
    fn the_scalar_root_solves_its_equation_on_both_sides_and_at_zero() {
        let f = feedback(300.0);
        for &(a, b) in &[(2e5, 1.0), (2e5, -1.0), (1e4, 5e3), (1e6, 1e-6), (3e5, -2e4), (1.0, 1e5)] {
            let y = f.solve_scalar(a, b);
            assert_eq!(y.signum(), b.signum());
            let r = f.value(y) + a * y - b;
            assert!(r.abs() < 1e-9 * b.abs().max(1.0), "a {a} b {b}: y {y} residual {r}");
        }
        assert_eq!(f.solve_scalar(2e5, 0.0), 0.0);
    }

    #[test]
    fn the_coupled_step_solves_its_equation() {
        // A symmetric positive definite coupling like a platform's joint-space mass / T.
        let base = Matrix6::from_fn(|i, j| if i == j { 1.0 } else { 0.6 * (-(i as f64 - j as f64).abs() / 2.0).exp() });
        let a = base * base.transpose() * 2e5;
        let f = [feedback(250.0); 6];
        let c = Vector6::new(3e3, -2e3, 50.0, -10.0, 8e3, 0.0);
        let step = solve(&f, &a, &c, &Vector6::zeros(), 1e-12);
        assert!(step.sweeps < MAX_SWEEPS, "did not converge: {step:?}");
        assert!(step.residual_n < 1e-6, "{step:?}");
    }

    #[test]
    fn backward_euler_does_not_overshoot_where_the_explicit_step_does() {
        // ṡ = −F(s)/m with m·(x − s)/T = −F(x): x lies between 0 and s (no overshoot, however
        // high the gain), while the explicit step s − T·F(s)/m crosses the surface.
        let f = feedback(300.0);
        let (m, t) = (150.0, 1e-3);
        for &s in &[1e-4, 1e-3, 0.02, 0.1, -0.05] {
            let x = f.solve_scalar(m / t, m / t * s);
            assert!(x * s >= 0.0 && x.abs() < s.abs(), "s {s}: implicit {x}");
            let explicit = s - t * f.value(s) / m;
            assert!(explicit * s < 0.0, "s {s}: the explicit step {explicit} should overshoot here");
        }
    }
}
