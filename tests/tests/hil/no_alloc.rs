//! The control loop on the simulated plant allocates nothing: counted with a global allocator.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

use bridge::Rig;
use std::sync::atomic::AtomicBool;

use controller::control_loop::{run_loop, LoopOutcome};
use controller::cycle::ControlCycle;
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use controller::sim::{self, SimOptions, SimulatedPlant};
use controller::trajectory::PaperTrajectory;
use plant_emulator::dynamics::PlantState;

struct Counting;
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
thread_local! {
    // Only the loop's own thread counts: the test harness's threads allocate when they like.
    static COUNTING: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

fn note() {
    if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn the_simulated_control_loop_allocates_nothing() {
    // The counter itself works: one allocation while counting is one count.
    COUNTING.with(|c| c.set(true));
    let probe = std::hint::black_box(Box::new(7u64));
    COUNTING.with(|c| c.set(false));
    drop(probe);
    assert_eq!(ALLOCATIONS.swap(0, Ordering::Relaxed), 1);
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
        COUNTING.with(|c| c.set(true));
        run_loop(&mut plant, &mut cycle, &mut supervisor, initial, 2000, &never, &mut out, &mut |_| {});
        COUNTING.with(|c| c.set(false));
        let counted = ALLOCATIONS.swap(0, Ordering::Relaxed);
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
    let assets = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/replay");
    let read = |name: &str| std::fs::read_to_string(assets.join(name)).unwrap();
    let controller = bridge::loop_timing::ControllerTiming::parse(&read("ftsm-dc-controller-timing.csv")).unwrap();
    let drives = bridge::loop_timing::parse_drive_timing(&read("ftsm-dc-drive-timing.csv")).unwrap();
    let timing = controller::replay::ReplayTiming::join(&controller, Some(&drives)).unwrap();
    let rig = Rig::paper();
    let mut cycle = ControlCycle::new(rig.clone(), Law::new(LawKind::FtsmDc, &Gains::paper(), &rig), PaperTrajectory::new(None), 1e-3, 1.0).with_trace(2000);
    let start = PlantState::at_rest(cycle.trajectory.pose(0.0).pose);
    let mut plant = controller::replay::ReplayPlant::new(&cycle, start, SimOptions::default(), timing, 2000).unwrap();
    let mut supervisor = sim::supervisor_for(&cycle);
    let mut out = LoopOutcome::new();
    let initial = controller::bus_port::initial_measurement(&cycle);
    COUNTING.with(|c| c.set(true));
    run_loop(&mut plant, &mut cycle, &mut supervisor, initial, 2000, &AtomicBool::new(false), &mut out, &mut |_| {});
    COUNTING.with(|c| c.set(false));
    let counted = ALLOCATIONS.swap(0, Ordering::Relaxed);
    assert!(out.stop.is_none(), "{:?}", out.stop);
    assert_eq!(counted, 0, "{counted} allocations in 2000 replayed cycles");
    assert_eq!(cycle.trace().len(), 2000);
}
