//! What stands between a drive's force command and its leg on a real rig: the drive's force
//! (current) loop, the motor's rotor reflected through the screw, friction at the nut, the
//! screw's axial compliance, and an encoder that counts, with the drive's velocity estimate.
//!
//! Per leg, along the leg's axis (a two-mass leg: the motor side `x` with the reflected rotor
//! mass, the leg side the platform's stroke `q`):
//! - force loop: f'' = ω²(u − f) − 2ζω f' (u: the command the drive holds, sampled at its
//!   arrival), f cut to the drive's peak; i²t: a heat state that reaches 1 after `peak_time_s`
//!   at the peak from cold and cools below the continuous force; at 1 the drive trips.
//! - rotor: m_r x'' = η f − F_screw − F_friction, m_r = J (2π / lead)².
//! - screw: F_screw = k (x − q) + c (x' − q'), the force on the leg.
//! - friction: stuck while |x'| = 0 and the force it must hold is at most the breakaway force
//!   (no creep), else Coulomb + Stribeck + viscous against the motion.
//! - encoder: x counted in whole increments; the velocity the drive reports is the counts'
//!   difference over each sub-step through a first-order filter at `velocity_filter_hz`.
//!
//! Pure arithmetic: no I/O, no allocation; `Plant` calls it between the platform's RK4 steps.

use serde::Deserialize;

/// One actuator's parameters, as a preset file gives them (`rigs/actuators/*.toml`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorParams {
    pub force_bandwidth_hz: f64,
    pub force_damping: f64,
    pub peak_force_n: f64,
    pub continuous_force_n: f64,
    pub peak_time_s: f64,
    pub rotor_inertia_kg_m2: f64,
    pub screw_lead_m: f64,
    pub screw_efficiency: f64,
    pub coulomb_n: f64,
    pub breakaway_n: f64,
    pub stribeck_velocity_m_s: f64,
    pub viscous_n_s_per_m: f64,
    pub screw_stiffness_n_per_m: f64,
    pub screw_damping_n_s_per_m: f64,
    pub encoder_increments_per_m: f64,
    pub velocity_filter_hz: f64,
}

/// The EMCY error code a drive sends when its actuator's i²t trips it (CiA 301: continuous
/// over-current); the emulated drives, the offline simulation and the demo's judge use this one.
pub const TRIP_EMCY_CODE: u16 = 0x2310;

impl ActuatorParams {
    /// The rotor's inertia as a mass along the leg (kg): J (2π / lead)².
    pub fn reflected_mass_kg(&self) -> f64 {
        self.rotor_inertia_kg_m2 * (std::f64::consts::TAU / self.screw_lead_m).powi(2)
    }

    /// The force loop's natural angular frequency (rad/s).
    fn omega(&self) -> f64 {
        std::f64::consts::TAU * self.force_bandwidth_hz
    }

    /// The longest sub-step that resolves the mechanics (the rotor on the screw, the dampers'
    /// time constants) with RK4: a fifth of its time scale. The force loop is linear with its
    /// input held, so it is stepped exactly (`ForceLoopStep`) and sets no limit.
    pub fn sub_step_s(&self) -> f64 {
        let m = self.reflected_mass_kg();
        let fastest = [(self.screw_stiffness_n_per_m / m).sqrt(), (self.screw_damping_n_s_per_m + self.viscous_n_s_per_m) / m].into_iter().fold(0.0, f64::max);
        0.2 / fastest
    }

    /// The longest platform step that resolves this screw against a leg carrying `leg_mass_kg`
    /// of the platform: twelve steps per period of that mode. The platform steps with the screw's
    /// force held over each step (the leg's motion extrapolated from the step's start), so a
    /// stiffer screw needs shorter steps.
    pub fn coupled_step_s(&self, leg_mass_kg: f64) -> f64 {
        std::f64::consts::TAU / 12.0 / (self.screw_stiffness_n_per_m / leg_mass_kg).sqrt()
    }

    /// The dry friction's level at velocity `v` (N): the breakaway force at rest falling to the
    /// Coulomb force over the Stribeck velocity (viscous friction comes on top).
    pub fn dry_friction_n(&self, v: f64) -> f64 {
        let x = v / self.stribeck_velocity_m_s;
        // Beyond six Stribeck velocities the excess is below 1e-15 of itself (and exp's
        // underflow path is slow).
        match x.abs() < 6.0 {
            true => self.coulomb_n + (self.breakaway_n - self.coulomb_n) * (-x * x).exp(),
            false => self.coulomb_n,
        }
    }
}

/// The force loop over one sub-step, exactly: for y = (f − u, f'), y' = A y with
/// A = [[0, 1], [−ω², −2ζω]], so y(τ) = e^(Aτ) y(0); the transitions to the sub-step's middle and
/// end, and the velocity filter's factor for the sub-step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct ForceLoopStep {
    half: [[f64; 2]; 2],
    full: [[f64; 2]; 2],
    filter_alpha: f64,
}

impl ForceLoopStep {
    fn new(p: &ActuatorParams, dt: f64) -> ForceLoopStep {
        let (w, z) = (p.omega(), p.force_damping);
        let a = [[0.0, 1.0], [-w * w, -2.0 * z * w]];
        ForceLoopStep { half: expm(a, dt / 2.0), full: expm(a, dt), filter_alpha: 1.0 - (-std::f64::consts::TAU * p.velocity_filter_hz * dt).exp() }
    }

    /// (f, f') after `phi`, from (f, f') under the held command `u`.
    fn apply(phi: &[[f64; 2]; 2], f: f64, rate: f64, u: f64) -> (f64, f64) {
        let (e, r) = (f - u, rate);
        (u + phi[0][0] * e + phi[0][1] * r, phi[1][0] * e + phi[1][1] * r)
    }
}

/// e^(A t) of a 2x2 matrix: scaling and squaring with a Taylor series (any damping).
fn expm(a: [[f64; 2]; 2], t: f64) -> [[f64; 2]; 2] {
    let mul = |x: [[f64; 2]; 2], y: [[f64; 2]; 2]| std::array::from_fn(|i| std::array::from_fn(|j| x[i][0] * y[0][j] + x[i][1] * y[1][j]));
    let norm = a.iter().flatten().map(|v| v.abs()).sum::<f64>() * t.abs();
    let squarings = norm.max(1.0).log2().ceil() as i32 + 4;
    let scale = t / 2f64.powi(squarings);
    let m: [[f64; 2]; 2] = std::array::from_fn(|i| std::array::from_fn(|j| a[i][j] * scale));
    let (mut sum, mut term) = ([[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]]);
    for k in 1..=12 {
        term = mul(term, m).map(|row| row.map(|v| v / k as f64));
        sum = std::array::from_fn(|i| std::array::from_fn(|j| sum[i][j] + term[i][j]));
    }
    (0..squarings).fold(sum, |e, _| mul(e, e))
}

/// One leg's actuator state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LegActuator {
    /// The force the drive's loop delivers (N) and its rate (N/s).
    pub force_n: f64,
    pub force_rate: f64,
    /// The motor side's position along the leg (m) and its velocity.
    pub motor_m: f64,
    pub motor_m_s: f64,
    /// The heat of i²t: 1 trips the drive.
    pub heat: f64,
    pub tripped: bool,
    /// The encoder's count and the drive's filtered velocity estimate (m/s).
    pub counts: i64,
    pub velocity_estimate: f64,
    /// The force the drive delivered into the screw over the last `advance` (η f, its mean).
    pub delivered_n: f64,
    /// The force loop's step for the last sub-step length (a leg keeps its parameters).
    step: Option<(f64, ForceLoopStep)>,
}

impl LegActuator {
    /// At rest, holding `force_n` on the leg at stroke `q`: the screw compressed by the force, the
    /// drive delivering it through the efficiency, the encoder reading the motor side.
    pub fn holding(p: &ActuatorParams, q: f64, force_n: f64) -> LegActuator {
        let motor_m = q + force_n / p.screw_stiffness_n_per_m;
        LegActuator { force_n: force_n / p.screw_efficiency, motor_m, counts: (motor_m * p.encoder_increments_per_m).round() as i64, ..LegActuator::default() }
    }

    /// Its brake opens with the drive holding `force_n` on the leg at `q`; its heat stays.
    pub fn release_holding(&mut self, p: &ActuatorParams, q: f64, force_n: f64) {
        *self = LegActuator { heat: self.heat, tripped: self.tripped, step: self.step, ..LegActuator::holding(p, q, force_n) };
    }

    /// A braked leg at `q`: the actuator follows it, delivering nothing; its heat stays.
    pub fn follow_brake(&mut self, p: &ActuatorParams, q: f64) {
        *self = LegActuator { heat: self.heat, tripped: self.tripped, step: self.step, ..LegActuator::holding(p, q, 0.0) };
    }

    /// The force on the leg from the screw, the leg at `q`, `qd`.
    pub fn screw_force_n(&self, p: &ActuatorParams, q: f64, qd: f64) -> f64 {
        p.screw_stiffness_n_per_m * (self.motor_m - q) + p.screw_damping_n_s_per_m * (self.motor_m_s - qd)
    }

    /// The position the encoder reports (m).
    pub fn encoder_m(&self, p: &ActuatorParams) -> f64 {
        self.counts as f64 / p.encoder_increments_per_m
    }

    /// Advances by `h` under the command `command_n` with the leg moving from `q` at `qd`;
    /// returns the mean force on the leg over `h` (and keeps the drive's in `delivered_n`).
    /// Sub-steps of at most `p.sub_step_s()`.
    pub fn advance(&mut self, p: &ActuatorParams, command_n: f64, q: f64, qd: f64, h: f64) -> f64 {
        let n = (h / p.sub_step_s()).ceil().max(1.0) as usize;
        let dt = h / n as f64;
        let step = match self.step {
            Some((cached, step)) if cached == dt => step,
            _ => {
                let step = ForceLoopStep::new(p, dt);
                self.step = Some((dt, step));
                step
            }
        };
        let (mut on_leg, mut delivered) = (0.0, 0.0);
        for i in 0..n {
            let t0 = i as f64 * dt;
            let (screw, drive) = self.sub_step(p, &step, command_n, q + qd * t0, qd, dt);
            on_leg += screw * dt;
            delivered += drive * dt;
        }
        self.delivered_n = p.screw_efficiency * delivered / h;
        on_leg / h
    }

    /// One sub-step of `dt`; returns the mean screw force over it and the force loop's mean
    /// output (Simpson's rule on its exact values at the start, middle and end, which are also
    /// what RK4's stages of the mechanics see).
    fn sub_step(&mut self, p: &ActuatorParams, step: &ForceLoopStep, command_n: f64, q: f64, qd: f64, dt: f64) -> (f64, f64) {
        let u = if self.tripped { 0.0 } else { command_n.clamp(-p.peak_force_n, p.peak_force_n) };
        let (m, eta) = (p.reflected_mass_kg(), p.screw_efficiency);
        let f0 = self.force_n;
        let (f_half, _) = ForceLoopStep::apply(&step.half, f0, self.force_rate, u);
        let (f_end, rate_end) = ForceLoopStep::apply(&step.full, f0, self.force_rate, u);
        let drive = eta * f0 - self.screw_force_n(p, q, qd);
        // Stuck: the rotor holds while the force it must resist is within the breakaway force.
        let stuck = self.motor_m_s == 0.0 && drive.abs() <= p.breakaway_n;
        // Sliding, friction opposes the sub-step's first direction throughout it (RK4's stages
        // must not see its sign flip: that pumps energy in and creeps); a reversal inside the
        // sub-step is a stop, found below.
        let direction = if self.motor_m_s != 0.0 { self.motor_m_s.signum() } else { drive.signum() };
        let friction = |v: f64| direction * p.dry_friction_n(v) + p.viscous_n_s_per_m * v;
        // State: (x, x'); the force loop's f and the leg at q + qd t inside the sub-step given.
        let deriv = |s: [f64; 2], t: f64, f: f64| -> ([f64; 2], f64) {
            let screw = p.screw_stiffness_n_per_m * (s[0] - (q + qd * t)) + p.screw_damping_n_s_per_m * (s[1] - qd);
            match stuck {
                true => ([0.0, 0.0], screw),
                false => ([s[1], (eta * f - screw - friction(s[1])) / m], screw),
            }
        };
        let s0 = [self.motor_m, self.motor_m_s];
        let add = |s: [f64; 2], k: [f64; 2], c: f64| [s[0] + k[0] * c, s[1] + k[1] * c];
        let (k1, g1) = deriv(s0, 0.0, f0);
        let (k2, g2) = deriv(add(s0, k1, dt / 2.0), dt / 2.0, f_half);
        let (k3, g3) = deriv(add(s0, k2, dt / 2.0), dt / 2.0, f_half);
        let (k4, g4) = deriv(add(s0, k3, dt), dt, f_end);
        let s1: [f64; 2] = std::array::from_fn(|i| s0[i] + (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) * dt / 6.0);
        (self.force_n, self.force_rate) = (f_end, rate_end);
        if !stuck && s1[1] * direction < 0.0 {
            // The rotor stopped inside the sub-step: where its velocity crossed zero (linearly),
            // having moved the area under it; friction holds it there until the force on it
            // exceeds the breakaway force.
            let stop_after = if s0[1] == 0.0 { 0.0 } else { dt * s0[1] / (s0[1] - s1[1]) };
            self.motor_m = s0[0] + 0.5 * s0[1] * stop_after;
            self.motor_m_s = 0.0;
        } else {
            (self.motor_m, self.motor_m_s) = (s1[0], s1[1]);
        }
        self.heat_up(p, dt);
        self.count(p, step.filter_alpha, dt);
        ((g1 + 2.0 * g2 + 2.0 * g3 + g4) / 6.0, (f0 + 4.0 * f_half + f_end) / 6.0)
    }

    /// i²t: heat rises with f² above the continuous force squared, so that the peak from cold
    /// trips after `peak_time_s`, and falls back towards 0 below it.
    fn heat_up(&mut self, p: &ActuatorParams, dt: f64) {
        let (peak2, cont2) = (p.peak_force_n.powi(2), p.continuous_force_n.powi(2));
        let rate = (self.force_n.powi(2) - cont2) / ((peak2 - cont2).max(1e-9) * p.peak_time_s);
        self.heat = (self.heat + rate * dt).max(0.0);
        if self.heat >= 1.0 {
            self.tripped = true;
        }
    }

    /// The encoder counts the motor side; the drive differentiates the counts and filters them
    /// (`alpha`: the first-order filter's factor for `dt`).
    fn count(&mut self, p: &ActuatorParams, alpha: f64, dt: f64) {
        let counts = (self.motor_m * p.encoder_increments_per_m).round() as i64;
        let raw = (counts - self.counts) as f64 / p.encoder_increments_per_m / dt;
        self.velocity_estimate += alpha * (raw - self.velocity_estimate);
        self.counts = counts;
    }
}

#[cfg(test)]
#[path = "actuator_tests.rs"]
mod tests;
