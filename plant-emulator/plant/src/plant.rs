//! The plant as the drives see it: the platform dynamics plus what a drive does to a force
//! command (quantise as the RPDO carries it, clamp to the maximum force) and to a measurement
//! (quantise as the TPDO carries it), and the holding brakes.
//!
//! The offline simulation and the bus emulator both use this, so a lockstep run over the bus
//! and `controller sim` compute the same numbers.

use hexapod_model::kinematics;
use hexapod_model::{Rig, LEGS};
use hexapod_protocol::scaling::PdoScaling;
use nalgebra::Vector6;

use crate::actuator::LegActuator;
use crate::actuator_file::LegActuators;
use crate::dynamics::{DynamicsError, PlantState, PlatformDynamics, Rk4Integrator};

/// Stiffness and damping of an engaged holding brake (a leg held at its length).
const BRAKE_STIFFNESS_N_PER_M: f64 = 1e8;
const BRAKE_DAMPING_N_S_PER_M: f64 = 2e5;
/// The longest platform step with a brake engaged: its force depends on the leg's motion and is
/// held over each step, so its stiff spring needs short steps (actuators' screws set their own:
/// `ActuatorParams::coupled_step_s`). The ideal plant's forces are held by the drives anyway and
/// take `DEFAULT_STEP_S`.
const BRAKED_STEP_S: f64 = 1e-4;

/// Strokes and stroke rates, as measured (quantised when the plant quantises).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegMeasurement {
    pub q: Vector6<f64>,
    pub qd: Vector6<f64>,
}

pub struct Plant {
    integrator: Rk4Integrator,
    pub state: PlantState,
    pub scaling: PdoScaling,
    pub quantise: bool,
    /// Force commands are quantised as the RPDO carries them (with `quantise`); off: a
    /// continuous force resolution, to tell how much of a run's chatter the resolution makes.
    pub forces_quantised: bool,
    max_force_n: f64,
    /// Leg length each engaged brake holds (None: released).
    brakes: [Option<f64>; LEGS],
    /// The actuators between the drives and the legs (None: ideal force sources, exact sensors).
    actuators: Option<Actuators>,
}

/// The six legs' actuators, and the mean force each drive delivered into its screw over the
/// last `advance`.
#[derive(Debug, Clone)]
struct Actuators {
    params: LegActuators,
    legs: [LegActuator; LEGS],
    delivered: Vector6<f64>,
}

impl Plant {
    pub fn new(rig: &Rig, initial: PlantState, integrator_step_s: f64, quantise: bool) -> Plant {
        Plant {
            integrator: Rk4Integrator::new(PlatformDynamics::new(rig.clone()), integrator_step_s),
            state: initial,
            scaling: PdoScaling::for_rig(rig),
            quantise,
            forces_quantised: true,
            max_force_n: rig.max_force_n,
            brakes: [None; LEGS],
            actuators: None,
        }
    }

    /// The plant with a payload on its platform (before `with_actuators`, whose drives then hold
    /// it too).
    pub fn with_payload(mut self, payload: crate::Payload) -> Plant {
        self.integrator.dynamics = self.integrator.dynamics.clone().with_payload(payload);
        self
    }

    /// The plant with an actuator per leg (`None`: ideal), each at rest holding the platform
    /// where it is (holding nothing at a pose where that cannot be computed: the plant's own
    /// steps then say why).
    pub fn with_actuators(mut self, params: Option<LegActuators>) -> Plant {
        self.actuators = params.map(|params| {
            let hold = self.holding_forces();
            let q = self.legs().map_or(Vector6::zeros(), |m| m.q);
            Actuators { params, legs: std::array::from_fn(|i| LegActuator::holding(params.leg(i), q[i], hold[i])), delivered: hold }
        });
        self
    }

    /// The leg forces that hold the platform still where it is (zero where they cannot be
    /// computed).
    fn holding_forces(&self) -> Vector6<f64> {
        self.integrator.dynamics.holding_forces(&self.state.pose).unwrap_or_else(|_| Vector6::zeros())
    }

    /// The mean force each drive delivered into its screw over the last `advance`: the force
    /// loop's output through the screw's efficiency, before the rotor's inertia, friction and the
    /// screw's compliance act on it (None: ideal, the applied force is what the leg gets).
    pub fn delivered_forces(&self) -> Option<Vector6<f64>> {
        self.actuators.as_ref().map(|a| a.delivered)
    }

    /// Each motor side's position along its leg as a stroke (m), where the actuators' encoders
    /// count (None: ideal, the motor is the leg).
    pub fn motor_strokes(&self) -> Option<Vector6<f64>> {
        self.actuators.as_ref().map(|a| Vector6::from_fn(|i, _| a.legs[i].motor_m))
    }

    /// The drives whose i²t tripped, a bit per leg.
    pub fn overloaded_legs(&self) -> u8 {
        self.actuators.as_ref().map_or(0, |a| a.legs.iter().enumerate().filter(|(_, l)| l.tripped).fold(0, |m, (i, _)| m | 1 << i))
    }

    pub fn rig(&self) -> &Rig {
        self.integrator.dynamics.rig()
    }

    /// True strokes and rates.
    pub fn legs(&self) -> Result<LegMeasurement, DynamicsError> {
        let g = kinematics::inverse_kinematics(self.rig(), &self.state.pose)?;
        let j = kinematics::jacobian_from_geometry(&g, &self.state.pose);
        Ok(LegMeasurement { q: g.strokes, qd: j * self.state.rates })
    }

    /// What the drives report: the legs, or with actuators their encoders and velocity
    /// estimates.
    pub fn measure(&self) -> Result<LegMeasurement, DynamicsError> {
        let m = match &self.actuators {
            None => self.legs()?,
            Some(a) => LegMeasurement { q: Vector6::from_fn(|i, _| a.legs[i].encoder_m(a.params.leg(i))), qd: Vector6::from_fn(|i, _| a.legs[i].velocity_estimate) },
        };
        if self.quantise {
            Ok(LegMeasurement { q: m.q.map(|x| self.scaling.quantise_position(x)), qd: m.qd.map(|x| self.scaling.quantise_velocity(x)) })
        } else {
            Ok(m)
        }
    }

    /// The force a drive applies for a command: quantised like the RPDO, clamped to its maximum.
    pub fn applied_force(&self, command: f64) -> f64 {
        let f = if self.quantise && self.forces_quantised { self.scaling.quantise_force(command) } else { command };
        f.clamp(-self.max_force_n, self.max_force_n)
    }

    pub fn applied_forces(&self, commands: &Vector6<f64>) -> Vector6<f64> {
        commands.map(|f| self.applied_force(f))
    }

    /// Engages (at the leg's present length) or releases one leg's brake. A drive builds the
    /// force that holds its leg before its brake opens: a released leg's actuator starts holding
    /// the platform where it is.
    pub fn set_brake(&mut self, leg: usize, engaged: bool) -> Result<(), DynamicsError> {
        if engaged && self.brakes[leg].is_none() {
            self.brakes[leg] = Some(self.legs()?.q[leg]);
        } else if !engaged && self.brakes[leg].is_some() {
            self.brakes[leg] = None;
            if self.actuators.is_some() {
                let (q, hold) = (self.legs()?.q[leg], self.holding_forces()[leg]);
                if let Some(a) = self.actuators.as_mut() {
                    a.legs[leg].release_holding(a.params.leg(leg), q, hold);
                }
            }
        }
        Ok(())
    }

    /// The platform's step through the actuators: the integrator's, or shorter where a screw is
    /// stiff against its leg's share of the platform (a sixth of its mass), or a brake engaged.
    fn actuated_step_s(&self) -> f64 {
        let share_kg = self.rig().platform_mass_kg / LEGS as f64;
        let Some(a) = &self.actuators else { return self.integrator.step_s };
        let longest = if self.brakes.iter().any(|b| b.is_some()) { self.integrator.step_s.min(BRAKED_STEP_S) } else { self.integrator.step_s };
        (0..LEGS).map(|i| a.params.leg(i).coupled_step_s(share_kg)).fold(longest, f64::min)
    }

    pub fn brake_engaged(&self, leg: usize) -> bool {
        self.brakes[leg].is_some()
    }

    /// Advances by `dt` with the legs' applied forces (already clamped) held constant. Braked legs
    /// hold their length; with all six braked the platform cannot move and stays exactly still.
    pub fn advance(&mut self, applied: &Vector6<f64>, dt: f64) -> Result<(), DynamicsError> {
        if dt <= 0.0 {
            return Ok(());
        }
        if self.brakes.iter().all(|b| b.is_some()) {
            self.state.rates = Vector6::zeros();
            return Ok(());
        }
        if self.actuators.is_some() {
            return self.advance_through_actuators(applied, dt);
        }
        if self.brakes.iter().all(|b| b.is_none()) {
            self.state = self.integrator.advance(&self.state, applied, dt)?;
            return Ok(());
        }
        // Some legs braked: the brake force depends on the state, so step by step.
        let mut left = dt;
        let step = self.integrator.step_s.min(BRAKED_STEP_S);
        while left > 1e-12 {
            let h = left.min(step);
            let m = self.legs()?;
            let mut f = *applied;
            for (i, b) in self.brakes.iter().enumerate() {
                if let Some(hold) = b {
                    f[i] = -BRAKE_STIFFNESS_N_PER_M * (m.q[i] - hold) - BRAKE_DAMPING_N_S_PER_M * m.qd[i];
                }
            }
            self.state = self.integrator.step_by(&self.state, &f, h)?;
            left -= h;
        }
        Ok(())
    }

    /// Advances by `dt` through the actuators: each integrator step, every actuator runs with its
    /// leg moving as it moves at the step's start, and the platform takes their mean forces. A
    /// braked leg is held by its brake; its actuator follows, delivering nothing.
    fn advance_through_actuators(&mut self, applied: &Vector6<f64>, dt: f64) -> Result<(), DynamicsError> {
        let mut delivered = Vector6::zeros();
        // Equal steps: none much shorter than the others.
        let steps = (dt / self.actuated_step_s() * (1.0 - 1e-9)).ceil().max(1.0) as usize;
        let h = dt / steps as f64;
        for _ in 0..steps {
            let m = self.legs()?;
            let brakes = self.brakes;
            let Some(a) = self.actuators.as_mut() else { break };
            let mut f = Vector6::zeros();
            for i in 0..LEGS {
                f[i] = match brakes[i] {
                    None => a.legs[i].advance(a.params.leg(i), applied[i], m.q[i], m.qd[i], h),
                    Some(hold) => {
                        let brake = -BRAKE_STIFFNESS_N_PER_M * (m.q[i] - hold) - BRAKE_DAMPING_N_S_PER_M * m.qd[i];
                        a.legs[i].follow_brake(a.params.leg(i), m.q[i]);
                        brake
                    }
                };
            }
            self.state = self.integrator.step_by(&self.state, &f, h)?;
            delivered += Vector6::from_fn(|i, _| a.legs[i].delivered_n) * h;
        }
        if let Some(a) = self.actuators.as_mut() {
            a.delivered = delivered / dt;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn brakes_hold_the_platform_and_release_it() {
        let rig = Rig::paper();
        let pose = Vector6::new(0.1, 0.1, 2.5, 0.0, 0.0, 0.0);
        let mut p = Plant::new(&rig, PlantState::at_rest(pose), 1e-4, true);
        for i in 0..LEGS {
            p.set_brake(i, true).unwrap();
        }
        p.advance(&Vector6::zeros(), 0.5).unwrap();
        assert_eq!(p.state.pose, pose, "six brakes hold the platform exactly");
        // One brake released with no force on that leg: it still holds (5 legs + the platform's
        // weight on the free leg's joint make the platform sag only by the free leg's motion).
        p.set_brake(0, false).unwrap();
        p.advance(&Vector6::zeros(), 0.2).unwrap();
        let q = p.legs().unwrap().q;
        let q0 = Plant::new(&rig, PlantState::at_rest(pose), 1e-4, true).legs().unwrap().q;
        for i in 1..LEGS {
            assert!((q[i] - q0[i]).abs() < 1e-4, "braked leg {} moved {:e}", i + 1, q[i] - q0[i]);
        }
    }

    /// Each leg gets its own actuator: a coarse encoder on leg 3 alone counts in its steps there.
    #[test]
    fn each_leg_measures_through_its_own_actuator() {
        let rig = Rig::paper();
        let text = format!("{}\n[leg.3]\nencoder_increments_per_m = 1000.0\n", crate::actuator_file::PRESETS[1].1);
        let legs = crate::actuator_file::parse_actuator(&text, "coarse.toml").unwrap();
        let p = Plant { quantise: false, ..Plant::new(&rig, PlantState::at_rest(Vector6::new(0.1, 0.1, 2.5, 0.0, 0.0, 0.0)), 1e-4, false) }.with_actuators(legs);
        let (q, truth) = (p.measure().unwrap().q, p.legs().unwrap().q);
        // Whole counts of each leg's own encoder, the motor side within the screw's compression
        // (the holding force over its stiffness, ~30 µm) of the leg.
        let whole = |x: f64, per_m: f64| ((x * per_m) - (x * per_m).round()).abs() < 1e-6;
        assert!(whole(q[2], 1000.0) && (q[2] - truth[2]).abs() <= 1e-3 + 1e-4, "leg 3 in whole millimetres: {} (true {})", q[2], truth[2]);
        for i in [0, 1, 3, 4, 5] {
            assert!(whole(q[i], 6.5536e6) && !whole(q[i], 1000.0) && (q[i] - truth[i]).abs() <= 1e-4, "leg {} in 0.15 µm counts: {} (true {})", i + 1, q[i], truth[i]);
        }
    }

    #[test]
    fn drive_clamps_and_quantises_forces() {
        let p = Plant::new(&Rig::paper(), PlantState::at_rest(Rig::paper().home_pose), 1e-4, true);
        assert_eq!(p.applied_force(3943.6), 3940.0);
        assert_eq!(p.applied_force(2e5), 1e5);
        assert_eq!(p.applied_force(-2e5), -1e5);
        let continuous = Plant { forces_quantised: false, ..p };
        assert_eq!(continuous.applied_force(3943.6), 3943.6, "the force resolution taken out");
        assert_eq!(continuous.applied_force(2e5), 1e5, "still clamped");
        assert_eq!(continuous.measure().unwrap().q, continuous.legs().unwrap().q.map(|x| continuous.scaling.quantise_position(x)), "the feedback still quantised");
    }
}
