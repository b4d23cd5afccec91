//! The offline closed loop: the 1 kHz sampled controller against the RK4 plant, zero-order hold
//! on the forces, feedback quantised as the PDOs carry it and optionally delayed by N periods.

use bridge::Rig;
use nalgebra::Vector6;
use plant_emulator::dynamics::{DynamicsError, PlantState};
use plant_emulator::plant::Plant;

use crate::cycle::{ControlCycle, PlantPort};
use crate::laws::Measurement;

/// Longest feedback delay the simulated bus models.
pub const MAX_FEEDBACK_DELAY_CYCLES: usize = 64;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimOptions {
    pub period_s: f64,
    pub integrator_step_s: f64,
    pub feedback_delay_cycles: usize,
    /// Quantise positions, velocities and forces exactly as the PDOs do.
    pub quantise: bool,
}

impl Default for SimOptions {
    fn default() -> SimOptions {
        SimOptions { period_s: 1e-3, integrator_step_s: 1e-4, feedback_delay_cycles: 0, quantise: true }
    }
}

/// The plant behind a perfect bus: latches feedback at t_k, applies forces from t_k to t_k+1.
pub struct SimulatedPlant {
    pub plant: Plant,
    options: SimOptions,
    /// Ring buffer of latched feedback, so the controller can see it N periods late.
    latched: [(u64, Measurement); MAX_FEEDBACK_DELAY_CYCLES + 1],
}

impl SimulatedPlant {
    pub fn new(rig: &Rig, initial: PlantState, options: SimOptions) -> Result<SimulatedPlant, String> {
        if options.feedback_delay_cycles > MAX_FEEDBACK_DELAY_CYCLES {
            return Err(format!(
                "--feedback-delay-cycles: at most {MAX_FEEDBACK_DELAY_CYCLES}, got {}",
                options.feedback_delay_cycles
            ));
        }
        let plant = Plant::new(rig, initial, options.integrator_step_s, options.quantise);
        let m0 = plant.measure().map_err(|e| e.to_string())?;
        // Before the first cycle the "old" feedback is the initial state (the bus has been quiet).
        let m0 = Measurement { q: m0.q, qd: m0.qd };
        Ok(SimulatedPlant { plant, options, latched: [(0, m0); MAX_FEEDBACK_DELAY_CYCLES + 1] })
    }

    pub fn state(&self) -> PlantState {
        self.plant.state
    }
}

impl PlantPort for SimulatedPlant {
    type Error = DynamicsError;

    fn read(&mut self, cycle: u64) -> Result<(u64, Measurement), DynamicsError> {
        let n = MAX_FEEDBACK_DELAY_CYCLES + 1;
        let m = self.plant.measure()?;
        self.latched[cycle as usize % n] = (cycle, Measurement { q: m.q, qd: m.qd });
        let delay = self.options.feedback_delay_cycles as u64;
        if cycle < delay {
            return Ok((0, self.latched[0].1));
        }
        Ok(self.latched[((cycle - delay) as usize) % n])
    }

    fn write(&mut self, _cycle: u64, forces: &Vector6<f64>) -> Result<(), DynamicsError> {
        let applied = self.plant.applied_forces(forces);
        self.plant.advance(&applied, self.options.period_s)
    }
}

/// Runs `cycles` control cycles; the plant starts at rest at the reference pose of t = 0.
pub fn run(cycle: &mut ControlCycle, options: SimOptions, cycles: u64) -> Result<SimulatedPlant, String> {
    let initial = PlantState::at_rest(cycle.trajectory.pose(0.0).pose);
    run_from(cycle, options, cycles, initial)
}

/// Runs `cycles` control cycles from a given plant state.
pub fn run_from(cycle: &mut ControlCycle, options: SimOptions, cycles: u64, initial: PlantState) -> Result<SimulatedPlant, String> {
    let mut plant = SimulatedPlant::new(&cycle.rig, initial, options)?;
    for k in 0..cycles {
        cycle.run_cycle(&mut plant, k).map_err(|e| format!("at t = {:.3} s: {e}", cycle.time_of(k)))?;
    }
    Ok(plant)
}
