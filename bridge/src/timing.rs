//! Real-time set-up and timing, for both processes: SCHED_FIFO, mlockall, the online CPUs and pinning, prefaulting, absolute sleeps
//! on CLOCK_MONOTONIC, and the latency histograms.

use hdrhistogram::Histogram;

/// What the real-time set-up achieved (each step warns and goes on where not permitted).
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct RtSetup {
    pub fifo_priority: Option<i32>,
    pub memory_locked: bool,
    pub cpu: Option<usize>,
    /// /dev/cpu_dma_latency held at 0 µs (no deep C-states), as cyclictest does.
    pub cpu_dma_latency_zero: bool,
    /// The CPUs kept from halting while the run lasted (`KeepAwake`; empty: none).
    #[serde(default)]
    pub kept_awake: Vec<usize>,
    pub warnings: Vec<String>,
}

/// Held open for the life of the process: the kernel keeps the latency request while it is.
static DMA_LATENCY: std::sync::OnceLock<std::fs::File> = std::sync::OnceLock::new();

fn request_zero_dma_latency() -> std::io::Result<()> {
    use std::io::Write;
    if DMA_LATENCY.get().is_some() {
        return Ok(());
    }
    let mut f = std::fs::OpenOptions::new().write(true).open("/dev/cpu_dma_latency")?;
    f.write_all(&0i32.to_ne_bytes())?;
    let _ = DMA_LATENCY.set(f);
    Ok(())
}

pub fn setup(priority: Option<i32>, cpu: Option<usize>) -> RtSetup {
    let mut r = RtSetup::default();
    if let Some(p) = priority {
        let param = libc::sched_param { sched_priority: p };
        // SAFETY: plain syscall on the calling thread with a valid parameter struct.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
            r.fifo_priority = Some(p);
        } else {
            r.warnings.push(format!("SCHED_FIFO priority {p} not permitted ({}); running with normal scheduling", std::io::Error::last_os_error()));
        }
    }
    // SAFETY: plain syscall.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
        r.memory_locked = true;
    } else {
        r.warnings.push(format!("mlockall failed ({}); page faults may delay cycles", std::io::Error::last_os_error()));
    }
    if let Some(c) = cpu {
        // SAFETY: a zeroed cpu_set_t is valid; CPU_SET stays inside it for c < CPU_SETSIZE.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if c < libc::CPU_SETSIZE as usize {
                libc::CPU_SET(c, &mut set);
            }
            if c < libc::CPU_SETSIZE as usize && libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0 {
                r.cpu = Some(c);
            } else {
                r.warnings.push(format!("--cpu {c}: pinning failed ({})", std::io::Error::last_os_error()));
            }
        }
    }
    match request_zero_dma_latency() {
        Ok(()) => r.cpu_dma_latency_zero = true,
        Err(e) => r.warnings.push(format!("/dev/cpu_dma_latency: {e}; idle states may add wake-up latency")),
    }
    prefault_stack();
    r
}

/// The online CPUs, from /sys/devices/system/cpu/online; where that cannot be read, CPUs
/// 0..available_parallelism.
pub fn online_cpus() -> Vec<usize> {
    std::fs::read_to_string("/sys/devices/system/cpu/online")
        .ok()
        .and_then(|s| parse_cpu_list(&s))
        .unwrap_or_else(|| (0..std::thread::available_parallelism().map_or(1, |n| n.get())).collect())
}

/// A kernel CPU list ("0-3,5,7-8"); None if it is malformed or empty.
pub fn parse_cpu_list(list: &str) -> Option<Vec<usize>> {
    let mut cpus = Vec::new();
    for part in list.trim().split(',') {
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (usize, usize) = (a.trim().parse().ok()?, b.trim().parse().ok()?);
                if b < a {
                    return None;
                }
                cpus.extend(a..=b);
            }
            None => cpus.push(part.trim().parse().ok()?),
        }
    }
    (!cpus.is_empty()).then_some(cpus)
}

/// For a helper thread spawned by a real-time loop's thread (which `setup` made SCHED_FIFO and
/// maybe pinned): it inherited both, so at the loop's priority on the loop's CPU it would hold
/// the loop off whenever it runs (FIFO does not preempt an equal priority; seen: the telemetry
/// relay beside a pinned controller, drives timing out on late commands). It takes normal
/// scheduling on every online CPU instead. Returns what could not be done.
pub fn leave_realtime() -> Vec<String> {
    let mut warnings = Vec::new();
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: plain syscall on the calling thread with a valid parameter struct.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) } != 0 {
        warnings.push(format!("normal scheduling refused ({})", std::io::Error::last_os_error()));
    }
    // SAFETY: a zeroed cpu_set_t is valid; CPU_SET stays inside it for c < CPU_SETSIZE.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for c in online_cpus().into_iter().filter(|&c| c < libc::CPU_SETSIZE as usize) {
            libc::CPU_SET(c, &mut set);
        }
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            warnings.push(format!("every CPU refused ({})", std::io::Error::last_os_error()));
        }
    }
    warnings
}

/// `--keep-awake` as both programs take it: the spinners when `wanted`, the CPUs they spin on
/// recorded in `setup.kept_awake`, and what went wrong as warnings (the run goes on without).
pub fn keep_awake_if(wanted: bool, setup: &mut RtSetup) -> (Option<KeepAwake>, Vec<String>) {
    let mut warnings = Vec::new();
    let keep = if wanted {
        KeepAwake::start().map_err(|e| warnings.push(format!("--keep-awake: {e}"))).ok()
    } else {
        None
    };
    setup.kept_awake = keep.as_ref().map_or(Vec::new(), |k| k.cpus.clone());
    if keep.is_some() && setup.kept_awake.len() < online_cpus().len() {
        warnings.push(format!("--keep-awake: spinning on CPUs {:?} only (SCHED_IDLE or the CPU refused on the others)", setup.kept_awake));
    }
    (keep, warnings)
}

/// Keeps every online CPU from halting while it lives: one SCHED_IDLE thread per CPU that spins
/// whenever nothing else wants the CPU. A virtual CPU that halts in idle is the host's to wake:
/// a real-time thread's timer or frame then waits until the host runs that vCPU again (measured
/// on this machine kind, cyclictest 1 ms, FIFO 90: p99 141–220 µs idle, 46–68 µs with these
/// threads, in alternating 5 s rounds). It is the guest's own halt polling (`idle=poll`,
/// cpuidle-haltpoll) where the kernel offers none. SCHED_IDLE yields to any other thread at once;
/// the spin has no PAUSE, which a hypervisor may take for a lock spin and deschedule.
pub struct KeepAwake {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
    pub cpus: Vec<usize>,
}

impl KeepAwake {
    /// Starts the spinners; `cpus` lists those that run (a spinner that cannot take SCHED_IDLE
    /// or its CPU does not spin: spawned from the loop's thread, it would otherwise spin at the
    /// loop's priority).
    pub fn start() -> std::io::Result<KeepAwake> {
        use std::sync::atomic::{AtomicBool, Ordering};
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let mut keep = KeepAwake { stop: stop.clone(), threads: Vec::new(), cpus: Vec::new() };
        let mut started = Vec::new();
        for cpu in online_cpus() {
            let flag = stop.clone();
            let (ready_tx, ready_rx) = std::sync::mpsc::channel();
            // On error `keep` drops: the spinners already started stop and are joined.
            let handle = std::thread::Builder::new().name("keep-awake".into()).stack_size(64 * 1024).spawn(move || {
                let param = libc::sched_param { sched_priority: 0 };
                // SAFETY: plain syscalls on this thread; a zeroed cpu_set_t is valid and CPU_SET
                // stays inside it for cpu < CPU_SETSIZE.
                let ready = unsafe {
                    let mut set: libc::cpu_set_t = std::mem::zeroed();
                    cpu < libc::CPU_SETSIZE as usize && {
                        libc::CPU_SET(cpu, &mut set);
                        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
                    } && libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) == 0
                        && libc::sched_getscheduler(0) == libc::SCHED_IDLE
                };
                let _ = ready_tx.send(ready);
                if ready {
                    while !flag.load(Ordering::Relaxed) {}
                }
            })?;
            keep.threads.push(handle);
            if ready_rx.recv().unwrap_or(false) {
                started.push(cpu);
            }
        }
        keep.cpus = started;
        Ok(keep)
    }

    /// Lets the CPUs halt again.
    pub fn stop(mut self) {
        self.halt_threads();
    }

    fn halt_threads(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for KeepAwake {
    fn drop(&mut self) {
        self.halt_threads();
    }
}

/// Touches stack pages the loop may use, so the first cycles do not fault them in.
#[inline(never)]
fn prefault_stack() {
    let mut buf = [0u8; 256 * 1024];
    for i in (0..buf.len()).step_by(4096) {
        buf[i] = 1;
    }
    std::hint::black_box(&buf);
}

/// CLOCK_MONOTONIC in nanoseconds.
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: valid pointer to a timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// The calling thread's CPU time (CLOCK_THREAD_CPUTIME_ID) in nanoseconds: what its work
/// cost, apart from the time it slept or was held.
pub fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: valid pointer to a timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// CLOCK_REALTIME in nanoseconds since the epoch.
pub fn wall_now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: valid pointer to a timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_REALTIME, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// A kernel receive stamp (CLOCK_REALTIME, as SO_TIMESTAMPNS and SocketCAN give it) on
/// CLOCK_MONOTONIC, by the two clocks' offset read now: exact unless the wall clock is stepped
/// between the stamp and this call (microseconds apart). A stamp from the future is now.
pub fn wall_ns_to_monotonic_ns(wall_ns: u64) -> u64 {
    // The wall clock read between two monotonic reads; of three tries the tightest pair, so a
    // preemption between the reads does not enter the offset.
    let mut best = (u64::MAX, 0u64, 0u64);
    for _ in 0..3 {
        let (before, wall, after) = (now_ns(), wall_now_ns(), now_ns());
        if after - before < best.0 {
            best = (after - before, before + (after - before) / 2, wall);
        }
        if best.0 < 1_000 {
            break;
        }
    }
    let (_, mono, wall) = best;
    mono.saturating_sub(wall.saturating_sub(wall_ns))
}

pub fn wall_to_monotonic_ns(t: std::time::SystemTime) -> u64 {
    wall_ns_to_monotonic_ns(t.duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64))
}

/// Sleeps until the absolute CLOCK_MONOTONIC time `t_ns` (clock_nanosleep, TIMER_ABSTIME).
pub fn sleep_until_ns(t_ns: u64) {
    let ts = libc::timespec { tv_sec: (t_ns / 1_000_000_000) as libc::time_t, tv_nsec: (t_ns % 1_000_000_000) as libc::c_long };
    loop {
        // SAFETY: valid timespec; the remainder pointer may be null with TIMER_ABSTIME.
        let r = unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
        if r != libc::EINTR {
            return;
        }
    }
}

/// The four latency histograms of a run (1 ns to 10 s, 3 significant digits), fixed size: recording
/// never allocates.
pub struct Latencies {
    /// Wake-up latency: actual wake − scheduled t_k.
    pub wakeup: Histogram<u64>,
    /// Period: wake_k − wake_k−1.
    pub period: Histogram<u64>,
    /// Compute: the law's part of the cycle.
    pub compute: Histogram<u64>,
    /// Bus round trip: SYNC sent → sixth TPDO1 in.
    pub bus_rtt: Histogram<u64>,
    /// Cycle: wake → last RPDO1 out.
    pub cycle: Histogram<u64>,
}

pub fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("valid bounds")
}

impl Latencies {
    pub fn new() -> Latencies {
        Latencies { wakeup: histogram(), period: histogram(), compute: histogram(), bus_rtt: histogram(), cycle: histogram() }
    }

    pub fn percentiles(&self) -> LatencyPercentiles {
        LatencyPercentiles { wakeup: percentiles_us(&self.wakeup), period: percentiles_us(&self.period), compute: percentiles_us(&self.compute), bus_rtt: percentiles_us(&self.bus_rtt), cycle: percentiles_us(&self.cycle) }
    }

}

impl Default for Latencies {
    fn default() -> Latencies {
        Latencies::new()
    }
}

/// Records a value (ns), saturating into the histogram's range.
pub fn record(h: &mut Histogram<u64>, ns: u64) {
    let _ = h.record(ns.clamp(1, 10_000_000_000));
}

/// A histogram's percentiles in µs (0.1 µs resolution), as every summary and report spells
/// them: `p50`, `p90`, `p99`, `p999` (99.9 %), `p9999` (99.99 %), `max`; all absent when the
/// histogram is empty.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Percentiles {
    pub count: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p50: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p90: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p99: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p999: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p9999: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<f64>,
}

impl Percentiles {
    /// The columns of a percentile table, with their headings.
    pub const COLUMNS: [&'static str; 6] = ["p50", "p90", "p99", "p99.9", "p99.99", "max"];

    /// The values in `COLUMNS` order.
    pub fn values(&self) -> [Option<f64>; 6] {
        [self.p50, self.p90, self.p99, self.p999, self.p9999, self.max]
    }
}

/// The five latency histograms' percentiles (µs), as summaries and reports carry them.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct LatencyPercentiles {
    pub wakeup: Percentiles,
    pub period: Percentiles,
    pub compute: Percentiles,
    pub bus_rtt: Percentiles,
    pub cycle: Percentiles,
}

impl LatencyPercentiles {
    /// The rows with their names, in the order reports list them.
    pub fn rows(&self) -> [(&'static str, &Percentiles); 5] {
        [("wakeup", &self.wakeup), ("period", &self.period), ("compute", &self.compute), ("bus_rtt", &self.bus_rtt), ("cycle", &self.cycle)]
    }
}

/// A histogram of ns as percentiles in µs.
pub fn percentiles_us(h: &Histogram<u64>) -> Percentiles {
    let us = |v: u64| Some((v as f64 / 1000.0 * 10.0).round() / 10.0);
    if h.is_empty() {
        return Percentiles::default();
    }
    Percentiles {
        count: h.len(),
        p50: us(h.value_at_quantile(0.50)),
        p90: us(h.value_at_quantile(0.90)),
        p99: us(h.value_at_quantile(0.99)),
        p999: us(h.value_at_quantile(0.999)),
        p9999: us(h.value_at_quantile(0.9999)),
        max: us(h.max()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_kernel_cpu_list_is_read_with_its_ranges_and_gaps() {
        assert_eq!(parse_cpu_list("0-1\n"), Some(vec![0, 1]));
        assert_eq!(parse_cpu_list("0,2-4,7"), Some(vec![0, 2, 3, 4, 7]));
        assert_eq!(parse_cpu_list("3"), Some(vec![3]));
        assert_eq!(parse_cpu_list(""), None);
        assert_eq!(parse_cpu_list("4-2"), None);
        assert_eq!(parse_cpu_list("0-x"), None);
    }
}
