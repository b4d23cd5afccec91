//! Closed-loop behaviour of the three laws against the simulated plant, checked against physics.

use bridge::Rig;
use controller::cycle::ControlCycle;
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use controller::sim::{self, SimOptions};
use controller::trajectory::PaperTrajectory;
use nalgebra::Vector6;
use plant_emulator::dynamics::{PlantState, PlatformDynamics};

fn set_point() -> Vector6<f64> {
    Vector6::new(0.1, 0.1, 2.5, 0.0, 0.0, 0.0)
}

/// Runs one law on a constant reference from a pose 2 cm too low; returns max |e| over the first
/// 10 ms and over the last 100 ms of a 3 s run, after checking that the run ends in static
/// equilibrium: the law's forces equal the holding forces J_P⁻ᵀ·G_x of the plant model.
fn step_response(kind: LawKind) -> (f64, f64) {
    let rig = Rig::paper();
    let gains = Gains::paper();
    let mut cycle = ControlCycle::new(rig.clone(), Law::new(kind, &gains, &rig), PaperTrajectory::constant(set_point()), 1e-3, 0.0).with_trace(3000);
    let mut start = set_point();
    start[2] -= 0.02;
    sim::run_from(&mut cycle, SimOptions::default(), 3000, PlantState::at_rest(start)).unwrap();
    let trace = cycle.trace();
    let early = trace[..10].iter().map(|r| r.joint_error.amax()).fold(0.0, f64::max);
    let late = trace[2900..].iter().map(|r| r.joint_error.amax()).fold(0.0, f64::max);
    // Mean over the last 100 ms (a sampled sliding-mode law dithers around its surface), against
    // the holding forces at the pose the platform actually rests at.
    let tail = &trace[2900..];
    let mean_forces = tail.iter().map(|r| r.forces).sum::<Vector6<f64>>() / tail.len() as f64;
    let rest_pose = set_point() + tail.last().unwrap().pose_error;
    let hold = PlatformDynamics::new(Rig::paper()).holding_forces(&rest_pose).unwrap();
    let imbalance = (mean_forces - hold).amax();
    assert!(imbalance < 0.005 * hold.amax(), "{kind:?}: mean forces {mean_forces} vs holding {hold}");
    (early, late)
}

fn holding_force() -> f64 {
    PlatformDynamics::new(Rig::paper()).holding_forces(&set_point()).unwrap().amax()
}

#[test]
fn ftsm_settles_a_step_far_below_the_baselines_stiffness_deflection() {
    let _beside = hil_tests::beside_other_tests();
    // The fast TSM's power term Λ2·sig(E)^α is stiff near E = 0: the weight is carried with a
    // steady error well below what the baselines' linear stiffness needs.
    let (early, late) = step_response(LawKind::Ftsm);
    assert!(early > 0.01, "the step must be seen: {early}");
    let pid_deflection = holding_force() / Gains::paper().pid.kp;
    assert!(late < 0.05 * early && late < 0.5 * pid_deflection, "FTSM steady error {late:e} m");
}

#[test]
fn pid_settles_to_the_static_deflection_of_its_stiffness() {
    let _beside = hil_tests::beside_other_tests();
    // No gravity feed-forward: a proportional spring Kp holds the weight with e ≈ τ_hold / Kp
    // (the integral, Kp/Ki = 200 s, has hardly acted after 3 s).
    let (early, late) = step_response(LawKind::Pid);
    let expected = holding_force() / Gains::paper().pid.kp;
    assert!(early > 0.01);
    assert!(late < 1.3 * expected && late > 0.3 * expected, "PID steady error {late:e} m, spring estimate {expected:e} m");
}

#[test]
fn asstc_settles_to_the_static_deflection_of_its_stiffness() {
    let _beside = hil_tests::beside_other_tests();
    // The position stiffness of (C5) is K_r·Λ̃ (through r̃ = ė* + Λ̃e*, e* ≈ c·e, times c⁻¹).
    let (early, late) = step_response(LawKind::Asstc);
    let g = Gains::paper().asstc;
    let expected = (holding_force() - g.kg - g.dg) / (g.kr * g.lambda);
    assert!(early > 0.01);
    assert!(late < 1.5 * expected && late > 0.3 * expected, "ASSTC steady error {late:e} m, estimate {expected:e} m");
}

#[test]
fn paper_scenario_ranks_the_laws_as_the_paper_does() {
    let _beside = hil_tests::beside_other_tests();
    // Table 3's ordering of joint errors: proposed < ASSTC < PID (not its numbers).
    let rig = Rig::paper();
    let gains = Gains::paper();
    let mut worst = Vec::new();
    for kind in LawKind::PAPER {
        let mut cycle = ControlCycle::new(rig.clone(), Law::new(kind, &gains, &rig), PaperTrajectory::new(None), 1e-3, 1.0);
        cycle.check_run(6000).unwrap();
        sim::run(&mut cycle, SimOptions::default(), 6000).unwrap();
        assert_eq!(cycle.metrics.fk_failures, 0);
        worst.push(cycle.metrics.max_abs_joint_error_m.iter().copied().fold(0.0, f64::max));
    }
    assert!(worst[0] < worst[1] && worst[1] < worst[2], "{worst:?}");
    // Every law keeps the platform within a centimetre of the trajectory after 1 s.
    assert!(worst.iter().all(|w| *w < 0.01), "{worst:?}");
}

#[test]
fn quantisation_changes_the_result_only_slightly() {
    let _beside = hil_tests::beside_other_tests();
    let rig = Rig::paper();
    let gains = Gains::paper();
    let run = |quantise: bool| {
        let mut c = ControlCycle::new(rig.clone(), Law::new(LawKind::Ftsm, &gains, &rig), PaperTrajectory::new(None), 1e-3, 1.0);
        sim::run(&mut c, SimOptions { quantise, ..SimOptions::default() }, 2500).unwrap();
        Vector6::from(c.metrics.max_abs_joint_error_m)
    };
    let (q, exact) = (run(true), run(false));
    assert!(q != exact, "quantisation must be in effect");
    assert!((q - exact).amax() < 2e-4, "{q} vs {exact}");
}

#[test]
fn one_period_of_feedback_delay_makes_the_proposed_law_chatter() {
    let _beside = hil_tests::beside_other_tests();
    // Measured, not hidden: with one period of delay, law (20)'s force changes by kN per cycle.
    let rig = Rig::paper();
    let gains = Gains::paper();
    let chatter = |delay: usize| {
        let mut c = ControlCycle::new(rig.clone(), Law::new(LawKind::Ftsm, &gains, &rig), PaperTrajectory::new(None), 1e-3, 1.0);
        sim::run(&mut c, SimOptions { feedback_delay_cycles: delay as f64, ..SimOptions::default() }, 2000).unwrap();
        c.metrics.mean_abs_force_step_n
    };
    let (now, late) = (chatter(0), chatter(1));
    assert!(late > 10.0 * now, "force step per cycle: {now} N without delay, {late} N with one period");
}

/// A fractional feedback delay is the plant's state that long before t_k: it tends to no delay as
/// the fraction goes to zero (the same run), and the chatter of law (20) grows with it towards the
/// whole period's; the metrics judge the feedback against the reference of its own instant.
#[test]
fn a_fractional_feedback_delay_lies_between_none_and_one_period() {
    let _beside = hil_tests::beside_other_tests();
    let rig = Rig::paper();
    let gains = Gains::paper();
    let run = |delay: f64| {
        let mut c = ControlCycle::new(rig.clone(), Law::new(LawKind::Ftsm, &gains, &rig), PaperTrajectory::new(None), 1e-3, 1.0);
        sim::run(&mut c, SimOptions { feedback_delay_cycles: delay, ..SimOptions::default() }, 2000).unwrap();
        c.metrics
    };
    let (zero, tiny) = (run(0.0), run(1e-6));
    // (The sliding-mode law with its 1 mm/s boundary layer amplifies the split integration step's
    // rounding: the same run to within a percent.)
    assert!((zero.mean_abs_force_step_n - tiny.mean_abs_force_step_n).abs() < 1e-2 * zero.mean_abs_force_step_n, "{} vs {}", zero.mean_abs_force_step_n, tiny.mean_abs_force_step_n);
    for leg in 0..6 {
        let (a, b) = (zero.max_abs_joint_error_m[leg], tiny.max_abs_joint_error_m[leg]);
        assert!((a - b).abs() < 1e-2 * a, "leg {}: {a} vs {b}", leg + 1);
    }
    let steps: Vec<f64> = [0.0, 0.3, 0.6, 1.0].iter().map(|&d| run(d).mean_abs_force_step_n).collect();
    // A third of a period costs little; from about half a period the chatter grows with the delay.
    assert!(steps[1] < 1.5 * steps[0] && steps[2] > 2.0 * steps[0] && steps[3] > 2.0 * steps[2], "force step per cycle against delay 0, 0.3, 0.6, 1: {steps:?}");
    assert!(SimulatedPlantCheck::rejects(-0.5) && SimulatedPlantCheck::rejects(f64::NAN) && SimulatedPlantCheck::rejects(65.0));
}

struct SimulatedPlantCheck;
impl SimulatedPlantCheck {
    fn rejects(delay: f64) -> bool {
        let mut c = ControlCycle::new(Rig::paper(), Law::new(LawKind::Pid, &Gains::paper(), &Rig::paper()), PaperTrajectory::new(None), 1e-3, 1.0);
        matches!(sim::run(&mut c, SimOptions { feedback_delay_cycles: delay, ..SimOptions::default() }, 10), Err(sim::SimError::DelayTooLong(_)))
    }
}
