//! Reference trajectories: the paper's section-4 pose trajectory and its joint-space image.

use hexapod_model::kinematics::{self, KinematicsError};
use hexapod_model::Rig;
use nalgebra::Vector6;

/// A scalar piecewise-linear function of time through breakpoints, constant outside them.
#[derive(Debug, Clone, PartialEq)]
pub struct PiecewiseLinear {
    /// (t, value), strictly increasing in t.
    points: Vec<(f64, f64)>,
}

impl PiecewiseLinear {
    pub fn new(points: Vec<(f64, f64)>) -> PiecewiseLinear {
        assert!(!points.is_empty() && points.windows(2).all(|w| w[0].0 < w[1].0), "breakpoints must increase");
        PiecewiseLinear { points }
    }

    /// Index of the segment [t_k, t_k+1) that holds t (a corner belongs to the new segment), or None outside.
    fn segment(&self, t: f64) -> Option<usize> {
        if t < self.points[0].0 || t >= self.points[self.points.len() - 1].0 {
            return None;
        }
        // Few breakpoints: a linear scan allocates nothing and is fast enough.
        (0..self.points.len() - 1).find(|&k| t < self.points[k + 1].0)
    }

    pub fn value(&self, t: f64) -> f64 {
        match self.segment(t) {
            Some(k) => {
                let ((t0, v0), (t1, v1)) = (self.points[k], self.points[k + 1]);
                v0 + (v1 - v0) * (t - t0) / (t1 - t0)
            }
            None if t < self.points[0].0 => self.points[0].1,
            None => self.points[self.points.len() - 1].1,
        }
    }

    /// Slope; at a corner, the slope of the segment that starts there.
    pub fn slope(&self, t: f64) -> f64 {
        match self.segment(t) {
            Some(k) => {
                let ((t0, v0), (t1, v1)) = (self.points[k], self.points[k + 1]);
                (v1 - v0) / (t1 - t0)
            }
            None => 0.0,
        }
    }

    /// ∫ from the first breakpoint to t (a constant before it is extended backwards).
    fn integral(&self, t: f64) -> f64 {
        let first = self.points[0];
        if t <= first.0 {
            return first.1 * (t - first.0);
        }
        let mut total = 0.0;
        for w in self.points.windows(2) {
            let ((t0, v0), (t1, v1)) = (w[0], w[1]);
            if t <= t0 {
                return total;
            }
            let end = t.min(t1);
            let v_end = v0 + (v1 - v0) * (end - t0) / (t1 - t0);
            total += 0.5 * (v0 + v_end) * (end - t0);
            if t <= t1 {
                return total;
            }
        }
        let last = self.points[self.points.len() - 1];
        total + last.1 * (t - last.0)
    }

    /// The function averaged over a window of width `w` centred on t (w > 0): C¹ with parabolic
    /// blends of width w at every corner. Returns value, first and second derivative.
    pub fn smoothed(&self, t: f64, w: f64) -> (f64, f64, f64) {
        let (a, b) = (t - 0.5 * w, t + 0.5 * w);
        let value = (self.integral(b) - self.integral(a)) / w;
        let rate = (self.value(b) - self.value(a)) / w;
        let acc = (self.slope(b) - self.slope(a)) / w;
        (value, rate, acc)
    }
}

/// A desired pose and its first two time derivatives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseReference {
    pub pose: Vector6<f64>,
    pub rates: Vector6<f64>,
    pub accelerations: Vector6<f64>,
}

/// Desired joint coordinates (strokes) and their derivatives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointReference {
    pub q: Vector6<f64>,
    pub qd: Vector6<f64>,
    pub qdd: Vector6<f64>,
}

/// A pose trajectory with each coordinate piecewise linear in time: the paper's section-4
/// trajectory, or a constant pose (set-point runs and tests).
#[derive(Debug, Clone, PartialEq)]
pub struct PaperTrajectory {
    axes: [PiecewiseLinear; 6],
    /// Width of the corner blends (s); None is the paper's sharp-cornered trajectory.
    pub corner_blend_s: Option<f64>,
}

impl PaperTrajectory {
    /// Holds one pose for ever.
    pub fn constant(pose: Vector6<f64>) -> PaperTrajectory {
        PaperTrajectory { axes: std::array::from_fn(|k| PiecewiseLinear::new(vec![(0.0, pose[k])])), corner_blend_s: None }
    }

    /// The paper's trajectory (X, Y, Z, α piecewise linear, β = γ = 0).
    pub fn new(corner_blend_s: Option<f64>) -> PaperTrajectory {
        let pl = PiecewiseLinear::new;
        PaperTrajectory {
            axes: [
                pl(vec![(0.0, 0.1), (1.0, 0.1), (2.0, 0.3), (3.0, 0.3), (4.0, 0.1)]),
                pl(vec![(0.0, 0.1), (2.0, 0.1), (3.0, 0.3), (4.0, 0.3), (5.0, 0.1)]),
                pl(vec![(0.0, 2.5), (1.0, 3.0)]),
                pl(vec![(0.0, 0.0), (1.0, 0.0), (5.0, 0.1)]),
                pl(vec![(0.0, 0.0)]),
                pl(vec![(0.0, 0.0)]),
            ],
            corner_blend_s,
        }
    }

    pub fn pose(&self, t: f64) -> PoseReference {
        let mut r = PoseReference { pose: Vector6::zeros(), rates: Vector6::zeros(), accelerations: Vector6::zeros() };
        for (k, axis) in self.axes.iter().enumerate() {
            match self.corner_blend_s {
                Some(w) if w > 0.0 => {
                    let (v, d, dd) = axis.smoothed(t, w);
                    r.pose[k] = v;
                    r.rates[k] = d;
                    r.accelerations[k] = dd;
                }
                // Sharp corners: the new segment's slope, impulses dropped (P̈ = 0).
                _ => {
                    r.pose[k] = axis.value(t);
                    r.rates[k] = axis.slope(t);
                }
            }
        }
        r
    }

    /// q_d = l(P_d) − L0, q̇_d = J·Ṗ_d, q̈_d = J·P̈_d + J̇·Ṗ_d.
    pub fn joints(&self, rig: &Rig, t: f64) -> Result<JointReference, KinematicsError> {
        let p = self.pose(t);
        joint_reference(rig, &p)
    }
}

pub fn joint_reference(rig: &Rig, p: &PoseReference) -> Result<JointReference, KinematicsError> {
    let g = kinematics::inverse_kinematics(rig, &p.pose)?;
    let j = kinematics::jacobian_from_geometry(&g, &p.pose);
    Ok(JointReference {
        q: g.strokes,
        qd: j * p.rates,
        qdd: j * p.accelerations + kinematics::jacobian_rate_times_rates(&g, &p.pose, &p.rates),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_trajectory_has_the_stated_values() {
        let tr = PaperTrajectory::new(None);
        let p = tr.pose(0.0).pose;
        assert_eq!([p[0], p[1], p[2], p[3]], [0.1, 0.1, 2.5, 0.0]);
        let p = tr.pose(2.5).pose;
        // X = 0.3, Y = 0.2·2.5 − 0.3, Z = 3, α = 0.025·2.5 − 0.025
        assert!((p[0] - 0.3).abs() < 1e-12 && (p[1] - 0.2).abs() < 1e-12);
        assert!((p[2] - 3.0).abs() < 1e-12 && (p[3] - 0.0375).abs() < 1e-12);
        let p = tr.pose(6.0).pose;
        assert!((p[0] - 0.1).abs() < 1e-12 && (p[1] - 0.1).abs() < 1e-12 && (p[3] - 0.1).abs() < 1e-12);
        // At the corner t = 1, the new segment's slope.
        let r = tr.pose(1.0).rates;
        assert!((r[0] - 0.2).abs() < 1e-12 && r[2] == 0.0 && (r[3] - 0.025).abs() < 1e-12, "{r}");
    }

    #[test]
    fn joint_reference_derivatives_match_finite_differences() {
        let rig = Rig::paper();
        for blend in [None, Some(0.1)] {
            let tr = PaperTrajectory::new(blend);
            for &t in &[0.5, 1.5, 2.3, 3.7, 4.4] {
                let h = 1e-5;
                let q = |t: f64| tr.joints(&rig, t).unwrap();
                let r = q(t);
                let fd_qd = (q(t + h).q - q(t - h).q) / (2.0 * h);
                let fd_qdd = (q(t + h).qd - q(t - h).qd) / (2.0 * h);
                assert!((r.qd - fd_qd).amax() < 1e-7, "t {t}: {} vs {fd_qd}", r.qd);
                assert!((r.qdd - fd_qdd).amax() < 1e-5, "t {t}: {} vs {fd_qdd}", r.qdd);
            }
        }
    }

    #[test]
    fn strokes_stay_inside_the_paper_range_and_away_from_zero() {
        // Strokes from 0.25 m (Fig. 3 of the paper starts near 0.2 m): never zero (assumption A1)
        // and inside the actuator's stroke limits.
        let rig = Rig::paper();
        let tr = PaperTrajectory::new(None);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for k in 0..=6000 {
            let q = tr.joints(&rig, k as f64 * 1e-3).unwrap().q;
            lo = lo.min(q.min());
            hi = hi.max(q.max());
        }
        assert!(lo > 0.2 && hi < rig.stroke_max_m, "strokes in [{lo}, {hi}]");
    }

    #[test]
    fn smoothing_blends_corners_continuously() {
        let tr = PaperTrajectory::new(Some(0.2));
        let before = tr.pose(1.0 - 1e-9).rates[0];
        let after = tr.pose(1.0 + 1e-9).rates[0];
        assert!((before - after).abs() < 1e-6);
        // Away from corners, the smoothed trajectory equals the sharp one.
        let sharp = PaperTrajectory::new(None);
        assert!((tr.pose(2.5).pose - sharp.pose(2.5).pose).amax() < 1e-12);
    }
}
