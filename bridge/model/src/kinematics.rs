//! Kinematics of the 6-SPS platform: the one implementation the controller and the emulator share.
//!
//! Pose P = [X, Y, Z, α, β, γ]; R = Rz(γ)·Ry(β)·Rx(α) (about the fixed X, then Y, then Z axes).
//! The joint coordinate is the stroke q_i = l_i − L0, l_i the distance from B_i to the platform
//! joint A_i = p + R·T_i.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

/// Legs of a 6-SPS platform.
pub const LEGS: usize = 6;

/// What the kinematics needs of a rig: where the legs are jointed and their length at zero
/// stroke. (The rig implements it; the kinematics knows no rig file.)
pub trait JointGeometry {
    /// Base joints B_i, fixed frame (m).
    fn base_joints(&self) -> &[Vector3<f64>; LEGS];
    /// Platform joints T_i, moving frame (m).
    fn platform_joints(&self) -> &[Vector3<f64>; LEGS];
    /// Leg length at zero stroke L0 (m).
    fn home_leg_length_m(&self) -> f64;
}

/// Newton–Raphson stops when every leg length residual is below this (m).
pub const FK_TOLERANCE_M: f64 = 1e-12;
/// Newton–Raphson gives up after this many iterations.
pub const FK_MAX_ITERATIONS: usize = 30;
/// Jacobians with a larger condition number are treated as singular.
pub const SINGULAR_CONDITION: f64 = 1e8;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KinematicsError {
    #[error("pose {pose:?}: leg {leg} has zero length")]
    DegenerateLeg { pose: [f64; 6], leg: usize },
    #[error("pose {pose:?}: |β| = π/2 is a singularity of the X-Y-Z angles")]
    EulerSingularity { pose: [f64; 6] },
    #[error("pose {pose:?}: the Jacobian is singular (condition number {condition:.3e})")]
    SingularJacobian { pose: [f64; 6], condition: f64 },
    #[error("forward kinematics did not converge in {iterations} iterations (residual {residual_m:.3e} m)")]
    NotConverged { iterations: usize, residual_m: f64 },
    #[error("non-finite input: {what}")]
    NonFinite { what: &'static str },
}

/// Rotation R = Rz(γ)·Ry(β)·Rx(α).
pub fn rotation(alpha: f64, beta: f64, gamma: f64) -> Matrix3<f64> {
    let (sa, ca) = alpha.sin_cos();
    let (sb, cb) = beta.sin_cos();
    let (sg, cg) = gamma.sin_cos();
    let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, ca, -sa, 0.0, sa, ca);
    let ry = Matrix3::new(cb, 0.0, sb, 0.0, 1.0, 0.0, -sb, 0.0, cb);
    let rz = Matrix3::new(cg, -sg, 0.0, sg, cg, 0.0, 0.0, 0.0, 1.0);
    rz * ry * rx
}

/// The axes the three angle rates turn about, in the base frame: ω = E·[α̇, β̇, γ̇].
/// Columns: Rz·Ry·e_x, Rz·e_y, e_z.
pub fn angular_velocity_matrix(alpha: f64, beta: f64, gamma: f64) -> Matrix3<f64> {
    let _ = alpha; // α turns about the innermost axis: it does not move the axes themselves.
    let (sb, cb) = beta.sin_cos();
    let (sg, cg) = gamma.sin_cos();
    Matrix3::new(cb * cg, -sg, 0.0, cb * sg, cg, 0.0, -sb, 0.0, 1.0)
}

/// Ė·Θ̇: the part of the angular acceleration due to the moving rotation axes.
pub fn angular_velocity_matrix_rate_times_rates(pose: &Vector6<f64>, rates: &Vector6<f64>) -> Vector3<f64> {
    let e = angular_velocity_matrix(pose[3], pose[4], pose[5]);
    let (c1, c2, c3) = (e.column(0).into_owned(), e.column(1).into_owned(), e.column(2).into_owned());
    let (da, db, dg) = (rates[3], rates[4], rates[5]);
    // d(Rz Ry e_x)/dt = γ̇ e_z × c1 + β̇ c2 × c1 ; d(Rz e_y)/dt = γ̇ e_z × c2.
    da * (dg * c3.cross(&c1) + db * c2.cross(&c1)) + db * dg * c3.cross(&c2)
}

pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Everything inverse kinematics knows about one pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegGeometry {
    pub rotation: Matrix3<f64>,
    /// R·T_i: platform joint relative to the platform's centre, base frame.
    pub arms: [Vector3<f64>; LEGS],
    /// Platform joints A_i in the base frame.
    pub platform_joints: [Vector3<f64>; LEGS],
    /// Unit vectors from B_i to A_i.
    pub axes: [Vector3<f64>; LEGS],
    pub lengths: Vector6<f64>,
    /// q = l − L0.
    pub strokes: Vector6<f64>,
}

fn check_pose(pose: &Vector6<f64>) -> Result<(), KinematicsError> {
    if pose.iter().any(|v| !v.is_finite()) {
        return Err(KinematicsError::NonFinite { what: "pose" });
    }
    if pose[4].cos().abs() < 1e-9 {
        return Err(KinematicsError::EulerSingularity { pose: (*pose).into() });
    }
    Ok(())
}

/// Inverse kinematics: P → leg lengths l and strokes q (and the geometry the Jacobian needs).
pub fn inverse_kinematics<G: JointGeometry + ?Sized>(rig: &G, pose: &Vector6<f64>) -> Result<LegGeometry, KinematicsError> {
    check_pose(pose)?;
    let rotation = rotation(pose[3], pose[4], pose[5]);
    let centre = Vector3::new(pose[0], pose[1], pose[2]);
    let mut g = LegGeometry {
        rotation,
        arms: [Vector3::zeros(); LEGS],
        platform_joints: [Vector3::zeros(); LEGS],
        axes: [Vector3::zeros(); LEGS],
        lengths: Vector6::zeros(),
        strokes: Vector6::zeros(),
    };
    for i in 0..LEGS {
        let arm = rotation * rig.platform_joints()[i];
        let joint = centre + arm;
        let leg = joint - rig.base_joints()[i];
        let l = leg.norm();
        if l < 1e-9 {
            return Err(KinematicsError::DegenerateLeg { pose: (*pose).into(), leg: i + 1 });
        }
        g.arms[i] = arm;
        g.platform_joints[i] = joint;
        g.axes[i] = leg / l;
        g.lengths[i] = l;
        g.strokes[i] = l - rig.home_leg_length_m();
    }
    Ok(g)
}

/// J_P with q̇ = J_P·Ṗ. Row i: [u_iᵀ, ((R·T_i) × u_i)ᵀ·E].
pub fn jacobian_from_geometry(g: &LegGeometry, pose: &Vector6<f64>) -> Matrix6<f64> {
    let e = angular_velocity_matrix(pose[3], pose[4], pose[5]);
    let mut j = Matrix6::zeros();
    for i in 0..LEGS {
        let u = g.axes[i];
        let m = g.arms[i].cross(&u).transpose() * e;
        for k in 0..3 {
            j[(i, k)] = u[k];
            j[(i, 3 + k)] = m[k];
        }
    }
    j
}

/// J_P at a pose. Panics only if the pose is degenerate (use `inverse_kinematics` to check first).
pub fn jacobian<G: JointGeometry + ?Sized>(rig: &G, pose: &Vector6<f64>) -> Matrix6<f64> {
    match inverse_kinematics(rig, pose) {
        Ok(g) => jacobian_from_geometry(&g, pose),
        Err(_) => Matrix6::from_element(f64::NAN),
    }
}

/// J̇_P·Ṗ: the stroke acceleration when P̈ = 0 (so q̈ = J_P·P̈ + J̇_P·Ṗ).
pub fn jacobian_rate_times_rates(g: &LegGeometry, pose: &Vector6<f64>, rates: &Vector6<f64>) -> Vector6<f64> {
    let e = angular_velocity_matrix(pose[3], pose[4], pose[5]);
    let omega = e * Vector3::new(rates[3], rates[4], rates[5]);
    let alpha0 = angular_velocity_matrix_rate_times_rates(pose, rates);
    let v_centre = Vector3::new(rates[0], rates[1], rates[2]);
    let mut out = Vector6::zeros();
    for i in 0..LEGS {
        let r = g.arms[i];
        let u = g.axes[i];
        let v_joint = v_centre + omega.cross(&r);
        let a_joint0 = alpha0.cross(&r) + omega.cross(&omega.cross(&r));
        // l̈ = u̇·v_A + u·a_A with u̇ = (I − u uᵀ)·v_A / l.
        let v_perp = v_joint - u * u.dot(&v_joint);
        out[i] = v_perp.norm_squared() / g.lengths[i] + u.dot(&a_joint0);
    }
    out
}

/// 2-norm condition number (σ_max / σ_min); infinite for a singular matrix.
pub fn condition_number(j: &Matrix6<f64>) -> f64 {
    if j.iter().any(|v| !v.is_finite()) {
        return f64::INFINITY;
    }
    let sv = j.singular_values();
    let max = sv.max();
    let min = sv.min();
    if min <= 0.0 {
        f64::INFINITY
    } else {
        max / min
    }
}

/// Forward kinematics q → P by Newton–Raphson from `guess`.
///
/// Converges to |l(P) − l| < 1e-12 m on every leg or reports `NotConverged`; never returns a pose
/// that does not reproduce the strokes.
pub fn forward_kinematics<G: JointGeometry + ?Sized>(rig: &G, strokes: &Vector6<f64>, guess: &Vector6<f64>) -> Result<Vector6<f64>, KinematicsError> {
    if strokes.iter().any(|v| !v.is_finite()) {
        return Err(KinematicsError::NonFinite { what: "strokes" });
    }
    let mut pose = *guess;
    let mut residual = f64::INFINITY;
    for _ in 0..FK_MAX_ITERATIONS {
        let g = inverse_kinematics(rig, &pose)?;
        let error = g.strokes - strokes;
        residual = error.amax();
        if residual < FK_TOLERANCE_M {
            return Ok(pose);
        }
        let j = jacobian_from_geometry(&g, &pose);
        let step = j.lu().solve(&error).ok_or(KinematicsError::SingularJacobian {
            pose: pose.into(),
            condition: f64::INFINITY,
        })?;
        pose -= step;
        if !pose.iter().all(|v| v.is_finite()) {
            break;
        }
    }
    // One more check: the last step may have landed inside the tolerance.
    if let Ok(g) = inverse_kinematics(rig, &pose) {
        residual = (g.strokes - strokes).amax();
        if residual < FK_TOLERANCE_M {
            return Ok(pose);
        }
    }
    Err(KinematicsError::NotConverged { iterations: FK_MAX_ITERATIONS, residual_m: residual })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::Rig;

    fn paper_pose() -> Vector6<f64> {
        Vector6::new(0.1, 0.1, 2.5, 0.03, -0.02, 0.05)
    }

    #[test]
    fn rotation_is_x_then_y_then_z_about_fixed_axes() {
        // A rotation about fixed X by 90° maps y to z; a following one about fixed Z by 90° maps z to z.
        let r = rotation(std::f64::consts::FRAC_PI_2, 0.0, std::f64::consts::FRAC_PI_2);
        let y = r * Vector3::y();
        assert!((y - Vector3::z()).norm() < 1e-12);
        let x = r * Vector3::x();
        assert!((x - Vector3::y()).norm() < 1e-12);
    }

    #[test]
    fn angular_velocity_matrix_matches_rotation_derivative() {
        let p = paper_pose();
        let rates = Vector3::new(0.3, -0.2, 0.5);
        let h = 1e-6;
        let r = |t: f64| rotation(p[3] + t * rates.x, p[4] + t * rates.y, p[5] + t * rates.z);
        let rdot = (r(h) - r(-h)) / (2.0 * h);
        // Ṙ = [ω]× R
        let omega_skew = rdot * r(0.0).transpose();
        let omega = Vector3::new(omega_skew[(2, 1)], omega_skew[(0, 2)], omega_skew[(1, 0)]);
        let expected = angular_velocity_matrix(p[3], p[4], p[5]) * rates;
        assert!((omega - expected).norm() < 1e-8, "{omega} vs {expected}");
    }

    #[test]
    fn jacobian_matches_finite_differences_of_ik() {
        let rig = Rig::paper();
        let p = paper_pose();
        let j = jacobian(&rig, &p);
        let h = 1e-6;
        for k in 0..6 {
            let mut dp = Vector6::zeros();
            dp[k] = h;
            let qp = inverse_kinematics(&rig, &(p + dp)).unwrap().strokes;
            let qm = inverse_kinematics(&rig, &(p - dp)).unwrap().strokes;
            let col = (qp - qm) / (2.0 * h);
            assert!((col - j.column(k)).norm() < 1e-8, "column {k}: {col} vs {}", j.column(k));
        }
    }

    #[test]
    fn jacobian_rate_matches_finite_differences() {
        let rig = Rig::paper();
        let p = paper_pose();
        let rates = Vector6::new(0.2, -0.1, 0.5, 0.04, 0.03, -0.05);
        let g = inverse_kinematics(&rig, &p).unwrap();
        let analytic = jacobian_rate_times_rates(&g, &p, &rates);
        // q(t) along P(t) = p + t·Ṗ has q̈(0) = J̇·Ṗ exactly (P̈ = 0).
        let h = 1e-4;
        let q = |t: f64| inverse_kinematics(&rig, &(p + rates * t)).unwrap().strokes;
        let fd = (q(h) - 2.0 * q(0.0) + q(-h)) / (h * h);
        assert!((analytic - fd).amax() < 1e-6, "{analytic} vs {fd}");
    }

    #[test]
    fn forward_kinematics_round_trips_inverse_kinematics() {
        let rig = Rig::paper();
        let p = paper_pose();
        let q = inverse_kinematics(&rig, &p).unwrap().strokes;
        let guess = p + Vector6::new(0.05, -0.05, 0.1, 0.02, 0.02, -0.02);
        let solved = forward_kinematics(&rig, &q, &guess).unwrap();
        let q2 = inverse_kinematics(&rig, &solved).unwrap().strokes;
        assert!((q2 - q).amax() < 1e-12);
        assert!((solved - p).amax() < 1e-10, "{solved} vs {p}");
    }

    #[test]
    fn unreachable_strokes_are_an_error_not_a_pose() {
        let rig = Rig::paper();
        // Legs of wildly different lengths cannot close the loop at any pose near home.
        let q = Vector6::new(5.0, -2.5, 5.0, -2.5, 5.0, -2.5);
        let r = forward_kinematics(&rig, &q, &rig.home_pose);
        assert!(r.is_err(), "{r:?}");
    }
}
