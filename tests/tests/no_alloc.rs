//! The control cycle allocates nothing in steady state: counted with a global allocator.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

use bridge::Rig;
use controller::cycle::{ControlCycle, PlantPort};
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use controller::sim::{SimOptions, SimulatedPlant};
use controller::trajectory::PaperTrajectory;
use plant_emulator::dynamics::PlantState;

struct Counting;
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn control_cycle_allocates_nothing() {
    let rig = Rig::paper();
    let gains = Gains::paper();
    for kind in LawKind::ALL {
        let mut cycle = ControlCycle::new(rig.clone(), Law::new(kind, &gains), PaperTrajectory::new(None), 1e-3, 1.0).with_trace(3000);
        let mut plant = SimulatedPlant::new(&rig, PlantState::at_rest(cycle.trajectory.pose(0.0).pose), SimOptions::default()).unwrap();
        for k in 0..100 {
            cycle.run_cycle(&mut plant, k).unwrap();
        }
        // Count only the controller's part (read is the plant's; the bus replaces it in real time).
        let mut counted = 0;
        for k in 100..2000 {
            let (latched, m) = plant.read(k).unwrap();
            let before = ALLOCATIONS.load(Ordering::Relaxed);
            let out = cycle.compute(k, latched, &m).unwrap();
            counted += ALLOCATIONS.load(Ordering::Relaxed) - before;
            plant.write(k, &out.forces).unwrap();
        }
        assert_eq!(counted, 0, "{kind:?}: {counted} allocations in 1900 cycles");
        assert_eq!(cycle.trace().len(), 2000, "the trace recorded every cycle");
    }
}
