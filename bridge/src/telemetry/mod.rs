//! Per-cycle telemetry over iceoryx2 (zero-copy shared memory): the controller's sample of every
//! cycle and the emulator's ground truth of every SYNC, plus the record file the monitor writes.
//!
//! Publishing never blocks or allocates: the samples are fixed-size `#[repr(C)]` values loaned
//! from shared memory, every subscriber has a bounded buffer with safe overflow (a slow or dead
//! subscriber loses its oldest samples; the publisher never waits), and a subscriber counts what
//! it lost from the gaps in the cycle index.


pub mod wire;

use std::io::{Read, Write};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::*;

/// Samples a subscriber buffers before the oldest are overwritten (4 s at 1 kHz).
pub const SUBSCRIBER_BUFFER: usize = 4096;

/// Flags of a controller sample.
pub mod flag {
    /// The cycle ended after the next cycle's start.
    pub const OVERRUN: u32 = 1;
    /// At least one drive's feedback was missing (held).
    pub const FEEDBACK_MISSING: u32 = 2;
    /// The last sample of a run.
    pub const FINAL: u32 = 4;
    /// The run ended early in the safe state.
    pub const SAFE_STOP: u32 = 8;
    /// The run is lockstep (simulated time).
    pub const LOCKSTEP: u32 = 16;
    /// No cycle ran in this period: a stall took it whole (also OVERRUN). The sample only keeps
    /// the sequence of cycles whole; it carries no latencies or state.
    pub const MISSED_PERIOD: u32 = 32;
}

/// One control cycle, as the controller saw it.
///
/// Its bytes are the record file's and the wire's layout: `Pod` refuses padding at compile time,
/// so every byte sent is a field's.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("HexapodControllerSample")]
pub struct ControllerSample {
    pub cycle: u64,
    pub t_s: f64,
    pub q: [f64; 6],
    pub qd: [f64; 6],
    pub q_desired: [f64; 6],
    pub joint_error: [f64; 6],
    pub sync_error: [f64; 6],
    pub sliding: [f64; 6],
    pub forces: [f64; 6],
    pub pose_error: [f64; 6],
    pub wakeup_ns: u64,
    pub period_ns: u64,
    pub compute_ns: u64,
    /// SYNC sent → sixth TPDO1 in; 0 when feedback was incomplete.
    pub bus_rtt_ns: u64,
    pub cycle_ns: u64,
    /// Nominal period (ns): overruns are judged against it.
    pub nominal_period_ns: u64,
    pub missed_feedback_total: u64,
    pub overruns_total: u64,
    /// Error frames received so far (SocketCAN).
    pub bus_errors_total: u64,
    /// Bit i: leg i's feedback missing this cycle.
    pub missing_legs: u32,
    pub flags: u32,
    /// Why the run ended early (controller's `StopCause` number; 0: it did not), final sample only.
    pub stop_cause: u32,
    pub _reserved: u32,
    /// When it was published on this host (CLOCK_REALTIME, ns since the epoch): a remote monitor
    /// measures the end-to-end latency from it (hosts with synchronised clocks).
    pub published_unix_ns: u64,
}

impl Default for ControllerSample {
    fn default() -> ControllerSample {
        Zeroable::zeroed()
    }
}

/// The emulated plant's ground truth at one SYNC (`Pod`: no padding, as `ControllerSample`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("HexapodPlantSample")]
pub struct PlantSample {
    /// SYNCs received so far (the controller's cycle index + 1 in a clean run).
    pub sync: u64,
    pub t_s: f64,
    pub pose: [f64; 6],
    pub rates: [f64; 6],
    pub applied_forces: [f64; 6],
    /// With actuators behind the drives: the mean force each delivered into its screw over the
    /// period before `t_s` (N); without, the applied forces.
    pub delivered_forces: [f64; 6],
    /// With actuators: each motor side's position along its leg, as a stroke (m; it differs from
    /// the leg's by the screw's compression); without, NaN (the motor is the leg).
    pub motor_strokes: [f64; 6],
    /// CiA 402 statusword of each drive.
    pub statuswords: [u16; 6],
    /// Bit i: leg i's brake engaged.
    pub brakes: u32,
    pub faults_total: u32,
    /// Zero: the 4 bytes that were padding (and went over the wire uninitialised) before.
    pub _reserved: u32,
}

impl Default for PlantSample {
    fn default() -> PlantSample {
        Zeroable::zeroed()
    }
}

/// The two service names of a rig: `<prefix>/controller` and `<prefix>/plant`.
pub fn service_names(prefix: &str) -> (String, String) {
    (format!("{prefix}/controller"), format!("{prefix}/plant"))
}

/// The end-of-run report's service: `<prefix>/report`.
pub fn report_service_name(prefix: &str) -> String {
    format!("{prefix}/report")
}

/// What a publisher writes into a sample as it publishes it.
pub trait PublishStamp {
    fn stamp_published(&mut self, _unix_ns: u64) {}
}
impl PublishStamp for ControllerSample {
    fn stamp_published(&mut self, unix_ns: u64) {
        self.published_unix_ns = unix_ns;
    }
}
impl PublishStamp for PlantSample {}
impl PublishStamp for ReportBlob {}

pub fn unix_now_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// Longest end-of-run report (the wire batch: header and JSON) carried over shared memory.
pub const REPORT_CAPACITY: usize = 256 * 1024;

/// The controller's end-of-run report as one fixed-size shared-memory sample: `len` bytes of a
/// wire report batch (`wire::encode_report`).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("HexapodReportBlob")]
pub struct ReportBlob {
    pub len: u64,
    pub bytes: [u8; REPORT_CAPACITY],
}

impl ReportBlob {
    /// None when the report does not fit.
    pub fn new(batch: &[u8]) -> Option<Box<ReportBlob>> {
        if batch.len() > REPORT_CAPACITY {
            return None;
        }
        let mut b = Box::new(ReportBlob { len: batch.len() as u64, bytes: [0; REPORT_CAPACITY] });
        b.bytes[..batch.len()].copy_from_slice(batch);
        Some(b)
    }
    pub fn batch(&self) -> &[u8] {
        &self.bytes[..(self.len as usize).min(REPORT_CAPACITY)]
    }
}

/// Samples each subscriber of a service buffers: 4 s of cycles, or a few reports.
pub trait Buffered {
    const BUFFER: usize = SUBSCRIBER_BUFFER;
}
impl Buffered for ControllerSample {}
impl Buffered for PlantSample {}
impl Buffered for ReportBlob {
    const BUFFER: usize = 2;
}

/// The default prefix: `hexapod/<rig name>`.
pub fn default_prefix(rig_name: &str) -> String {
    format!("hexapod/{rig_name}")
}

fn quiet_logs() {
    // iceoryx2 warns about a missing config file; the defaults are what we want.
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
}

/// A node whose creation also removes what dead nodes left in shared memory (a process killed
/// with SIGKILL cannot clean up after itself).
/// What failed in the telemetry path, with iceoryx2's own error as the source.
#[derive(Debug, thiserror::Error)]
pub enum TelemetryError {
    #[error("iceoryx2 node: {0}")]
    Node(#[source] iceoryx2::node::NodeCreationFailure),
    #[error("telemetry service {name:?}: not a service name: {source}")]
    ServiceName { name: String, source: iceoryx2::service::service_name::ServiceNameError },
    #[error("telemetry service {name:?}: {source}")]
    Service { name: String, source: iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError },
    #[error("telemetry publisher {name:?}: {source}")]
    Publisher { name: String, source: iceoryx2::port::publisher::PublisherCreateError },
    #[error("telemetry subscriber {name:?}: {source}")]
    Subscriber { name: String, source: iceoryx2::port::subscriber::SubscriberCreateError },
    #[error("telemetry receive: {0}")]
    Receive(#[source] iceoryx2::port::ReceiveError),
    #[error("telemetry thread: {0}")]
    Thread(#[source] std::io::Error),
    #[error("the telemetry thread ended before its publisher was made")]
    ThreadDied,
}

/// The iceoryx2 nodes on this host whose process is gone and whose resources are still there
/// (the next node's start removes them: `create_node`).
pub fn dead_nodes() -> usize {
    quiet_logs();
    let mut dead = 0;
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::<ipc::Service>::Dead(_) = state {
            dead += 1;
        }
        CallbackProgression::Continue
    });
    dead
}

fn create_node() -> Result<(Node<ipc::Service>, usize), TelemetryError> {
    quiet_logs();
    let mut cleaned = 0;
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::<ipc::Service>::Dead(view) = state {
            if view.try_remove_stale_resources().is_ok() {
                cleaned += 1;
            }
        }
        CallbackProgression::Continue
    });
    // The process's signals are `signals`' alone (signal-hook): iceoryx2 installs no handler.
    let node = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<ipc::Service>().map_err(TelemetryError::Node)?;
    Ok((node, cleaned))
}

fn service<T: std::fmt::Debug + ZeroCopySend + Buffered + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>, TelemetryError> {
    let service_name: ServiceName = name.try_into().map_err(|source| TelemetryError::ServiceName { name: name.to_string(), source })?;
    node.service_builder(&service_name)
        .publish_subscribe::<T>()
        .subscriber_max_buffer_size(T::BUFFER)
        .history_size(0)
        .enable_safe_overflow(true)
        .max_publishers(2)
        .max_subscribers(8)
        .open_or_create()
        .map_err(|source| TelemetryError::Service { name: name.to_string(), source })
}

/// Publishes one sample type; `publish` never blocks or allocates.
pub struct TelemetryPublisher<T: std::fmt::Debug + ZeroCopySend + Copy + Buffered + PublishStamp + 'static> {
    _node: Node<ipc::Service>,
    publisher: Publisher<ipc::Service, T, ()>,
    pub published: u64,
    /// Samples that could not be loaned or sent (counted, never waited for).
    pub failed: u64,
    /// Dead nodes' resources removed when this publisher's node was created.
    pub cleaned_dead_nodes: usize,
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + Buffered + PublishStamp + 'static> TelemetryPublisher<T> {
    pub fn create(name: &str) -> Result<TelemetryPublisher<T>, TelemetryError> {
        let (node, cleaned) = create_node()?;
        let publisher = service::<T>(&node, name)?
            .publisher_builder()
            .max_loaned_samples(1)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|source| TelemetryError::Publisher { name: name.to_string(), source })?;
        Ok(TelemetryPublisher { _node: node, publisher, published: 0, failed: 0, cleaned_dead_nodes: cleaned })
    }

    pub fn publish(&mut self, value: &T) {
        match self.publisher.loan_uninit() {
            Ok(mut sample) => {
                let slot = sample.payload_mut().as_mut_ptr();
                // SAFETY: `slot` points to the loaned payload: aligned, sized for one T, and ours
                // alone until sent. `value` is a `T: Copy`, so its bytes copied there are a valid
                // T (copied in place: no 256 KiB temporary for a report); the payload is then
                // initialised, which is what `assume_init` requires.
                let sample = unsafe {
                    std::ptr::copy_nonoverlapping(value as *const T, slot, 1);
                    (*slot).stamp_published(unix_now_ns());
                    sample.assume_init()
                };
                match sample.send() {
                    Ok(_) => self.published += 1,
                    Err(_) => self.failed += 1,
                }
            }
            Err(_) => self.failed += 1,
        }
    }
}

/// Hands samples from a real-time thread to a publisher on its own thread.
///
/// iceoryx2's `send` may allocate (it refreshes its connections), so the real-time loop never
/// calls it: it pushes each sample into a preallocated lock-free queue (no lock, no allocation,
/// never waits; a full queue drops the sample and counts it), and the relay thread publishes.
pub struct TelemetryRelay<T: std::fmt::Debug + ZeroCopySend + Copy + Send + Buffered + PublishStamp + 'static> {
    queue: std::sync::Arc<crossbeam_queue::ArrayQueue<T>>,
    done: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<(u64, u64)>>,
    /// Samples dropped because the queue was full.
    pub dropped: u64,
}

/// Samples the relay queue holds (8 s at 1 kHz).
pub const RELAY_QUEUE: usize = 8192;

impl<T: std::fmt::Debug + ZeroCopySend + Copy + Send + Buffered + PublishStamp + 'static> TelemetryRelay<T> {
    /// Starts the relay thread and its publisher; fails if the publisher cannot be made.
    pub fn start(name: &str) -> Result<TelemetryRelay<T>, TelemetryError> {
        let queue = std::sync::Arc::new(crossbeam_queue::ArrayQueue::new(RELAY_QUEUE));
        let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (q, d, name) = (queue.clone(), done.clone(), name.to_string());
        let thread = std::thread::Builder::new()
            .name("telemetry".into())
            .spawn(move || {
                // Not at the loop's priority, nor on its CPU (this thread inherited both).
                for w in crate::timing::leave_realtime() {
                    eprintln!("telemetry relay: warning: {w}");
                }
                // iceoryx2 ports are single-threaded: the publisher lives on this thread.
                let mut publisher = match TelemetryPublisher::<T>::create(&name) {
                    Ok(p) => {
                        let _ = ready_tx.send(Ok(()));
                        p
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return (0, 0);
                    }
                };
                loop {
                    let finished = d.load(std::sync::atomic::Ordering::Acquire);
                    while let Some(s) = q.pop() {
                        publisher.publish(&s);
                    }
                    if finished {
                        return (publisher.published, publisher.failed);
                    }
                    std::thread::sleep(std::time::Duration::from_millis(1));
                }
            })
            .map_err(TelemetryError::Thread)?;
        ready_rx.recv().map_err(|_| TelemetryError::ThreadDied)??;
        Ok(TelemetryRelay { queue, done, thread: Some(thread), dropped: 0 })
    }

    /// From the real-time thread: never blocks, never allocates.
    pub fn push(&mut self, s: &T) {
        if self.queue.push(*s).is_err() {
            self.dropped += 1;
        }
    }

    /// Publishes what is queued and stops the thread: (published, failed).
    pub fn finish(mut self) -> (u64, u64) {
        self.done.store(true, std::sync::atomic::Ordering::Release);
        self.thread.take().and_then(|t| t.join().ok()).unwrap_or((0, 0))
    }
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + Send + Buffered + PublishStamp + 'static> Drop for TelemetryRelay<T> {
    fn drop(&mut self) {
        self.done.store(true, std::sync::atomic::Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Receives one sample type.
pub struct TelemetrySubscriber<T: std::fmt::Debug + ZeroCopySend + Copy + Buffered + PublishStamp + 'static> {
    pub node: Node<ipc::Service>,
    subscriber: Subscriber<ipc::Service, T, ()>,
    pub cleaned_dead_nodes: usize,
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + Buffered + PublishStamp + 'static> TelemetrySubscriber<T> {
    pub fn create(name: &str) -> Result<TelemetrySubscriber<T>, TelemetryError> {
        let (node, cleaned) = create_node()?;
        let subscriber = service::<T>(&node, name)?
            .subscriber_builder()
            .buffer_size(T::BUFFER)
            .create()
            .map_err(|source| TelemetryError::Subscriber { name: name.to_string(), source })?;
        Ok(TelemetrySubscriber { node, subscriber, cleaned_dead_nodes: cleaned })
    }

    pub fn receive(&self) -> Result<Option<T>, TelemetryError> {
        match self.subscriber.receive() {
            Ok(Some(s)) => Ok(Some(*s)),
            Ok(None) => Ok(None),
            Err(e) => Err(TelemetryError::Receive(e)),
        }
    }

    /// Hands the next sample to `f` in place (no copy of a large sample onto the stack).
    pub fn receive_with<R>(&self, f: impl FnOnce(&T) -> R) -> Result<Option<R>, TelemetryError> {
        match self.subscriber.receive() {
            Ok(Some(s)) => Ok(Some(f(&s))),
            Ok(None) => Ok(None),
            Err(e) => Err(TelemetryError::Receive(e)),
        }
    }
}

/// Counts samples lost between consecutive indices (a jump of n+1 loses n; a repeat or a step
/// back — a restarted publisher — starts counting afresh).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GapCounter {
    last: Option<u64>,
    pub received: u64,
    pub lost: u64,
    pub gaps: u64,
    pub restarts: u64,
}

impl GapCounter {
    pub fn see(&mut self, index: u64) {
        self.received += 1;
        if let Some(last) = self.last {
            if index > last + 1 {
                self.lost += index - last - 1;
                self.gaps += 1;
            } else if index <= last {
                self.restarts += 1;
            }
        }
        self.last = Some(index);
    }
}

/// The record file: a header line, then the raw `ControllerSample`s (native endianness, fixed
/// size). `hil-bridge csv FILE` exports it.
pub const RECORD_MAGIC: &[u8; 16] = b"HEXAPOD-TLM-V1\n\0";

pub fn write_record_header(w: &mut impl Write) -> std::io::Result<()> {
    w.write_all(RECORD_MAGIC)?;
    w.write_all(&(std::mem::size_of::<ControllerSample>() as u64).to_le_bytes())
}

pub fn write_record(w: &mut impl Write, s: &ControllerSample) -> std::io::Result<()> {
    w.write_all(bytemuck::bytes_of(s))
}

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("record header: {0}")]
    Header(#[source] std::io::Error),
    #[error("not a telemetry record file (bad magic)")]
    BadMagic,
    #[error("record samples are {found} bytes, this build's are {expected}")]
    SampleSize { found: u64, expected: usize },
    #[error("record: {0}")]
    Read(#[source] std::io::Error),
}

pub fn read_records(r: &mut impl Read) -> Result<Vec<ControllerSample>, RecordError> {
    let mut magic = [0u8; 16];
    r.read_exact(&mut magic).map_err(RecordError::Header)?;
    if &magic != RECORD_MAGIC {
        return Err(RecordError::BadMagic);
    }
    let mut size = [0u8; 8];
    r.read_exact(&mut size).map_err(RecordError::Header)?;
    let found = u64::from_le_bytes(size);
    let size = found as usize;
    if size != std::mem::size_of::<ControllerSample>() {
        return Err(RecordError::SampleSize { found, expected: std::mem::size_of::<ControllerSample>() });
    }
    let mut out = Vec::new();
    let mut buf = vec![0u8; size];
    loop {
        match r.read_exact(&mut buf) {
            Ok(()) => out.push(bytemuck::pod_read_unaligned(&buf)),
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(out),
            Err(e) => return Err(RecordError::Read(e)),
        }
    }
}

/// The per-cycle signals as CSV columns, one set for every CSV of them (the controller's
/// `--trace`, `hil-bridge csv` of a monitor's record): `cycle,t_s`, then six columns per group
/// (`q1`..`q6`, …) in this order.
pub const SIGNAL_GROUPS: [&str; 8] = ["q", "qd", "q_desired", "joint_error", "sync_error", "sliding", "force", "pose_error"];

/// The signal columns' header (no newline).
pub fn signal_header() -> String {
    let mut h = String::from("cycle,t_s");
    for g in SIGNAL_GROUPS {
        for i in 1..=6 {
            h.push_str(&format!(",{g}{i}"));
        }
    }
    h
}

/// One row's signal columns (no newline): the groups in `SIGNAL_GROUPS` order.
pub fn write_signal_row(w: &mut impl Write, cycle: u64, t_s: f64, groups: [[f64; 6]; 8]) -> std::io::Result<()> {
    write!(w, "{cycle},{t_s}")?;
    for g in groups {
        for v in g {
            write!(w, ",{v:e}")?;
        }
    }
    Ok(())
}

/// CSV of samples: one row per cycle, the signal columns then the cycle's latencies and flags.
pub fn write_csv(w: &mut impl Write, samples: &[ControllerSample]) -> std::io::Result<()> {
    writeln!(w, "{},wakeup_ns,period_ns,compute_ns,bus_rtt_ns,cycle_ns,missing_legs,flags", signal_header())?;
    for s in samples {
        write_signal_row(w, s.cycle, s.t_s, [s.q, s.qd, s.q_desired, s.joint_error, s.sync_error, s.sliding, s.forces, s.pose_error])?;
        writeln!(w, ",{},{},{},{},{},{},{}", s.wakeup_ns, s.period_ns, s.compute_ns, s.bus_rtt_ns, s.cycle_ns, s.missing_legs, s.flags)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The thread's scheduling policy (field 41 of /proc/…/stat) and its CPU list.
    fn thread_scheduling(tid: &str) -> (u32, String) {
        let stat = std::fs::read_to_string(format!("/proc/self/task/{tid}/stat")).unwrap();
        // Fields after the command name (which is in parentheses): state is field 3.
        let after = &stat[stat.rfind(')').unwrap() + 2..];
        let policy = after.split_whitespace().nth(41 - 3).unwrap().parse().unwrap();
        let status = std::fs::read_to_string(format!("/proc/self/task/{tid}/status")).unwrap();
        let cpus = status.lines().find_map(|l| l.strip_prefix("Cpus_allowed_list:")).unwrap().trim().to_string();
        (policy, cpus)
    }

    /// Started from a SCHED_FIFO thread pinned to one CPU (the loop's), the relay thread runs at
    /// normal scheduling on every online CPU.
    #[test]
    fn the_relay_thread_leaves_the_loops_priority_and_cpu() {
        let online = crate::timing::online_cpus();
        let name = format!("hexapod/relay-test-{}/controller", std::process::id());
        let handle = std::thread::spawn(move || {
            // As `timing::setup` leaves the loop's thread (without its mlockall of the process).
            let param = libc::sched_param { sched_priority: 10 };
            // SAFETY: plain syscalls on this thread; a zeroed cpu_set_t is valid.
            let fifo = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0;
            if !fifo {
                eprintln!("SCHED_FIFO refused here ({}): the relay's policy is tested from normal scheduling, its CPUs as pinned", std::io::Error::last_os_error());
            }
            unsafe {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(online[0], &mut set);
                assert_eq!(libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set), 0);
            }
            let relay = TelemetryRelay::<ControllerSample>::start(&name).unwrap();
            let relay_tid = std::fs::read_dir("/proc/self/task").unwrap().flatten().map(|e| e.file_name().into_string().unwrap()).find(|tid| std::fs::read_to_string(format!("/proc/self/task/{tid}/comm")).is_ok_and(|c| c.trim() == "telemetry")).expect("the relay thread");
            let seen = thread_scheduling(&relay_tid);
            relay.finish();
            (seen, fifo)
        });
        let ((policy, cpus), was_fifo) = handle.join().unwrap();
        assert_eq!(policy, libc::SCHED_OTHER as u32, "the relay's policy (the loop's thread was FIFO: {was_fifo})");
        let listed = crate::timing::parse_cpu_list(&cpus).unwrap();
        assert_eq!(listed, crate::timing::online_cpus(), "the relay's CPUs: {cpus}");
    }

    #[test]
    fn gaps_are_counted_from_the_cycle_index() {
        let mut g = GapCounter::default();
        for i in [0, 1, 2, 5, 6, 10, 0, 1] {
            g.see(i);
        }
        assert_eq!((g.received, g.lost, g.gaps, g.restarts), (8, 5, 2, 1));
    }

    #[test]
    fn samples_cross_shared_memory_and_a_slow_subscriber_loses_only_the_oldest() {
        let name = format!("hexapod/test-{}/controller", std::process::id());
        let sub = TelemetrySubscriber::<ControllerSample>::create(&name).unwrap();
        let mut publ = TelemetryPublisher::<ControllerSample>::create(&name).unwrap();
        // More than the buffer holds, without the subscriber reading: the publisher must not block.
        let n = SUBSCRIBER_BUFFER as u64 + 500;
        for cycle in 0..n {
            publ.publish(&ControllerSample { cycle, ..ControllerSample::default() });
        }
        assert_eq!((publ.published, publ.failed), (n, 0));
        let mut gaps = GapCounter::default();
        let mut first = None;
        while let Some(s) = sub.receive().unwrap() {
            first.get_or_insert(s.cycle);
            gaps.see(s.cycle);
        }
        assert_eq!(gaps.received, SUBSCRIBER_BUFFER as u64, "a full buffer");
        assert_eq!(first, Some(500), "the oldest were dropped");
        assert_eq!(gaps.lost, 0);
    }

    #[test]
    fn records_round_trip_and_export_csv() {
        let mut buf = Vec::new();
        write_record_header(&mut buf).unwrap();
        let mut s = ControllerSample { cycle: 7, t_s: 0.007, ..ControllerSample::default() };
        s.joint_error[2] = 1.5e-3;
        write_record(&mut buf, &s).unwrap();
        s.cycle = 8;
        write_record(&mut buf, &s).unwrap();
        let back = read_records(&mut buf.as_slice()).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[1].cycle, 8);
        assert_eq!(back[0].joint_error[2], 1.5e-3);
        let mut csv = Vec::new();
        write_csv(&mut csv, &back).unwrap();
        let text = String::from_utf8(csv).unwrap();
        assert_eq!(text.lines().count(), 3);
        assert!(text.lines().nth(1).unwrap().starts_with("7,0.007,"));
        assert!(read_records(&mut &b"garbage-garbage-garbage-"[..]).is_err());
    }
}
