//! The real-time cyclic phase over a real transport allocates nothing: a counting allocator
//! counts the controller thread's allocations during the whole cyclic phase.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use bridge::transport::BusSpec;
use controller::laws::LawKind;
use hil_tests::*;

struct Counting;
static COUNTED: AtomicU64 = AtomicU64::new(0);
thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn note() {
    // try_with: the thread-local may be gone while a thread exits.
    if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
        COUNTED.fetch_add(1, Ordering::Relaxed);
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
fn the_real_time_cyclic_phase_allocates_nothing() {
    // The counter itself works: one allocation while counting is one count.
    COUNTING.with(|c| c.set(true));
    let probe = std::hint::black_box(Box::new(7u64));
    COUNTING.with(|c| c.set(false));
    drop(probe);
    assert_eq!(COUNTED.swap(0, Ordering::Relaxed), 1);

    let bus = private_udp_bus(11);
    // Lockstep: the same cyclic code (only the feedback deadline differs), but a run that cannot
    // be cut short by this noisy machine's scheduling, so the count covers every cycle.
    let (emulator, _) = spawn_emulator(&bus, emulator_config(&[1, 2, 3, 4, 5, 6], true));
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    let never = AtomicBool::new(false);
    for kind in [LawKind::Ftsm] {
        let (_, outcome) = run_controller_with(t.as_mut(), kind, 2000, true, &never, &format!("hexapod/alloc-{}", std::process::id()), |cyclic| {
            COUNTING.with(|c| c.set(true));
            cyclic();
            COUNTING.with(|c| c.set(false));
        })
        .unwrap();
        assert_eq!(outcome.stop_reason, None, "the run must complete for the count to cover it");
        assert_eq!(outcome.cycles_run, 2000);
        assert!(outcome.latencies.cycle.len() == 2000);
    }
    assert_eq!(COUNTED.load(Ordering::Relaxed), 0, "allocations in the cyclic phase");
    emulator.join().unwrap().unwrap();
}
