//! Rigid-body dynamics of the whole 6-SPS mechanism: the platform and twelve leg bodies.
//!
//! Generalised coordinates are the pose P; the equations of motion are obtained by Kane's method
//! (the natural orthogonal complement: every body velocity is a linear map of Ṗ):
//!
//!   M_x(P)·P̈ + h_x(P, Ṗ) = J_Pᵀ·τ,   h_x = (velocity-product terms) + G_x(P).
//!
//! Each leg is two bodies, a lower part hinged at B_i and an upper part hinged at the platform
//! joint A_i, both turning with the leg axis u_i. A leg's spin about its own axis is taken as zero:
//! the parts are axisymmetric, so that spin is dynamically decoupled from everything else and the
//! axial inertia never enters (ω_leg = u × u̇ is always perpendicular to u).

use crate::kinematics::{self, skew, KinematicsError, LegGeometry};
use crate::{Rig, LEGS};
use nalgebra::{Matrix3, Matrix6, SMatrix, Vector3, Vector6};
use std::ops::AddAssign;

type Jac3 = SMatrix<f64, 3, 6>;

/// Velocity maps of the bodies at one pose: body velocity = Jacobian · Ṗ.
#[derive(Clone, Copy)]
struct BodyJacobians {
    geometry: LegGeometry,
    /// Platform angular velocity map ([0 | E]).
    platform_omega: Jac3,
    /// Lower leg part centre of mass.
    lower: [Jac3; LEGS],
    /// Upper leg part centre of mass.
    upper: [Jac3; LEGS],
    /// Leg angular velocity (both parts share it).
    leg_omega: [Jac3; LEGS],
    /// Stroke rates: q̇ = J_P·Ṗ (read by the body-by-body check of the closed form).
    #[cfg_attr(not(test), allow(dead_code))]
    stroke: Matrix6<f64>,
}

fn body_jacobians(rig: &Rig, pose: &Vector6<f64>) -> Result<BodyJacobians, KinematicsError> {
    let g = kinematics::inverse_kinematics(rig, pose)?;
    let e = kinematics::angular_velocity_matrix(pose[3], pose[4], pose[5]);
    let mut platform_omega = Jac3::zeros();
    platform_omega.fixed_view_mut::<3, 3>(0, 3).copy_from(&e);
    let mut lower = [Jac3::zeros(); LEGS];
    let mut upper = [Jac3::zeros(); LEGS];
    let mut leg_omega = [Jac3::zeros(); LEGS];
    let mut stroke = Matrix6::zeros();
    for i in 0..LEGS {
        let u = g.axes[i];
        let l = g.lengths[i];
        // Platform joint velocity: v_A = ṗ + ω × r = [I | −[r]×·E]·Ṗ
        let mut joint = Jac3::zeros();
        joint.fixed_view_mut::<3, 3>(0, 0).copy_from(&Matrix3::identity());
        joint.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-skew(&g.arms[i]) * e));
        // u̇ = (I − u uᵀ)·v_A / l
        let axis_rate = (Matrix3::identity() - u * u.transpose()) * joint / l;
        lower[i] = axis_rate * rig.lower.com_from_joint_m;
        upper[i] = joint - axis_rate * rig.upper.com_from_joint_m;
        leg_omega[i] = skew(&u) * axis_rate;
        stroke.row_mut(i).copy_from(&(u.transpose() * joint));
    }
    Ok(BodyJacobians { geometry: g, platform_omega, lower, upper, leg_omega, stroke })
}

/// Accelerations of the bodies when P̈ = 0 (the velocity-product part).
struct BiasAccelerations {
    platform_alpha: Vector3<f64>,
    lower: [Vector3<f64>; LEGS],
    upper: [Vector3<f64>; LEGS],
    leg_alpha: [Vector3<f64>; LEGS],
}

fn bias_accelerations(rig: &Rig, g: &LegGeometry, e: &Matrix3<f64>, pose: &Vector6<f64>, rates: &Vector6<f64>) -> BiasAccelerations {
    let omega = e * Vector3::new(rates[3], rates[4], rates[5]);
    let platform_alpha = kinematics::angular_velocity_matrix_rate_times_rates(pose, rates);
    let v_centre = Vector3::new(rates[0], rates[1], rates[2]);
    let mut out = BiasAccelerations {
        platform_alpha,
        lower: [Vector3::zeros(); LEGS],
        upper: [Vector3::zeros(); LEGS],
        leg_alpha: [Vector3::zeros(); LEGS],
    };
    for i in 0..LEGS {
        let (r, u, l) = (g.arms[i], g.axes[i], g.lengths[i]);
        let v_joint = v_centre + omega.cross(&r);
        let a_joint = platform_alpha.cross(&r) + omega.cross(&omega.cross(&r));
        let l_rate = u.dot(&v_joint);
        let u_rate = (v_joint - u * l_rate) / l;
        // ü = (a_A − l̈ u − 2 l̇ u̇)/l with l̈ = u̇·v_A + u·a_A
        let l_acc = u_rate.dot(&v_joint) + u.dot(&a_joint);
        let u_acc = (a_joint - u * l_acc - 2.0 * l_rate * u_rate) / l;
        out.lower[i] = u_acc * rig.lower.com_from_joint_m;
        out.upper[i] = a_joint - u_acc * rig.upper.com_from_joint_m;
        out.leg_alpha[i] = u.cross(&u_acc);
    }
    out
}

/// Terms of M_x·P̈ + h_x = J_Pᵀ·τ at one state.
#[derive(Debug, Clone, Copy)]
pub struct TaskSpaceTerms {
    pub mass_matrix: Matrix6<f64>,
    /// Velocity products plus gravity.
    pub bias: Vector6<f64>,
    /// Gravity alone, G_x = ∂V/∂P.
    pub gravity: Vector6<f64>,
    /// J_P (q̇ = J_P·Ṗ).
    pub jacobian: Matrix6<f64>,
    pub strokes: Vector6<f64>,
}

/// Joint-space view of the paper's eq. (3): M(q)·q̈ + C(q, q̇)·q̇ + G(q) = τ.
#[derive(Debug, Clone, Copy)]
pub struct JointSpaceTerms {
    pub mass_matrix: Matrix6<f64>,
    pub coriolis: Matrix6<f64>,
    pub gravity: Vector6<f64>,
}

/// The joint-space form of the equations of motion at one state: τ = M·q̈ + bias, so bias is the
/// force that gives q̈ = 0 (velocity products and gravity).
#[derive(Debug, Clone, Copy)]
pub struct JointSpaceForm {
    pub mass_matrix: Matrix6<f64>,
    pub bias: Vector6<f64>,
}

/// State of the plant: pose and pose rates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantState {
    pub pose: Vector6<f64>,
    pub rates: Vector6<f64>,
}

impl PlantState {
    pub fn at_rest(pose: Vector6<f64>) -> PlantState {
        PlantState { pose, rates: Vector6::zeros() }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DynamicsError {
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
    #[error("the mass matrix is not positive definite at pose {0:?}")]
    MassMatrix([f64; 6]),
    #[error("the Jacobian is singular at pose {0:?}")]
    Singular([f64; 6]),
}

/// A payload fixed to the platform: its mass, its principal moments of inertia about its own
/// centre of mass (platform frame) and where that centre is (platform frame, from the platform's
/// centre). None by default; the laws' model never has one (a campaign's model error).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Payload {
    pub mass_kg: f64,
    pub inertia_kg_m2: Vector3<f64>,
    pub com_m: Vector3<f64>,
}

/// The platform model of a rig.
#[derive(Debug, Clone)]
pub struct PlatformDynamics {
    rig: Rig,
    payload: Payload,
}

/// What a payload adds to M_x, to the velocity-product terms and to G_x.
type PayloadTerms = (Matrix6<f64>, Vector6<f64>, Vector6<f64>);

impl PlatformDynamics {
    pub fn new(rig: Rig) -> PlatformDynamics {
        PlatformDynamics { rig, payload: Payload::default() }
    }

    pub fn with_payload(self, payload: Payload) -> PlatformDynamics {
        PlatformDynamics { payload, ..self }
    }

    /// A rigid body moving with the platform, its centre at arm c = R·c_p: v = [I | −[c]×·E]·Ṗ
    /// = J·Ṗ, ω = E·ṙ. It adds m·JᵀJ + Eᵀ·I_w·E to M_x, m·Jᵀ·(α_b × c + ω × (ω × c)) +
    /// Eᵀ·(I_w·α_b + ω × I_w·ω) to the velocity products (α_b: the platform's angular
    /// acceleration at P̈ = 0) and −m·Jᵀ·g to G_x.
    fn payload_terms(&self, rotation: &Matrix3<f64>, e: &Matrix3<f64>, omega: &Vector3<f64>, alpha_bias: &Vector3<f64>) -> PayloadTerms {
        let p = &self.payload;
        let (mut mass, mut velocity, mut gravity) = (Matrix6::zeros(), Vector6::zeros(), Vector6::zeros());
        if p.mass_kg == 0.0 && p.inertia_kg_m2 == Vector3::zeros() {
            return (mass, velocity, gravity);
        }
        let c = rotation * p.com_m;
        let r = -skew(&c) * e;
        let inertia = rotation * Matrix3::from_diagonal(&p.inertia_kg_m2) * rotation.transpose();
        for k in 0..3 {
            mass[(k, k)] = p.mass_kg;
        }
        mass.fixed_view_mut::<3, 3>(0, 3).copy_from(&(p.mass_kg * r));
        mass.fixed_view_mut::<3, 3>(3, 0).copy_from(&(p.mass_kg * r.transpose()));
        mass.fixed_view_mut::<3, 3>(3, 3).copy_from(&(p.mass_kg * r.transpose() * r + e.transpose() * inertia * e));
        let a = alpha_bias.cross(&c) + omega.cross(&omega.cross(&c));
        velocity.fixed_rows_mut::<3>(0).copy_from(&(p.mass_kg * a));
        velocity.fixed_rows_mut::<3>(3).copy_from(&(p.mass_kg * r.transpose() * a + e.transpose() * (inertia * alpha_bias + omega.cross(&(inertia * omega)))));
        let weight = -p.mass_kg * self.gravity_vector();
        gravity.fixed_rows_mut::<3>(0).copy_from(&weight);
        gravity.fixed_rows_mut::<3>(3).copy_from(&(r.transpose() * weight));
        (mass, velocity, gravity)
    }

    pub fn rig(&self) -> &Rig {
        &self.rig
    }

    fn platform_inertia_world(&self, rotation: &Matrix3<f64>) -> Matrix3<f64> {
        rotation * Matrix3::from_diagonal(&self.rig.platform_inertia_kg_m2) * rotation.transpose()
    }

    fn gravity_vector(&self) -> Vector3<f64> {
        Vector3::new(0.0, 0.0, -self.rig.gravity_m_s2)
    }

    /// M_x, h_x and G_x in closed form per leg (what `task_space_terms_by_bodies` sums body by
    /// body). With J = [I | R] the platform joint's velocity map (R = −[r]×·E), P = I − u·uᵀ and
    /// s = uᵀ·J the stroke row, a leg's parts move with J_lower = a·P·J (a = c_l/l), J_upper =
    /// (I − b·P)·J (b = c_u/l) and J_ω = [u]×·J/l; as P² = P and [u]×ᵀ[u]× = P, the leg adds
    /// (m_u + k)·JᵀJ − k·sᵀs to M_x, k = m_l·a² + m_u·(b² − 2b) + I_t/l², and Jᵀ·w to h_x, with w
    /// a 3-vector. No 3×6 body Jacobian is formed: the plant's step is mostly this function.
    pub fn task_space_terms(&self, state: &PlantState) -> Result<TaskSpaceTerms, DynamicsError> {
        let rig = &self.rig;
        let (pose, rates) = (&state.pose, &state.rates);
        let g = kinematics::inverse_kinematics(rig, pose)?;
        let e = kinematics::angular_velocity_matrix(pose[3], pose[4], pose[5]);
        let b = bias_accelerations(rig, &g, &e, pose, rates);
        let inertia = self.platform_inertia_world(&g.rotation);
        let omega = e * Vector3::new(rates[3], rates[4], rates[5]);
        let gravity_acc = self.gravity_vector();
        let leg_inertia = rig.lower.transverse_inertia_kg_m2 + rig.upper.transverse_inertia_kg_m2;
        let (ml, mu, mp) = (rig.lower.mass_kg, rig.upper.mass_kg, rig.platform_mass_kg);
        let (cl, cu) = (rig.lower.com_from_joint_m, rig.upper.com_from_joint_m);

        // The platform: translation [I | 0], rotation [0 | E].
        let mut mass = Matrix6::zeros();
        for k in 0..3 {
            mass[(k, k)] = mp;
        }
        let rotational = e.transpose() * inertia * e;
        mass.fixed_view_mut::<3, 3>(3, 3).copy_from(&rotational);
        let mut velocity_terms = Vector6::zeros();
        velocity_terms.fixed_rows_mut::<3>(3).copy_from(&(e.transpose() * (inertia * b.platform_alpha + omega.cross(&(inertia * omega)))));
        let mut gravity = Vector6::zeros();
        gravity.fixed_rows_mut::<3>(0).copy_from(&(-mp * gravity_acc));
        let mut jacobian = Matrix6::zeros();
        // Sums over the legs of JᵀJ's blocks (weighted), and of the rows s.
        let (mut sum_r, mut sum_rtr, mut sum_translation) = (Matrix3::zeros(), Matrix3::zeros(), 0.0);
        for i in 0..LEGS {
            let (u, l) = (g.axes[i], g.lengths[i]);
            let r = -skew(&g.arms[i]) * e;
            let (a, bu) = (cl / l, cu / l);
            let k = ml * a * a + mu * (bu * bu - 2.0 * bu) + leg_inertia / (l * l);
            let weight = mu + k;
            sum_translation += weight;
            sum_r += weight * r;
            sum_rtr += weight * r.transpose() * r;
            // s = uᵀ·J = [uᵀ | uᵀ·R]
            let mut row = Vector6::zeros();
            row.fixed_rows_mut::<3>(0).copy_from(&u);
            row.fixed_rows_mut::<3>(3).copy_from(&(r.transpose() * u));
            mass -= k * row * row.transpose();
            jacobian.row_mut(i).copy_from(&row.transpose());
            // h_x: ml·a·P·b_l + mu·(I − b·P)·b_u + (I_t/l)·(α_leg-bias × u); G_x likewise with g.
            let project = |x: &Vector3<f64>| x - u * u.dot(x);
            let w = ml * a * project(&b.lower[i]) + mu * (b.upper[i] - bu * project(&b.upper[i])) + (leg_inertia / l) * b.leg_alpha[i].cross(&u);
            let wg = -(ml * a * project(&gravity_acc) + mu * (gravity_acc - bu * project(&gravity_acc)));
            velocity_terms.fixed_rows_mut::<3>(0).add_assign(&w);
            velocity_terms.fixed_rows_mut::<3>(3).add_assign(&(r.transpose() * w));
            gravity.fixed_rows_mut::<3>(0).add_assign(&wg);
            gravity.fixed_rows_mut::<3>(3).add_assign(&(r.transpose() * wg));
        }
        // Σ weight·JᵀJ = [[Σw·I, Σw·R], [Σw·Rᵀ, Σw·RᵀR]]
        for k in 0..3 {
            mass[(k, k)] += sum_translation;
        }
        mass.fixed_view_mut::<3, 3>(0, 3).add_assign(&sum_r);
        mass.fixed_view_mut::<3, 3>(3, 0).add_assign(&sum_r.transpose());
        mass.fixed_view_mut::<3, 3>(3, 3).add_assign(&sum_rtr);
        let (pm, pv, pg) = self.payload_terms(&g.rotation, &e, &omega, &b.platform_alpha);
        let (mass, velocity_terms, gravity) = (mass + pm, velocity_terms + pv, gravity + pg);
        Ok(TaskSpaceTerms { mass_matrix: mass, bias: velocity_terms + gravity, gravity, jacobian, strokes: g.strokes })
    }

    /// The same terms summed body by body from their velocity maps (the definition): the check
    /// on `task_space_terms`' closed form.
    #[cfg(test)]
    fn task_space_terms_by_bodies(&self, state: &PlantState) -> Result<TaskSpaceTerms, DynamicsError> {
        let rig = &self.rig;
        let (pose, rates) = (&state.pose, &state.rates);
        let j = body_jacobians(rig, pose)?;
        let e = kinematics::angular_velocity_matrix(pose[3], pose[4], pose[5]);
        let b = bias_accelerations(rig, &j.geometry, &e, pose, rates);
        let inertia = self.platform_inertia_world(&j.geometry.rotation);
        let omega = j.platform_omega * rates;
        let gravity_acc = self.gravity_vector();
        let leg_inertia = rig.lower.transverse_inertia_kg_m2 + rig.upper.transverse_inertia_kg_m2;
        let (ml, mu, mp) = (rig.lower.mass_kg, rig.upper.mass_kg, rig.platform_mass_kg);
        let mut mass = Matrix6::zeros();
        for k in 0..3 {
            mass[(k, k)] = mp;
        }
        mass += j.platform_omega.transpose() * inertia * j.platform_omega;
        let mut velocity_terms = j.platform_omega.transpose() * (inertia * b.platform_alpha + omega.cross(&(inertia * omega)));
        let mut gravity = Vector6::zeros();
        gravity.fixed_rows_mut::<3>(0).copy_from(&(-mp * gravity_acc));
        for i in 0..LEGS {
            let (jl, ju, jw) = (&j.lower[i], &j.upper[i], &j.leg_omega[i]);
            mass += ml * jl.transpose() * jl + mu * ju.transpose() * ju + leg_inertia * jw.transpose() * jw;
            // ω_leg ⊥ u, so the leg's inertia acts as its transverse inertia and ω × Iω = 0.
            velocity_terms += ml * jl.transpose() * b.lower[i] + mu * ju.transpose() * b.upper[i] + leg_inertia * jw.transpose() * b.leg_alpha[i];
            gravity -= jl.transpose() * (ml * gravity_acc) + ju.transpose() * (mu * gravity_acc);
        }
        let (pm, pv, pg) = self.payload_terms(&j.geometry.rotation, &e, &omega, &b.platform_alpha);
        let (mass, velocity_terms, gravity) = (mass + pm, velocity_terms + pv, gravity + pg);
        Ok(TaskSpaceTerms { mass_matrix: mass, bias: velocity_terms + gravity, gravity, jacobian: j.stroke, strokes: j.geometry.strokes })
    }

    /// P̈ for prismatic forces τ.
    pub fn pose_acceleration(&self, state: &PlantState, forces: &Vector6<f64>) -> Result<Vector6<f64>, DynamicsError> {
        let t = self.task_space_terms(state)?;
        let rhs = t.jacobian.transpose() * forces - t.bias;
        t.mass_matrix
            .cholesky()
            .map(|c| c.solve(&rhs))
            .ok_or(DynamicsError::MassMatrix(state.pose.into()))
    }

    /// The forces that hold the platform still at `pose`: J_P⁻ᵀ·G_x.
    pub fn holding_forces(&self, pose: &Vector6<f64>) -> Result<Vector6<f64>, DynamicsError> {
        let t = self.task_space_terms(&PlantState::at_rest(*pose))?;
        t.jacobian
            .transpose()
            .lu()
            .solve(&t.gravity)
            .ok_or(DynamicsError::Singular((*pose).into()))
    }

    pub fn kinetic_energy(&self, state: &PlantState) -> Result<f64, DynamicsError> {
        let t = self.task_space_terms(state)?;
        Ok(0.5 * state.rates.dot(&(t.mass_matrix * state.rates)))
    }

    /// Potential energy from the heights of all thirteen centres of mass (independent of G_x).
    pub fn potential_energy(&self, pose: &Vector6<f64>) -> Result<f64, DynamicsError> {
        let rig = &self.rig;
        let g = kinematics::inverse_kinematics(rig, pose)?;
        let mut mass_height = rig.platform_mass_kg * pose[2];
        for i in 0..LEGS {
            let lower = rig.base_joints[i] + g.axes[i] * rig.lower.com_from_joint_m;
            let upper = g.platform_joints[i] - g.axes[i] * rig.upper.com_from_joint_m;
            mass_height += rig.lower.mass_kg * lower.z + rig.upper.mass_kg * upper.z;
        }
        mass_height += self.payload.mass_kg * (pose[2] + (g.rotation * self.payload.com_m).z);
        Ok(rig.gravity_m_s2 * mass_height)
    }

    /// Kinetic energy from the body velocities directly (a check on M_x).
    pub fn kinetic_energy_of_bodies(&self, state: &PlantState) -> Result<f64, DynamicsError> {
        let rig = &self.rig;
        let j = body_jacobians(rig, &state.pose)?;
        let r = &state.rates;
        let v = Vector3::new(r[0], r[1], r[2]);
        let omega = j.platform_omega * r;
        let inertia = self.platform_inertia_world(&j.geometry.rotation);
        let mut t = 0.5 * rig.platform_mass_kg * v.norm_squared() + 0.5 * omega.dot(&(inertia * omega));
        for i in 0..LEGS {
            let (vl, vu, w) = (j.lower[i] * r, j.upper[i] * r, j.leg_omega[i] * r);
            let u = j.geometry.axes[i];
            // Full leg inertia tensor; with zero spin the axial part contributes nothing.
            let tensor = |p: &crate::rig::LegPart| {
                p.transverse_inertia_kg_m2 * (Matrix3::identity() - u * u.transpose())
                    + p.axial_inertia_kg_m2 * u * u.transpose()
            };
            t += 0.5 * rig.lower.mass_kg * vl.norm_squared() + 0.5 * w.dot(&(tensor(&rig.lower) * w));
            t += 0.5 * rig.upper.mass_kg * vu.norm_squared() + 0.5 * w.dot(&(tensor(&rig.upper) * w));
        }
        // The payload: its centre moves with v + ω × c, it turns with the platform.
        let (pl, rotation) = (&self.payload, &j.geometry.rotation);
        let v_payload = v + omega.cross(&(rotation * pl.com_m));
        let payload_inertia = rotation * Matrix3::from_diagonal(&pl.inertia_kg_m2) * rotation.transpose();
        t += 0.5 * pl.mass_kg * v_payload.norm_squared() + 0.5 * omega.dot(&(payload_inertia * omega));
        Ok(t)
    }

    /// C_x with C_x·Ṗ = velocity-product terms and Ṁ_x − 2·C_x skew-symmetric:
    /// C_x = Σ m·J_vᵀ·J̇_v + J_ωᵀ·I·J̇_ω + J_ωᵀ·[ω]×·I·J_ω. The Jacobians depend on P only, so
    /// J̇ is the directional derivative along Ṗ, taken by a central difference.
    pub fn task_space_coriolis(&self, state: &PlantState) -> Result<Matrix6<f64>, DynamicsError> {
        let rig = &self.rig;
        let speed = state.rates.norm();
        if speed == 0.0 {
            return Ok(Matrix6::zeros());
        }
        let h = 1e-6 / speed;
        let j0 = body_jacobians(rig, &state.pose)?;
        let jp = body_jacobians(rig, &(state.pose + state.rates * h))?;
        let jm = body_jacobians(rig, &(state.pose - state.rates * h))?;
        let rate = |a: &Jac3, b: &Jac3| (a - b) / (2.0 * h);
        let omega = j0.platform_omega * state.rates;
        let inertia = self.platform_inertia_world(&j0.geometry.rotation);
        let mut c = j0.platform_omega.transpose()
            * (inertia * rate(&jp.platform_omega, &jm.platform_omega) + skew(&omega) * inertia * j0.platform_omega);
        let leg_inertia = rig.lower.transverse_inertia_kg_m2 + rig.upper.transverse_inertia_kg_m2;
        for i in 0..LEGS {
            let w = j0.leg_omega[i] * state.rates;
            let u = j0.geometry.axes[i];
            let tensor = leg_inertia * (Matrix3::identity() - u * u.transpose())
                + (rig.lower.axial_inertia_kg_m2 + rig.upper.axial_inertia_kg_m2) * u * u.transpose();
            c += rig.lower.mass_kg * j0.lower[i].transpose() * rate(&jp.lower[i], &jm.lower[i])
                + rig.upper.mass_kg * j0.upper[i].transpose() * rate(&jp.upper[i], &jm.upper[i])
                + j0.leg_omega[i].transpose()
                    * (tensor * rate(&jp.leg_omega[i], &jm.leg_omega[i]) + skew(&w) * tensor * j0.leg_omega[i]);
        }
        Ok(c)
    }

    /// The joint-space view of eq. (3) at a state given by its pose and rates.
    ///
    /// With K = J_P⁻¹: M = Kᵀ·M_x·K, C = Kᵀ·(C_x − M_x·K·J̇_P)·K, G = Kᵀ·G_x.
    pub fn joint_space_terms(&self, state: &PlantState) -> Result<JointSpaceTerms, DynamicsError> {
        let t = self.task_space_terms(state)?;
        let inverse = t.jacobian.try_inverse().ok_or(DynamicsError::Singular(state.pose.into()))?;
        let cx = self.task_space_coriolis(state)?;
        let speed = state.rates.norm();
        let jacobian_rate = if speed == 0.0 {
            Matrix6::zeros()
        } else {
            let h = 1e-6 / speed;
            let jp = kinematics::jacobian(&self.rig, &(state.pose + state.rates * h));
            let jm = kinematics::jacobian(&self.rig, &(state.pose - state.rates * h));
            (jp - jm) / (2.0 * h)
        };
        Ok(JointSpaceTerms {
            mass_matrix: inverse.transpose() * t.mass_matrix * inverse,
            coriolis: inverse.transpose() * (cx - t.mass_matrix * inverse * jacobian_rate) * inverse,
            gravity: inverse.transpose() * t.gravity,
        })
    }

    /// τ = M·q̈ + bias at a state, exactly (no finite differences): with K = J_P⁻¹ and
    /// q̈ = J_P·P̈ + J̇_P·Ṗ, M = Kᵀ·M_x·K and bias = Kᵀ·(h_x − M_x·K·J̇_P·Ṗ).
    pub fn joint_space_form(&self, state: &PlantState) -> Result<JointSpaceForm, DynamicsError> {
        let t = self.task_space_terms(state)?;
        let inverse = t.jacobian.try_inverse().ok_or(DynamicsError::Singular(state.pose.into()))?;
        let g = kinematics::inverse_kinematics(&self.rig, &state.pose)?;
        let stroke_bias = kinematics::jacobian_rate_times_rates(&g, &state.pose, &state.rates);
        Ok(JointSpaceForm {
            mass_matrix: inverse.transpose() * t.mass_matrix * inverse,
            bias: inverse.transpose() * (t.bias - t.mass_matrix * (inverse * stroke_bias)),
        })
    }

    /// The joint-space view at joint coordinates (q, q̇); `guess` seeds forward kinematics.
    pub fn joint_space_terms_at(
        &self,
        strokes: &Vector6<f64>,
        stroke_rates: &Vector6<f64>,
        guess: &Vector6<f64>,
    ) -> Result<JointSpaceTerms, DynamicsError> {
        let pose = kinematics::forward_kinematics(&self.rig, strokes, guess)?;
        let j = kinematics::jacobian(&self.rig, &pose);
        let rates = j.lu().solve(stroke_rates).ok_or(DynamicsError::Singular(pose.into()))?;
        self.joint_space_terms(&PlantState { pose, rates })
    }
}

/// Fixed-step fourth-order Runge–Kutta integrator of the platform under constant forces.
#[derive(Debug, Clone)]
pub struct Rk4Integrator {
    pub dynamics: PlatformDynamics,
    /// Integration step (s); see `DEFAULT_STEP_S`.
    pub step_s: f64,
}

/// Two RK4 steps per 1 ms control period. The platform's motion under forces held over a period
/// is smooth: at this step RK4's error over a period is far below the encoders' 0.15 µm count
/// (`default_step_error_is_far_below_an_encoder_count`), and the closed loop's printed Table 3
/// analogue equals that at 0.1 ms (ten steps, five times the work; docs/model-and-laws.md has
/// the differences). Actuators sub-step on their own.
pub const DEFAULT_STEP_S: f64 = 5e-4;

impl Rk4Integrator {
    pub fn new(dynamics: PlatformDynamics, step_s: f64) -> Rk4Integrator {
        Rk4Integrator { dynamics, step_s }
    }

    fn derivative(&self, s: &PlantState, forces: &Vector6<f64>) -> Result<(Vector6<f64>, Vector6<f64>), DynamicsError> {
        Ok((s.rates, self.dynamics.pose_acceleration(s, forces)?))
    }

    /// One RK4 step of length `dt` with the forces held constant.
    pub fn step_by(&self, s: &PlantState, forces: &Vector6<f64>, dt: f64) -> Result<PlantState, DynamicsError> {
        let shift = |k: &(Vector6<f64>, Vector6<f64>), c: f64| PlantState {
            pose: s.pose + k.0 * c,
            rates: s.rates + k.1 * c,
        };
        let k1 = self.derivative(s, forces)?;
        let k2 = self.derivative(&shift(&k1, dt / 2.0), forces)?;
        let k3 = self.derivative(&shift(&k2, dt / 2.0), forces)?;
        let k4 = self.derivative(&shift(&k3, dt), forces)?;
        Ok(PlantState {
            pose: s.pose + (k1.0 + 2.0 * k2.0 + 2.0 * k3.0 + k4.0) * (dt / 6.0),
            rates: s.rates + (k1.1 + 2.0 * k2.1 + 2.0 * k3.1 + k4.1) * (dt / 6.0),
        })
    }

    /// Advance by `duration` with constant forces, in whole steps plus one shorter last step.
    pub fn advance(&self, s: &PlantState, forces: &Vector6<f64>, duration: f64) -> Result<PlantState, DynamicsError> {
        let mut state = *s;
        let mut left = duration;
        // A relative slack keeps 1 ms / 0.1 ms at ten steps despite rounding.
        while left > self.step_s * 1e-6 {
            let dt = if left < self.step_s * (1.0 + 1e-9) { left } else { self.step_s };
            state = self.step_by(&state, forces, dt)?;
            left -= dt;
        }
        Ok(state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn model() -> PlatformDynamics {
        PlatformDynamics::new(Rig::paper())
    }

    fn holding_pose() -> Vector6<f64> {
        Vector6::new(0.1, 0.1, 2.5, 0.0, 0.0, 0.0)
    }

    /// ∂V/∂P by fourth-order central differences of the potential energy.
    fn potential_gradient(m: &PlatformDynamics, pose: &Vector6<f64>) -> Vector6<f64> {
        let h = 1e-4;
        let mut g = Vector6::zeros();
        for k in 0..6 {
            let mut d = Vector6::zeros();
            d[k] = h;
            let v = |c: f64| m.potential_energy(&(pose + d * c)).unwrap();
            g[k] = (-v(2.0) + 8.0 * v(1.0) - 8.0 * v(-1.0) + v(-2.0)) / (12.0 * h);
        }
        g
    }

    fn total_energy(m: &PlatformDynamics, s: &PlantState) -> f64 {
        m.kinetic_energy(s).unwrap() + m.potential_energy(&s.pose).unwrap()
    }

    fn pose_strategy() -> impl Strategy<Value = Vector6<f64>> {
        (-0.4..0.4f64, -0.4..0.4f64, 2.2..3.2f64, -0.3..0.3f64, -0.3..0.3f64, -0.4..0.4f64)
            .prop_map(|(x, y, z, a, b, c)| Vector6::new(x, y, z, a, b, c))
    }

    fn rates_strategy() -> impl Strategy<Value = Vector6<f64>> {
        (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64, -0.5..0.5f64, -0.5..0.5f64, -0.5..0.5f64)
            .prop_map(|(x, y, z, a, b, c)| Vector6::new(x, y, z, a, b, c))
    }

    #[test]
    fn energy_is_conserved_without_forces() {
        let m = model();
        let rk = Rk4Integrator::new(m.clone(), DEFAULT_STEP_S);
        // Launched upward with some spin; it rises about 0.3 m and falls back within the second.
        let mut s = PlantState {
            pose: Vector6::new(0.05, -0.05, 2.5, 0.02, 0.01, 0.0),
            rates: Vector6::new(0.2, 0.1, 2.5, 0.1, -0.1, 0.2),
        };
        let e0 = total_energy(&m, &s);
        let mut worst: f64 = 0.0;
        for _ in 0..1000 {
            s = rk.advance(&s, &Vector6::zeros(), 1e-3).unwrap();
            worst = worst.max(((total_energy(&m, &s) - e0) / e0).abs());
        }
        // The state must have actually moved for the check to mean anything.
        assert!((s.pose[2] - 2.5).abs() > 0.05 || s.rates[2] < 0.0);
        assert!(worst < 1e-6, "relative energy drift {worst:e}");
    }

    #[test]
    fn gravity_term_is_the_gradient_of_the_potential() {
        let m = model();
        for pose in [holding_pose(), Vector6::new(-0.2, 0.15, 2.8, 0.1, -0.05, 0.2)] {
            let t = m.task_space_terms(&PlantState::at_rest(pose)).unwrap();
            let fd = potential_gradient(&m, &pose);
            assert!((t.gravity - fd).amax() < 1e-4, "{} vs {fd}", t.gravity);
        }
    }

    #[test]
    fn holding_forces_match_virtual_work_and_hold_the_platform() {
        let m = model();
        let pose = holding_pose();
        let tau = m.holding_forces(&pose).unwrap();
        let j = crate::kinematics::jacobian(m.rig(), &pose);
        let virtual_work = j.transpose().lu().solve(&potential_gradient(&m, &pose)).unwrap();
        assert!((tau - virtual_work).amax() < 1e-3, "{tau} vs {virtual_work}");
        // The legs carry the weight: each pushes a few kN.
        assert!(tau.iter().all(|f| *f > 1000.0), "{tau}");
        let rk = Rk4Integrator::new(m, DEFAULT_STEP_S);
        let mut s = PlantState::at_rest(pose);
        for _ in 0..1000 {
            s = rk.advance(&s, &tau, 1e-3).unwrap();
        }
        let moved = (s.pose - pose).fixed_rows::<3>(0).norm();
        assert!(moved < 1e-9, "moved {moved:e} m");
    }

    #[test]
    fn static_forces_of_the_paper_rig_are_a_few_kilonewtons() {
        // A physical sanity check: the legs together carry the weight of everything (about 2080 kg).
        let m = model();
        let tau = m.holding_forces(&holding_pose()).unwrap();
        let j = crate::kinematics::jacobian(m.rig(), &holding_pose());
        let total_vertical: f64 = (0..6).map(|i| tau[i] * j[(i, 2)]).sum();
        let rig = m.rig();
        let weight = rig.gravity_m_s2 * (rig.platform_mass_kg + 6.0 * (rig.lower.mass_kg + rig.upper.mass_kg));
        // Leg weight is carried partly by the base joints, so the legs lift less than the total.
        assert!(total_vertical > rig.gravity_m_s2 * rig.platform_mass_kg && total_vertical < weight);
    }

    #[test]
    fn lagrange_equations_give_the_velocity_product_terms() {
        // h_vel = Ṁ·Ṗ − ∂T/∂P, all from finite differences of M_x: independent of the bias accelerations.
        let m = model();
        let s = PlantState {
            pose: Vector6::new(0.1, -0.05, 2.6, 0.05, -0.04, 0.1),
            rates: Vector6::new(0.3, -0.2, 0.4, 0.2, 0.1, -0.3),
        };
        let t = m.task_space_terms(&s).unwrap();
        let h = 1e-6;
        let mass = |p: Vector6<f64>| m.task_space_terms(&PlantState::at_rest(p)).unwrap().mass_matrix;
        let mdot = (mass(s.pose + s.rates * h) - mass(s.pose - s.rates * h)) / (2.0 * h);
        let mut dt_dp = Vector6::zeros();
        for k in 0..6 {
            let mut d = Vector6::zeros();
            d[k] = h;
            let dm = (mass(s.pose + d) - mass(s.pose - d)) / (2.0 * h);
            dt_dp[k] = 0.5 * s.rates.dot(&(dm * s.rates));
        }
        let expected = mdot * s.rates - dt_dp;
        let velocity_terms = t.bias - t.gravity;
        assert!((velocity_terms - expected).amax() < 1e-3 * expected.amax().max(1.0), "{velocity_terms} vs {expected}");
    }

    /// A heavy payload off the platform's centre against physics, as the bare platform is:
    /// energy kept in free flight, G_x the potential's gradient, the velocity products Lagrange's
    /// from M_x by finite differences, M_x the bodies' kinetic energy, and the holding forces
    /// carrying its weight too.
    #[test]
    fn a_payload_off_centre_obeys_the_same_physics() {
        let payload = Payload { mass_kg: 500.0, inertia_kg_m2: Vector3::new(40.0, 60.0, 80.0), com_m: Vector3::new(0.3, -0.2, 0.4) };
        let m = model().with_payload(payload);
        let s0 = PlantState { pose: Vector6::new(0.05, -0.05, 2.5, 0.02, 0.01, 0.0), rates: Vector6::new(0.2, 0.1, 2.5, 0.1, -0.1, 0.2) };
        let rk = Rk4Integrator::new(m.clone(), 1e-4);
        let (mut s, e0, mut worst) = (s0, total_energy(&m, &s0), 0.0f64);
        for _ in 0..500 {
            s = rk.advance(&s, &Vector6::zeros(), 1e-3).unwrap();
            worst = worst.max(((total_energy(&m, &s) - e0) / e0).abs());
        }
        assert!(worst < 1e-6, "relative energy drift {worst:e}");
        let pose = Vector6::new(-0.2, 0.15, 2.8, 0.1, -0.05, 0.2);
        let t = m.task_space_terms(&PlantState { pose, rates: s0.rates }).unwrap();
        let fd = potential_gradient(&m, &pose);
        assert!((t.gravity - fd).amax() < 1e-4 * fd.amax(), "{} vs {fd}", t.gravity);
        let h = 1e-6;
        let mass = |p: Vector6<f64>| m.task_space_terms(&PlantState::at_rest(p)).unwrap().mass_matrix;
        let mdot = (mass(pose + s0.rates * h) - mass(pose - s0.rates * h)) / (2.0 * h);
        let dt_dp = Vector6::from_fn(|k, _| {
            let d = Vector6::from_fn(|i, _| if i == k { h } else { 0.0 });
            0.5 * s0.rates.dot(&((mass(pose + d) - mass(pose - d)) / (2.0 * h) * s0.rates))
        });
        let expected = mdot * s0.rates - dt_dp;
        assert!((t.bias - t.gravity - expected).amax() < 1e-3 * expected.amax(), "{} vs {expected}", t.bias - t.gravity);
        let state = PlantState { pose, rates: s0.rates };
        let (bodies, matrix) = (m.kinetic_energy_of_bodies(&state).unwrap(), m.kinetic_energy(&state).unwrap());
        assert!((bodies - matrix).abs() < 1e-9 * bodies && bodies > model().kinetic_energy_of_bodies(&state).unwrap(), "{bodies} vs {matrix}");
        let vertical = |d: &PlatformDynamics| {
            let tau = d.holding_forces(&holding_pose()).unwrap();
            let j = crate::kinematics::jacobian(d.rig(), &holding_pose());
            (0..6).map(|i| tau[i] * j[(i, 2)]).sum::<f64>()
        };
        let carried = vertical(&m) - vertical(&model());
        assert!((carried / (500.0 * Rig::paper().gravity_m_s2) - 1.0).abs() < 1e-9, "the legs carry {carried} N more");
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

        #[test]
        fn mass_matrix_is_symmetric_positive_definite_and_gives_the_kinetic_energy(
            pose in pose_strategy(), rates in rates_strategy()
        ) {
            let m = model();
            let s = PlantState { pose, rates };
            let t = m.task_space_terms(&s).unwrap();
            let asym = (t.mass_matrix - t.mass_matrix.transpose()).amax();
            prop_assert!(asym < 1e-9 * t.mass_matrix.amax());
            let eig = t.mass_matrix.symmetric_eigenvalues();
            prop_assert!(eig.min() > 0.0, "eigenvalues {}", eig);
            let from_bodies = m.kinetic_energy_of_bodies(&s).unwrap();
            let from_matrix = m.kinetic_energy(&s).unwrap();
            prop_assert!((from_bodies - from_matrix).abs() < 1e-9 * from_bodies.max(1.0));
        }

        /// The closed form per leg equals the sum over the thirteen bodies' velocity maps.
        #[test]
        fn the_closed_form_terms_equal_the_sum_over_the_bodies(pose in pose_strategy(), rates in rates_strategy()) {
            let m = model();
            let s = PlantState { pose, rates };
            let (closed, bodies) = (m.task_space_terms(&s).unwrap(), m.task_space_terms_by_bodies(&s).unwrap());
            prop_assert!((closed.mass_matrix - bodies.mass_matrix).amax() < 1e-10 * bodies.mass_matrix.amax());
            prop_assert!((closed.bias - bodies.bias).amax() < 1e-10 * bodies.bias.amax().max(1.0), "{} vs {}", closed.bias, bodies.bias);
            prop_assert!((closed.gravity - bodies.gravity).amax() < 1e-10 * bodies.gravity.amax());
            prop_assert!((closed.jacobian - bodies.jacobian).amax() < 1e-12);
            prop_assert_eq!(closed.strokes, bodies.strokes);
        }

        #[test]
        fn coriolis_matrix_satisfies_p2_in_task_and_joint_space(pose in pose_strategy(), rates in rates_strategy()) {
            let m = model();
            let s = PlantState { pose, rates };
            let t = m.task_space_terms(&s).unwrap();
            let c = m.task_space_coriolis(&s).unwrap();
            // C_x·Ṗ reproduces the analytic velocity-product terms.
            let vel = t.bias - t.gravity;
            prop_assert!((c * rates - vel).amax() < 1e-5 * vel.amax().max(1.0));
            let h = 1e-6;
            let mass = |p: Vector6<f64>| m.task_space_terms(&PlantState::at_rest(p)).unwrap().mass_matrix;
            let mdot = (mass(pose + rates * h) - mass(pose - rates * h)) / (2.0 * h);
            let n = mdot - 2.0 * c;
            prop_assert!((n + n.transpose()).amax() < 1e-5 * mdot.amax().max(1.0));

            let js = m.joint_space_terms(&s).unwrap();
            let jmass = |p: Vector6<f64>| m.joint_space_terms(&PlantState::at_rest(p)).unwrap().mass_matrix;
            let jmdot = (jmass(pose + rates * h) - jmass(pose - rates * h)) / (2.0 * h);
            let nj = jmdot - 2.0 * js.coriolis;
            prop_assert!((nj + nj.transpose()).amax() < 1e-5 * jmdot.amax().max(1.0));
            let eig = js.mass_matrix.symmetric_eigenvalues();
            prop_assert!(eig.min() > 0.0);
        }
    }

    #[test]
    fn joint_space_model_reproduces_forward_dynamics() {
        // Apply forces, get P̈ from the task-space model, map to q̈, and check eq. (3) holds.
        let m = model();
        let s = PlantState {
            pose: Vector6::new(0.2, 0.1, 2.7, 0.05, 0.02, -0.03),
            rates: Vector6::new(0.2, 0.0, -0.3, 0.1, 0.05, 0.0),
        };
        let tau = Vector6::new(4000.0, 3500.0, 3000.0, 4200.0, 3900.0, 3700.0);
        let acc = m.pose_acceleration(&s, &tau).unwrap();
        let g = crate::kinematics::inverse_kinematics(m.rig(), &s.pose).unwrap();
        let j = crate::kinematics::jacobian_from_geometry(&g, &s.pose);
        let qd = j * s.rates;
        let qdd = j * acc + crate::kinematics::jacobian_rate_times_rates(&g, &s.pose, &s.rates);
        let js = m.joint_space_terms_at(&g.strokes, &qd, &m.rig().home_pose).unwrap();
        let lhs = js.mass_matrix * qdd + js.coriolis * qd + js.gravity;
        assert!((lhs - tau).amax() < 1e-3, "{lhs} vs {tau}");
    }

    #[test]
    fn joint_space_form_gives_the_stroke_accelerations_of_forward_dynamics() {
        // τ = M·q̈ + bias: the q̈ it implies equals J_P·P̈ + J̇_P·Ṗ of the task-space model, and
        // it agrees with the finite-difference view M·q̈ + C·q̇ + G.
        let m = model();
        let s = PlantState {
            pose: Vector6::new(0.2, 0.1, 2.7, 0.05, 0.02, -0.03),
            rates: Vector6::new(0.2, 0.0, -0.3, 0.1, 0.05, 0.0),
        };
        let tau = Vector6::new(4000.0, 3500.0, 3000.0, 4200.0, 3900.0, 3700.0);
        let form = m.joint_space_form(&s).unwrap();
        let qdd_form = form.mass_matrix.cholesky().unwrap().solve(&(tau - form.bias));
        let g = crate::kinematics::inverse_kinematics(m.rig(), &s.pose).unwrap();
        let j = crate::kinematics::jacobian_from_geometry(&g, &s.pose);
        let qdd = j * m.pose_acceleration(&s, &tau).unwrap() + crate::kinematics::jacobian_rate_times_rates(&g, &s.pose, &s.rates);
        assert!((qdd_form - qdd).amax() < 1e-9 * qdd.amax().max(1.0), "{qdd_form} vs {qdd}");
        let terms = m.joint_space_terms(&s).unwrap();
        assert!((form.mass_matrix - terms.mass_matrix).amax() < 1e-9 * terms.mass_matrix.amax());
        let bias = terms.coriolis * (j * s.rates) + terms.gravity;
        assert!((form.bias - bias).amax() < 1e-4 * bias.amax(), "{} vs {bias}", form.bias);
    }

    #[test]
    fn rk4_converges_at_fourth_order() {
        let m = model();
        let s = PlantState {
            pose: Vector6::new(0.0, 0.0, 2.5, 0.0, 0.0, 0.0),
            rates: Vector6::new(0.3, -0.2, 0.5, 0.1, 0.2, -0.1),
        };
        let tau = Vector6::from_element(2000.0);
        let run = |dt: f64| Rk4Integrator::new(m.clone(), dt).advance(&s, &tau, 0.2).unwrap().pose;
        let reference = run(1e-4 / 4.0);
        let e1 = (run(2e-3) - reference).amax();
        let e2 = (run(1e-3) - reference).amax();
        let order = (e1 / e2).log2();
        assert!(order > 3.5 && order < 4.5, "observed order {order} ({e1:e}, {e2:e})");
    }

    /// The default step against a step 50 times finer, over 0.2 s of fast motion under large
    /// forces (legs at 1 m/s, spin at 0.5 rad/s): the pose differs by far less than one encoder
    /// count of the paper's rig (1/6.5536e6 m), so the sensors cannot tell the two apart.
    #[test]
    fn default_step_error_is_far_below_an_encoder_count() {
        let m = model();
        let s = PlantState {
            pose: Vector6::new(0.1, -0.1, 2.6, 0.05, -0.05, 0.1),
            rates: Vector6::new(1.0, -0.8, 0.6, 0.5, -0.4, 0.5),
        };
        let tau = Vector6::new(9000.0, 2000.0, 6000.0, 1000.0, 8000.0, 4000.0);
        let run = |dt: f64| {
            let rk = Rk4Integrator::new(m.clone(), dt);
            let mut x = s;
            for _ in 0..200 {
                x = rk.advance(&x, &tau, 1e-3).unwrap();
            }
            x
        };
        let (coarse, fine) = (run(DEFAULT_STEP_S), run(DEFAULT_STEP_S / 50.0));
        assert!((coarse.pose - s.pose).amax() > 0.1, "the platform must move: {}", coarse.pose - s.pose);
        let count = 1.0 / 6.5536e6;
        let error = (coarse.pose - fine.pose).amax();
        assert!(error < count / 100.0, "pose error {error:e} at the default step ({count:e} a count)");
    }
}
