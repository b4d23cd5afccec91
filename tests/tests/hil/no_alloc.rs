//! The control loop on the simulated plant allocates nothing: counted with a global allocator.

use crate::counting;

use bridge::Rig;
use std::sync::atomic::AtomicBool;

use controller::control_loop::{run_loop, LoopBounds, LoopController, LoopOutcome};
use controller::cycle::ControlCycle;
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use controller::sim::{self, SimOptions, SimulatedPlant};
use controller::trajectory::PaperTrajectory;
use plant_emulator::dynamics::PlantState;


#[test]
fn the_simulated_control_loop_allocates_nothing() {
    let _beside = hil_tests::beside_other_tests();
    counting::assert_it_counts();
    let rig = Rig::paper();
    let gains = Gains::paper();
    // With a delay the delay-compensated law runs its predictor and its bounded step too.
    for (kind, delay) in LawKind::ALL.iter().map(|k| (*k, 0.0)).chain([(LawKind::FtsmDc, 1.5)]) {
        let mut cycle = ControlCycle::new(rig.clone(), Law::new(kind, &gains, &rig), PaperTrajectory::new(None), 1e-3, 1.0).with_trace(3000);
        let start = PlantState::at_rest(cycle.trajectory.pose(0.0).pose);
        let options = SimOptions { feedback_delay_cycles: delay, ..SimOptions::default() };
        let mut plant = SimulatedPlant::new(&rig, start, cycle.period_s, options).unwrap();
        let mut supervisor = sim::supervisor_for(&cycle);
        let mut out = LoopOutcome::new();
        let initial = controller::bus_port::initial_measurement(&cycle);
        let never = AtomicBool::new(false);
        // The whole loop: the port (plant), the supervisor, the law, the metrics, the trace.
        counting::start();
        run_loop(&mut plant, LoopController { cycle: &mut cycle, supervisor: &mut supervisor, initial }, LoopBounds { cycles: 2000, stop: &never }, &mut out, &mut |_| {});
        let counted = counting::stop();
        assert!(out.stop.is_none(), "{:?}", out.stop);
        assert_eq!(counted, 0, "{kind:?} (delay {delay}): {counted} allocations in 2000 cycles");
        assert_eq!(cycle.trace().len(), 2000, "the trace recorded every cycle");
        if let controller::laws::Law::FtsmDc(law) = &cycle.law {
            assert!(delay == 0.0 || law.bounded_cycles > 0, "the bounded step must have run");
            assert_eq!(law.prediction_failures, 0);
        }
    }
}

/// The replay's plant (`controller sim --replay-timing`) in the same loop: a recorded run's
/// timing replayed with the delay-aware law allocates nothing either.
#[test]
fn the_replayed_control_loop_allocates_nothing() {
    let _beside = hil_tests::beside_other_tests();
    let assets = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/replay");
    let read = |name: &str| std::fs::read_to_string(assets.join(name)).unwrap();
    let controller = bridge::loop_timing::ControllerTimingRecord::parse(&read("ftsm-dc-controller-timing.csv")).unwrap();
    let drives = bridge::loop_timing::parse_drive_timing(&read("ftsm-dc-drive-timing.csv")).unwrap();
    let timing = controller::replay::ReplayTiming::join(&controller, Some(&drives)).unwrap();
    let rig = Rig::paper();
    let mut cycle = ControlCycle::new(rig.clone(), Law::new(LawKind::FtsmDc, &Gains::paper(), &rig), PaperTrajectory::new(None), 1e-3, 1.0).with_trace(2000);
    let start = PlantState::at_rest(cycle.trajectory.pose(0.0).pose);
    let mut plant = controller::replay::ReplayPlant::new(&cycle, start, SimOptions::default(), timing, 2000).unwrap();
    let mut supervisor = sim::supervisor_for(&cycle);
    let mut out = LoopOutcome::new();
    let initial = controller::bus_port::initial_measurement(&cycle);
    counting::start();
    run_loop(&mut plant, LoopController { cycle: &mut cycle, supervisor: &mut supervisor, initial }, LoopBounds { cycles: 2000, stop: &AtomicBool::new(false) }, &mut out, &mut |_| {});
    let counted = counting::stop();
    assert!(out.stop.is_none(), "{:?}", out.stop);
    assert_eq!(counted, 0, "{counted} allocations in 2000 replayed cycles");
    assert_eq!(cycle.trace().len(), 2000);
}
