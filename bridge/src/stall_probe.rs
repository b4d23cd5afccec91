//! Who stalled the loop: a cyclictest-like probe thread beside it, and the host's steal time.
//!
//! A probe sleeps on an absolute 1 ms grid of CLOCK_MONOTONIC one SCHED_FIFO priority above the
//! loop and records how late it woke; one probe is pinned to each CPU. It shares nothing with the
//! loop (the loop neither reads nor waits for it). Above the loop's priority a probe is held only
//! by what is not ours — the hypervisor taking its vCPU away, or the kernel — so an overrun burst
//! during which a probe was held is the host's, and a burst no probe saw is ours. One probe per
//! CPU rather than one on another CPU: measured on this machine kind, the host takes one vCPU
//! away at a time (the probe on the other CPU saw only 11 of 46 bursts), so a probe elsewhere
//! would call most host stalls ours.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use hdrhistogram::Histogram;

use crate::timing::online_cpus;

/// The probe counts a wake-up this late as a stall.
pub const PROBE_STALL_NS: u64 = 500_000;
/// Most stalls the probe lists (it counts all).
const MAX_LISTED_STALLS: usize = 100_000;
/// A probe's stack (it needs little): under mlockall the whole stack is faulted in when the
/// thread is made, in the caller's time.
const PROBE_STACK: usize = 256 * 1024;
/// The fixed work a probe does at each wake-up, about this long on a CPU running at full speed.
const WORK_NS: u64 = 5_000;
/// A wake-up's work that took this many times its fastest is a slowed CPU: the host time-sliced
/// the vCPU (or interrupts took it) finer than a hold the wake-up would show. Nothing of ours
/// runs above a probe, so nothing of ours can slow its work.
pub const SLOW_FACTOR: u64 = 4;
/// …and at least this much longer than its fastest (a single interrupt of a few µs is not it).
const SLOW_MIN_EXTRA_NS: u64 = 20_000;

/// One wake-up of the probe that came late: scheduled at `at_ns`, woke `late_ns` after it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ProbeStall {
    pub at_ns: u64,
    pub late_ns: u64,
}

/// One wake-up whose fixed work ran slow: at `at_ns` it took `took_ns`, `SLOW_FACTOR` or more
/// times the fastest the probe ever did it in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SlowWork {
    pub at_ns: u64,
    pub took_ns: u64,
    pub fastest_ns: u64,
}

impl SlowWork {
    /// How much longer than its fastest the work took (ns): the CPU time the probe lost.
    pub fn lost_ns(&self) -> u64 {
        self.took_ns.saturating_sub(self.fastest_ns)
    }
}

/// What the probe saw.
#[derive(Debug, Clone)]
pub struct ProbeRecord {
    pub wakeup: Histogram<u64>,
    pub stalls: Vec<ProbeStall>,
    pub stalls_total: u64,
    /// Wake-ups whose work ran slow (the first `MAX_LISTED_STALLS`; all are counted).
    pub slow: Vec<SlowWork>,
    pub slow_total: u64,
    /// The fastest the probe did its work (ns).
    pub work_fastest_ns: u64,
    pub cpu: Option<usize>,
    pub priority: Option<i32>,
    pub warnings: Vec<String>,
}

impl ProbeRecord {
    /// A record with nothing seen yet (to judge stalls and slow wake-ups read from elsewhere).
    pub fn empty(cpu: Option<usize>) -> ProbeRecord {
        ProbeRecord {
            wakeup: Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).expect("valid bounds"),
            stalls: Vec::new(),
            stalls_total: 0,
            slow: Vec::new(),
            slow_total: 0,
            work_fastest_ns: 0,
            cpu,
            priority: None,
            warnings: Vec::new(),
        }
    }

    /// Wake-ups later than `ns` (the cyclictest figure: "cycles over 3 ms").
    pub fn count_over(&self, ns: u64) -> u64 {
        self.wakeup.count_between(ns.saturating_add(1), u64::MAX)
    }

    /// Whether the probe was held at any moment of `[from_ns, to_ns]`, and its longest hold there.
    pub fn held_during(&self, from_ns: u64, to_ns: u64) -> Option<u64> {
        self.stalls.iter().filter(|s| s.at_ns <= to_ns && s.at_ns + s.late_ns >= from_ns).map(|s| s.late_ns).max()
    }

    /// All the probe's holds in `[from_ns, to_ns]` together, each clipped to the window (ns):
    /// holds under a period each, one after the other, take the CPU as surely as one long one.
    pub fn held_in_total(&self, from_ns: u64, to_ns: u64) -> u64 {
        self.stalls.iter().map(|s| (s.at_ns + s.late_ns).min(to_ns).saturating_sub(s.at_ns.max(from_ns))).sum()
    }

    /// Whether the probe can witness the host: only at a real-time priority does nothing of ours
    /// run above it (without one, the loop itself can hold it or slow its work).
    pub fn is_witness(&self) -> bool {
        self.priority.is_some()
    }

    /// The wake-ups in `[from_ns, to_ns]` whose work ran slow.
    pub fn slow_during(&self, from_ns: u64, to_ns: u64) -> impl Iterator<Item = &SlowWork> {
        self.slow.iter().filter(move |w| w.at_ns >= from_ns && w.at_ns <= to_ns)
    }
}

/// The probe's fixed work: integer mixing the optimiser cannot fold away.
#[inline(never)]
fn work(rounds: u32) -> u64 {
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    for i in 0..rounds {
        x = (x ^ i as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9).rotate_left(17);
    }
    std::hint::black_box(x)
}

/// Whether work that took `took_ns` against its fastest `fastest_ns` ran on a slowed CPU.
fn is_slow(took_ns: u64, fastest_ns: u64) -> bool {
    took_ns >= SLOW_FACTOR.saturating_mul(fastest_ns) && took_ns >= fastest_ns.saturating_add(SLOW_MIN_EXTRA_NS)
}

/// Rounds of `work` that take about `WORK_NS` here: the fastest of a few timed tries.
fn calibrate_work() -> u32 {
    let rounds = 1_000;
    let fastest = (0..20)
        .map(|_| {
            let t0 = crate::timing::now_ns();
            work(rounds);
            crate::timing::now_ns() - t0
        })
        .min()
        .unwrap_or(1)
        .max(1);
    ((WORK_NS * rounds as u64) / fastest).clamp(100, 1_000_000) as u32
}

pub struct StallProbe {
    stop: Arc<AtomicBool>,
    handle: std::thread::JoinHandle<ProbeRecord>,
}

impl StallProbe {
    /// Starts the probe: `priority` (SCHED_FIFO, None for normal scheduling) and `cpu` (None: not
    /// pinned). It wakes every `interval_ns`. Returns once the probe is in its loop (or after a
    /// second at most), so that a run started after it never shares a CPU with its setup.
    pub fn start(interval_ns: u64, priority: Option<i32>, cpu: Option<usize>) -> std::io::Result<StallProbe> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let (ready_tx, ready_rx) = std::sync::mpsc::sync_channel(1);
        let handle = std::thread::Builder::new().name("stall-probe".into()).stack_size(PROBE_STACK).spawn(move || probe(interval_ns.max(10_000), priority, cpu, &flag, ready_tx))?;
        let _ = ready_rx.recv_timeout(std::time::Duration::from_secs(1));
        Ok(StallProbe { stop, handle })
    }

    /// Stops the probe and returns what it saw (None if its thread died).
    pub fn finish(self) -> Option<ProbeRecord> {
        self.stop.store(true, Ordering::Relaxed);
        self.handle.join().ok()
    }
}

fn probe(interval_ns: u64, priority: Option<i32>, cpu: Option<usize>, stop: &AtomicBool, ready: std::sync::mpsc::SyncSender<()>) -> ProbeRecord {
    let mut warnings = Vec::new();
    // Pinned first (the work is calibrated on the CPU it watches), and everything set up at the
    // caller's normal scheduling: under mlockall the lists' megabytes are faulted in as they are
    // allocated, and at SCHED_FIFO that took the CPU from the loop and the drives for a
    // millisecond at the start of every run (measured: cycles 0-3 overran, the drives' thread
    // runnable behind a probe for 1 ms).
    let mut got_cpu = None;
    if let Some(c) = cpu.filter(|&c| c < libc::CPU_SETSIZE as usize) {
        // SAFETY: a zeroed cpu_set_t is valid; CPU_SET stays inside it for c < CPU_SETSIZE.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(c, &mut set);
            if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0 {
                got_cpu = Some(c);
            } else {
                warnings.push(format!("probe: pinning to CPU {c} failed ({})", std::io::Error::last_os_error()));
            }
        }
    }
    let mut wakeup = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).expect("valid bounds");
    let mut stalls = Vec::with_capacity(MAX_LISTED_STALLS);
    let mut stalls_total = 0;
    let mut slow = Vec::with_capacity(MAX_LISTED_STALLS);
    let mut slow_total = 0;
    // The fastest of twenty runs: a preemption at normal scheduling only slows some of them.
    let rounds = calibrate_work();
    let mut got_priority = None;
    if let Some(p) = priority {
        let param = libc::sched_param { sched_priority: p };
        // SAFETY: plain syscall on the calling thread with a valid parameter struct.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
            got_priority = Some(p);
        } else {
            warnings.push(format!("probe: SCHED_FIFO {p} not permitted ({})", std::io::Error::last_os_error()));
        }
    }
    let _ = ready.send(());
    let mut fastest = u64::MAX;
    let mut next = crate::timing::now_ns() + interval_ns;
    while !stop.load(Ordering::Relaxed) {
        crate::timing::sleep_until_ns(next);
        let now = crate::timing::now_ns();
        let late = now.saturating_sub(next);
        let _ = wakeup.record(late.max(1));
        if late >= PROBE_STALL_NS {
            stalls_total += 1;
            if stalls.len() < MAX_LISTED_STALLS {
                stalls.push(ProbeStall { at_ns: next, late_ns: late });
            }
        }
        // The same work every wake-up: how fast the CPU ran just now.
        work(rounds);
        let took = crate::timing::now_ns() - now;
        fastest = fastest.min(took.max(1));
        if is_slow(took, fastest) {
            slow_total += 1;
            if slow.len() < MAX_LISTED_STALLS {
                slow.push(SlowWork { at_ns: now, took_ns: took, fastest_ns: fastest });
            }
        }
        // Stay on the grid: after a stall, the next grid point after now.
        let now = crate::timing::now_ns();
        next += interval_ns * ((now - next) / interval_ns + 1);
    }
    ProbeRecord { wakeup, stalls, stalls_total, slow, slow_total, work_fastest_ns: if fastest == u64::MAX { 0 } else { fastest }, cpu: got_cpu, priority: got_priority, warnings }
}

/// One probe pinned to each online CPU. Not the calling thread's affinity: a loop pinned to one
/// CPU (`--cpu`) would leave its probes watching that CPU only, and a hold of the other CPU (where
/// the peer runs) would pass for ours.
pub fn start_on_every_cpu(interval_ns: u64, priority: Option<i32>) -> std::io::Result<Vec<StallProbe>> {
    online_cpus().into_iter().map(|cpu| StallProbe::start(interval_ns, priority, Some(cpu))).collect()
}

/// The machine's CPU time from /proc/stat (ticks of USER_HZ): all of it, and what the
/// hypervisor stole (time a vCPU wanted to run and the host ran something else).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CpuTimes {
    pub total: u64,
    pub steal: u64,
}

impl CpuTimes {
    pub fn read() -> Option<CpuTimes> {
        CpuTimes::parse(&std::fs::read_to_string("/proc/stat").ok()?)
    }

    /// The first line of /proc/stat: `cpu user nice system idle iowait irq softirq steal …`.
    pub fn parse(stat: &str) -> Option<CpuTimes> {
        let line = stat.lines().find(|l| l.starts_with("cpu "))?;
        let v: Vec<u64> = line.split_whitespace().skip(1).map(|x| x.parse().ok()).collect::<Option<_>>()?;
        // guest and guest_nice (9th, 10th) are already in user and nice.
        let total = v.iter().take(8).sum();
        Some(CpuTimes { total, steal: *v.get(7)? })
    }

    /// Steal as a share of the CPU time since `earlier` (percent).
    pub fn steal_percent_since(&self, earlier: &CpuTimes) -> Option<f64> {
        let total = self.total.checked_sub(earlier.total)?;
        (total > 0).then(|| 100.0 * self.steal.saturating_sub(earlier.steal) as f64 / total as f64)
    }
}

/// Who held an overrun burst.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BurstCause {
    /// A probe (on any CPU, above the loop's priority) was held during the burst too, or its
    /// work ran slow: the host took the vCPU away or slowed it.
    Host,
    /// No probe was held or slowed: the burst is ours (or the peer's).
    Ours,
}

/// One run of consecutive overrunning cycles, and who held it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OverrunBurst {
    pub first: u64,
    pub last: u64,
    pub cause: BurstCause,
    /// The probe's longest hold during the burst (µs).
    pub probe_held_us: Option<f64>,
    /// The CPU time a probe's slow wake-ups lost during the burst (µs), when it made the burst
    /// the host's.
    #[serde(default)]
    pub probe_slowed_us: Option<f64>,
}

impl OverrunBurst {
    /// "cycles 120–123: host (probe held 2.1 ms)", as the report lists it.
    pub fn words(&self) -> String {
        let cycles = if self.first == self.last { format!("cycle {}", self.first) } else { format!("cycles {}–{}", self.first, self.last) };
        let held = match (self.probe_held_us, self.probe_slowed_us) {
            (Some(h), _) => format!(" (probe held {:.1} ms)", h / 1e3),
            (None, Some(s)) => format!(" (a probe's work lost {s:.0} µs to a slow CPU)"),
            (None, None) => String::new(),
        };
        let cause = match self.cause {
            BurstCause::Host => "host",
            BurstCause::Ours => "ours",
        };
        format!("{cycles}: {cause}{held}")
    }
}

/// Attributes each overrun range (`first..=last` cycle indices, cycle k scheduled at
/// `first_scheduled_ns + k·period_ns`) to the host or to us by the probes' stalls (or their
/// work running slow) in the window from one period before the range to its end.
pub fn attribute(ranges: &[(u64, u64)], first_scheduled_ns: u64, period_ns: u64, probes: &[ProbeRecord]) -> Vec<OverrunBurst> {
    ranges
        .iter()
        .map(|&(first, last)| {
            let from = first_scheduled_ns + first.saturating_sub(1) * period_ns;
            let to = first_scheduled_ns + (last + 1) * period_ns;
            let witnesses = || probes.iter().filter(|p| p.is_witness());
            let held = witnesses().filter_map(|p| p.held_during(from, to)).max();
            // Slow work that cost one probe a tenth of a period or more in the burst's window.
            let slowed = witnesses().map(|p| p.slow_during(from, to).map(SlowWork::lost_ns).sum::<u64>()).max().filter(|&ns| ns >= period_ns / 10);
            let cause = if held.is_some() || slowed.is_some() { BurstCause::Host } else { BurstCause::Ours };
            OverrunBurst { first, last, cause, probe_held_us: held.map(|ns| ns as f64 / 1e3), probe_slowed_us: slowed.map(|ns| ns as f64 / 1e3) }
        })
        .collect()
}

/// Slow wake-ups of one probe in the window before a stop that make it the host's.
pub const SLOW_WAKEUPS_FOR_HOST: usize = 3;

/// The window `attribute_stop` judges a stop at `stop_at_ns` by: the ten periods before it and
/// the one it fell in (ns, on CLOCK_MONOTONIC).
pub fn stop_window(stop_at_ns: u64, period_ns: u64) -> (u64, u64) {
    (stop_at_ns.saturating_sub(period_ns.saturating_mul(10)), stop_at_ns.saturating_add(period_ns))
}

/// Who held the loop just before a stop at `stop_at_ns`, by what the probes saw in the ten
/// periods before it (a stop takes several missed cycles; less than a period of holding
/// cannot explain one):
/// - the host held a CPU for a period or more: one probe's holds, one or several, add up to it;
/// - or the host slowed a CPU: `SLOW_WAKEUPS_FOR_HOST` or more of one probe's wake-ups did their
///   fixed work `SLOW_FACTOR` times slower than its fastest (a vCPU time-sliced finely shows no
///   hold, yet runs everything, the loop included, at a fraction of its speed).
///
/// In words, for the summary and the report ("host: …" when the host is the cause).
pub fn attribute_stop(probes: &[ProbeRecord], stop_at_ns: u64, period_ns: u64) -> String {
    let (from, to) = stop_window(stop_at_ns, period_ns);
    if !probes.is_empty() && !probes.iter().any(ProbeRecord::is_witness) {
        return "not judged: the stall probes ran without real-time priority, below nothing of ours (the loop could hold them)".to_string();
    }
    let witnesses = || probes.iter().filter(|p| p.is_witness());
    let held = witnesses().map(|p| (p.held_in_total(from, to), p.cpu)).max_by_key(|&(ns, _)| ns).filter(|&(ns, _)| ns > 0);
    let slowed = witnesses().map(|p| (p.slow_during(from, to).collect::<Vec<_>>(), p.cpu)).max_by_key(|(w, _)| w.len()).filter(|(w, _)| !w.is_empty());
    let on = |cpu: Option<usize>| cpu.map_or(String::new(), |c| format!(" on CPU {c}"));
    if let Some((ns, cpu)) = held.filter(|&(ns, _)| ns >= period_ns) {
        return format!("host: a stall probe{} was held {:.1} ms in all in the ten periods before the stop", on(cpu), ns as f64 / 1e6);
    }
    if let Some((w, cpu)) = slowed.as_ref().filter(|(w, _)| w.len() >= SLOW_WAKEUPS_FOR_HOST) {
        let worst = w.iter().map(|w| w.took_ns as f64 / w.fastest_ns.max(1) as f64).fold(0.0, f64::max);
        let which = cpu.map_or("a CPU".to_string(), |c| format!("CPU {c}"));
        return format!("host: {which} ran slow in the ten periods before the stop: {} of a stall probe's wake-ups did their fixed work {}–{:.0} times slower than its fastest", w.len(), SLOW_FACTOR, worst);
    }
    let mut seen = Vec::new();
    if let Some((ns, _)) = held {
        seen.push(format!("a stall probe was held only {:.1} ms in all", ns as f64 / 1e6));
    }
    if let Some((w, _)) = &slowed {
        seen.push(format!("{} wake-up{} ran slow", w.len(), if w.len() == 1 { "" } else { "s" }));
    }
    if seen.is_empty() {
        "no probe on this host was held or slowed in the ten periods before the stop (the peer's host, or ours)".to_string()
    } else {
        format!("in the ten periods before the stop {}: too little to explain it (the peer's host, or ours)", seen.join(" and "))
    }
}

/// A probe's figures, as summaries and reports carry them.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ProbeFigures {
    pub cpu: Option<usize>,
    pub priority: Option<i32>,
    pub wakeup: crate::timing::Percentiles,
    pub over_3ms: u64,
    pub stalls_over_0_5ms: u64,
    /// Wake-ups whose fixed work ran `SLOW_FACTOR` times slower than the fastest.
    #[serde(default)]
    pub slow_wakeups: u64,
    /// The fastest the probe did its work (µs).
    #[serde(default)]
    pub work_fastest_us: f64,
}

impl ProbeRecord {
    pub fn figures(&self) -> ProbeFigures {
        ProbeFigures {
            cpu: self.cpu,
            priority: self.priority,
            wakeup: crate::timing::percentiles_us(&self.wakeup),
            over_3ms: self.count_over(3_000_000),
            stalls_over_0_5ms: self.stalls_total,
            slow_wakeups: self.slow_total,
            work_fastest_us: self.work_fastest_ns as f64 / 1e3,
        }
    }
}

/// The host's fitness for a real-time run, measured before it: the probes alone for a moment.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Preflight {
    /// How long the probes ran (s), on how many CPUs, at which SCHED_FIFO priority.
    pub seconds: f64,
    pub cpus: usize,
    pub priority: Option<i32>,
    pub period_us: f64,
    /// Wake-up latency over every CPU's probe (µs).
    pub wakeup_p99_us: f64,
    pub wakeup_max_us: f64,
    /// Wake-ups later than half the period: a loop there has lost half its cycle.
    pub late_fraction: f64,
    pub fit: bool,
}

/// A host is fit for a period when its probes' p99 wake-up is within a quarter of the period
/// and at most one wake-up in a thousand comes later than half of it.
pub const FIT_P99_OF_PERIOD: f64 = 0.25;
pub const FIT_LATE_FRACTION: f64 = 1e-3;

impl Preflight {
    /// Judges probe records taken over `seconds` against `period_ns`.
    pub fn judge(records: &[ProbeRecord], seconds: f64, period_ns: u64) -> Preflight {
        let mut all = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).expect("valid bounds");
        for r in records {
            let _ = all.add(&r.wakeup);
        }
        let late = all.count_between(period_ns / 2 + 1, u64::MAX);
        let p99 = if all.is_empty() { 0 } else { all.value_at_quantile(0.99) };
        let late_fraction = if all.is_empty() { 1.0 } else { late as f64 / all.len() as f64 };
        Preflight {
            seconds,
            cpus: records.len(),
            priority: records.iter().find_map(|r| r.priority),
            period_us: period_ns as f64 / 1e3,
            wakeup_p99_us: p99 as f64 / 1e3,
            wakeup_max_us: all.max() as f64 / 1e3,
            late_fraction,
            fit: !all.is_empty() && (p99 as f64) <= FIT_P99_OF_PERIOD * period_ns as f64 && late_fraction <= FIT_LATE_FRACTION,
        }
    }

    /// One line for the console.
    pub fn verdict(&self) -> String {
        format!(
            "host check ({:.1} s, {} CPU{}, {}): wake-up p99 {:.0} µs, max {:.0} µs, {:.2} % later than {:.0} µs: {}",
            self.seconds,
            self.cpus,
            if self.cpus == 1 { "" } else { "s" },
            self.priority.map_or("normal scheduling".to_string(), |p| format!("SCHED_FIFO {p}")),
            self.wakeup_p99_us,
            self.wakeup_max_us,
            self.late_fraction * 100.0,
            self.period_us / 2.0,
            if self.fit {
                format!("fit for a {:.0} µs period", self.period_us)
            } else {
                format!("NOT fit for a {:.0} µs period (fit: p99 within {:.0} µs, at most {} % later): expect overruns and stops the probes attribute to the host", self.period_us, self.period_us * FIT_P99_OF_PERIOD, FIT_LATE_FRACTION * 100.0)
            }
        )
    }
}

/// Runs one probe per CPU alone for `seconds` and judges the host for `period_ns`.
pub fn preflight(seconds: f64, period_ns: u64, priority: Option<i32>) -> std::io::Result<Preflight> {
    let probes = start_on_every_cpu(period_ns, priority)?;
    std::thread::sleep(std::time::Duration::from_secs_f64(seconds));
    let records: Vec<ProbeRecord> = probes.into_iter().filter_map(StallProbe::finish).collect();
    Ok(Preflight::judge(&records, seconds, period_ns))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn probes_watch_every_online_cpu_even_from_a_thread_pinned_to_one() {
        let online = online_cpus();
        let pinned = std::thread::spawn(move || {
            // SAFETY: a zeroed cpu_set_t is valid; CPU 0 is inside it.
            unsafe {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(online[0], &mut set);
                assert_eq!(libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set), 0);
            }
            let probes = start_on_every_cpu(1_000_000, None).unwrap();
            probes.into_iter().filter_map(StallProbe::finish).map(|r| r.cpu).collect::<Vec<_>>()
        });
        let watched = pinned.join().unwrap();
        assert_eq!(watched, online_cpus().into_iter().map(Some).collect::<Vec<_>>());
    }

    fn record(stalls: &[(u64, u64)]) -> ProbeRecord {
        let mut wakeup = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).unwrap();
        for &(_, late) in stalls {
            wakeup.record(late).unwrap();
        }
        ProbeRecord { wakeup, stalls: stalls.iter().map(|&(at_ns, late_ns)| ProbeStall { at_ns, late_ns }).collect(), stalls_total: stalls.len() as u64, slow: vec![], slow_total: 0, work_fastest_ns: 5_000, cpu: Some(0), priority: Some(81), warnings: vec![] }
    }

    /// A stop is the host's when a probe's holds just before it add up to a period or more.
    #[test]
    fn a_stop_is_attributed_to_the_host_only_by_holds_of_a_period_or_more_in_all() {
        let stop = 100_000_000;
        let period = 1_000_000;
        let one_long = attribute_stop(&[record(&[(stop - 4 * period, 4_500_000)])], stop, period);
        assert!(one_long.starts_with("host: a stall probe on CPU 0 was held 4.5 ms in all"), "{one_long}");
        let short = attribute_stop(&[record(&[(stop - 2 * period, 500_000)])], stop, period);
        assert!(short.contains("held only 0.5 ms in all") && !short.starts_with("host"), "{short}");
        // Holds under a period each, one every period: 0.6 ms of each millisecond taken.
        let repeated: Vec<(u64, u64)> = (1..=5).map(|k| (stop - k * period, 600_000)).collect();
        let many_short = attribute_stop(&[record(&repeated)], stop, period);
        assert!(many_short.starts_with("host: a stall probe on CPU 0 was held 3.0 ms in all"), "{many_short}");
        // The same holds spread over two probes: neither CPU was taken for a period.
        let split = attribute_stop(&[record(&repeated[..1]), record(&repeated[1..2])], stop, period);
        assert!(!split.starts_with("host"), "{split}");
        // Long before the stop: not its cause; a hold that ends just inside the window counts
        // only for its part inside it.
        assert!(attribute_stop(&[record(&[(stop - 50 * period, 20_000_000)])], stop, period).starts_with("no probe"));
        let edge = attribute_stop(&[record(&[(stop - 10 * period - 1_100_000, 1_200_000)])], stop, period);
        assert!(edge.contains("held only 0.1 ms in all"), "{edge}");
        // A probe without real-time priority witnesses nothing: the loop may have held it.
        let mut normal = record(&[(stop - 4 * period, 4_500_000)]);
        normal.priority = None;
        assert!(attribute_stop(&[normal], stop, period).starts_with("not judged"));
    }

    #[test]
    fn a_stop_is_the_hosts_when_a_probes_work_ran_slow_at_several_wake_ups_before_it() {
        let stop = 100_000_000;
        let period = 1_000_000;
        let slowed = |ticks: &[u64]| {
            let mut r = record(&[]);
            r.slow = ticks.iter().map(|&k| SlowWork { at_ns: stop - k * period, took_ns: 60_000, fastest_ns: 5_000 }).collect();
            r.slow_total = r.slow.len() as u64;
            r
        };
        let host = attribute_stop(&[slowed(&[1, 2, 3])], stop, period);
        assert!(host.starts_with("host: CPU 0 ran slow") && host.contains("3 of a stall probe's wake-ups") && host.contains("4–12 times"), "{host}");
        let two = attribute_stop(&[slowed(&[1, 2])], stop, period);
        assert!(!two.starts_with("host") && two.contains("2 wake-ups ran slow"), "{two}");
        assert!(!attribute_stop(&[slowed(&[20, 30, 40])], stop, period).starts_with("host"), "long before the stop");
    }

    /// Slow is both: four times the fastest, and 20 µs more (a few µs of interrupt is not it).
    #[test]
    fn work_is_slow_when_it_took_four_times_its_fastest_and_twenty_microseconds_more() {
        assert!(is_slow(25_000, 5_000));
        assert!(!is_slow(19_000, 5_000), "under four times");
        assert!(!is_slow(21_000, 5_000), "four times, but only 16 µs more");
        assert!(is_slow(400_000, 100_000));
        assert!(!is_slow(u64::MAX / 2, u64::MAX / 3), "no overflow");
    }

    /// The probe records the fastest it did its work in.
    #[test]
    fn the_probes_work_is_calibrated_and_timed() {
        let rounds = calibrate_work();
        let t0 = crate::timing::now_ns();
        work(rounds);
        let took = crate::timing::now_ns() - t0;
        assert!(took > 0 && rounds >= 100, "{rounds} rounds took {took} ns");
        let p = StallProbe::start(1_000_000, None, None).unwrap();
        std::thread::sleep(std::time::Duration::from_millis(30));
        let r = p.finish().unwrap();
        assert!(r.work_fastest_ns > 0 && r.work_fastest_ns < 1_000_000, "fastest {} ns", r.work_fastest_ns);
    }

    #[test]
    fn a_burst_the_probe_was_held_in_is_the_hosts_and_one_it_was_not_is_ours() {
        // Cycle k at 1 ms + k ms. The probe was held 10 ms from 70.5 ms.
        let probe = record(&[(70_500_000, 10_000_000)]);
        let bursts = attribute(&[(71, 80), (150, 151)], 1_000_000, 1_000_000, &[record(&[]), probe.clone()]);
        assert_eq!(bursts[0].cause, BurstCause::Host);
        assert_eq!(bursts[0].probe_held_us, Some(10_000.0));
        assert_eq!(bursts[1].cause, BurstCause::Ours);
        assert_eq!(probe.count_over(3_000_000), 1);
    }

    #[test]
    fn steal_is_read_from_proc_stat() {
        let a = CpuTimes::parse("cpu  100 0 50 800 0 0 0 50 0 0\ncpu0 1 2 3\n").unwrap();
        let b = CpuTimes::parse("cpu  200 0 100 1600 0 0 0 100 0 0\n").unwrap();
        assert_eq!(a, CpuTimes { total: 1000, steal: 50 });
        assert_eq!(b.steal_percent_since(&a), Some(5.0));
        assert!(CpuTimes::parse("intr 1 2").is_none());
        assert!(CpuTimes::read().is_some(), "this machine has /proc/stat");
    }

    /// The verdict follows the figures: a quiet host is fit, one whose p99 or late share is too
    /// high is not, each with its figures.
    #[test]
    fn a_host_is_fit_when_its_wake_ups_leave_the_period_to_the_loop() {
        let quiet = |late_ns: u64, n: usize, slow: &[u64]| {
            let mut wakeup = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).unwrap();
            for _ in 0..n {
                wakeup.record(late_ns).unwrap();
            }
            for &s in slow {
                wakeup.record(s).unwrap();
            }
            ProbeRecord { wakeup, stalls: vec![], stalls_total: 0, slow: vec![], slow_total: 0, work_fastest_ns: 5_000, cpu: Some(0), priority: Some(81), warnings: vec![] }
        };
        let fit = Preflight::judge(&[quiet(40_000, 999, &[3_000_000]), quiet(50_000, 1000, &[])], 1.0, 1_000_000);
        assert!(fit.fit, "{}", fit.verdict());
        assert!((fit.late_fraction - 0.0005).abs() < 1e-9 && fit.wakeup_max_us > 2990.0 && fit.cpus == 2, "{fit:?}");
        assert!(fit.verdict().contains("fit for a 1000 µs period"), "{}", fit.verdict());
        // The 2026-12-18 hour: p99 1.8 ms.
        let slow = Preflight::judge(&[quiet(40_000, 900, &[1_800_000; 100])], 1.0, 1_000_000);
        assert!(!slow.fit && slow.wakeup_p99_us > 1700.0, "{slow:?}");
        assert!(slow.verdict().contains("NOT fit"), "{}", slow.verdict());
        // p99 fine, but 0.5 % of wake-ups past half the period.
        let bursty = Preflight::judge(&[quiet(40_000, 995, &[700_000; 5])], 1.0, 1_000_000);
        assert!(!bursty.fit && bursty.wakeup_p99_us < 100.0, "{bursty:?}");
        assert!(!Preflight::judge(&[], 1.0, 1_000_000).fit, "no probe, no verdict of fitness");
    }

    /// The SCHED_FIFO policy of this process's threads named `name` (from /proc: field 41 of a
    /// task's stat is its policy, 1 = SCHED_FIFO).
    fn fifo_threads_named(name: &str) -> Vec<bool> {
        std::fs::read_dir("/proc/self/task").unwrap().flatten().filter_map(|t| {
            let comm = std::fs::read_to_string(t.path().join("comm")).ok()?;
            if comm.trim() != name {
                return None;
            }
            let stat = std::fs::read_to_string(t.path().join("stat")).ok()?;
            let after_comm = &stat[stat.rfind(')')? + 2..];
            // Fields from the third (state) on: the policy is field 41, the 39th here.
            Some(after_comm.split_whitespace().nth(38)? == "1")
        }).collect()
    }

    /// `start` returns once the probe's setup is done and it runs at its priority (its setup —
    /// megabytes faulted in under mlockall, the work's calibration — runs before, at normal
    /// scheduling, where it cannot hold a real-time loop off its CPU).
    #[test]
    fn a_probe_is_at_its_priority_when_start_returns_and_set_up_before() {
        let probe = StallProbe::start(1_000_000, Some(1), Some(online_cpus()[0])).unwrap();
        let policies = fifo_threads_named("stall-probe");
        let record = probe.finish().unwrap();
        if record.priority.is_none() {
            println!("SCHED_FIFO not permitted here ({:?}): only the setup order is checked", record.warnings);
            assert!(policies.iter().all(|fifo| !fifo));
        } else {
            // Other tests' probes (normal scheduling) may run beside it.
            assert_eq!(policies.iter().filter(|fifo| **fifo).count(), 1, "the probe runs at SCHED_FIFO by the time start returns");
        }
    }

    #[test]
    fn the_probe_runs_and_stops() {
        let probes = start_on_every_cpu(1_000_000, None).unwrap();
        std::thread::sleep(std::time::Duration::from_millis(30));
        for (cpu, p) in probes.into_iter().enumerate() {
            let r = p.finish().unwrap();
            assert!(r.wakeup.len() >= 10, "{} wake-ups in 30 ms", r.wakeup.len());
            assert_eq!(r.cpu, Some(cpu), "{:?}", r.warnings);
        }
    }
}
