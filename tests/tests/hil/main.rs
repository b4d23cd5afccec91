//! The integration tests across the crates: one test binary (one link of the workspace with
//! Zenoh and iceoryx2, not one per file), a module per subject. `cargo test --test hil
//! closed_loop::` runs one module's tests.

mod closed_loop;
mod delay_compensation;
mod docs_commands;
mod drive_behaviours;
mod faults;
mod hil_loop;
mod modelled_bus;
mod modelled_faults;
mod no_alloc;
mod python_canopen;
mod remote_telemetry;
mod rt_no_alloc;
mod seams;
mod telemetry;

/// The binary's one global allocator: it counts the allocations of the threads that asked it to
/// (`counting::start` .. `counting::stop`), each thread its own count, so two tests counting at
/// once (or the harness's threads allocating meanwhile) do not mix.
pub mod counting {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    struct Counting;

    thread_local! {
        static COUNTING: Cell<bool> = const { Cell::new(false) };
        static COUNTED: Cell<u64> = const { Cell::new(0) };
    }

    fn note() {
        // try_with: the thread-locals may be gone while a thread exits.
        if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
            let _ = COUNTED.try_with(|n| n.set(n.get() + 1));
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

    /// Counts this thread's allocations from now, from zero.
    pub fn start() {
        COUNTED.with(|n| n.set(0));
        COUNTING.with(|c| c.set(true));
    }

    /// Stops counting this thread's allocations; returns how many there were since `start`.
    pub fn stop() -> u64 {
        COUNTING.with(|c| c.set(false));
        COUNTED.with(|n| n.replace(0))
    }

    /// The counter itself works: one allocation while counting is one count.
    pub fn assert_it_counts() {
        start();
        let probe = std::hint::black_box(Box::new(7u64));
        let counted = stop();
        drop(probe);
        assert_eq!(counted, 1, "the counting allocator counted {counted} allocations of one Box");
    }

    #[test]
    fn the_counting_allocator_counts_only_the_thread_that_asked() {
        assert_it_counts();
        // A first spawn initialises what the standard library caches (the minimum stack size).
        std::thread::spawn(|| ()).join().unwrap();
        start();
        std::thread::spawn(|| drop(std::hint::black_box(vec![1u8; 64]))).join().unwrap();
        // The spawn itself allocates here (its closure, the thread handle); the vector did not
        // count: the other thread was not counting.
        let here = stop();
        start();
        let other = std::thread::spawn(|| {
            start();
            drop(std::hint::black_box(vec![1u8; 64]));
            stop()
        })
        .join()
        .unwrap();
        let after = stop();
        assert_eq!(other, 1, "the other thread counted its own allocation");
        assert_eq!(here, after, "a thread's count is its own: the same spawn counted the same here");
    }
}
