//! Fault injection on the bus: a transport wrapper that drops, delays, duplicates, reorders or
//! corrupts the frames a process sends, at given rates, seeded and reproducible.
//!
//! Spec (`--faults`): comma-separated `drop=P`, `delay=P:MICROS`, `duplicate=P`, `reorder=P`,
//! `corrupt=P`, `seed=N`, `burst=FIRST+COUNT` (drop COUNT frames from the FIRST-th sent on) and
//! `only=FUNCTION` (`sync`, `rpdo`, `tpdo`, `heartbeat`, `emcy`, `sdo`, `nmt`: inject into those
//! frames only). P are probabilities in [0, 1]. Nothing allocates after construction.

use std::time::Duration;

use crate::protocol::split_mix::SplitMix64;
use crate::frame::Frame;
use super::{FaultCounters, IdFilter, Received, Transport, TransportError};

/// Longest injected delay (µs).
pub const MAX_DELAY_US: u64 = 10_000_000;

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FaultSpec {
    pub drop: f64,
    pub delay: f64,
    pub delay_by: Duration,
    pub duplicate: f64,
    pub reorder: f64,
    pub corrupt: f64,
    pub seed: u64,
    pub burst: Option<(u64, u64)>,
    /// The frames (COB-ID function) the faults apply to; None: all frames.
    pub only: Option<crate::cob::Function>,
}

/// A `--faults` spec that does not parse; the message names the key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("--faults: {0}")]
pub struct FaultSpecError(pub String);

impl FaultSpecError {
    fn new(reason: String) -> FaultSpecError {
        FaultSpecError(reason)
    }
}

impl FaultSpec {
    pub fn parse(text: &str) -> Result<FaultSpec, FaultSpecError> {
        let mut s = FaultSpec { seed: 1, ..FaultSpec::default() };
        for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (key, value) = part.split_once('=').ok_or_else(|| FaultSpecError::new(format!("{part:?} is not key=value")))?;
            let prob = |v: &str| -> Result<f64, FaultSpecError> {
                let p: f64 = v.parse().map_err(|_| FaultSpecError::new(format!("{key}: {v:?} is not a number")))?;
                if (0.0..=1.0).contains(&p) {
                    Ok(p)
                } else {
                    Err(FaultSpecError::new(format!("{key}: {p} is not a probability in [0, 1]")))
                }
            };
            match key {
                "drop" => s.drop = prob(value)?,
                "duplicate" => s.duplicate = prob(value)?,
                "reorder" => s.reorder = prob(value)?,
                "corrupt" => s.corrupt = prob(value)?,
                "delay" => {
                    let (p, us) = value.split_once(':').ok_or_else(|| FaultSpecError::new(format!("delay={value}: expected P:MICROSECONDS")))?;
                    s.delay = prob(p)?;
                    let us: u64 = us.parse().map_err(|_| FaultSpecError::new(format!("delay: {us:?} is not a number of µs")))?;
                    if us > MAX_DELAY_US {
                        return Err(FaultSpecError::new(format!("delay: at most {MAX_DELAY_US} µs (10 s), got {us}")));
                    }
                    s.delay_by = Duration::from_micros(us);
                }
                "seed" => s.seed = value.parse().map_err(|_| FaultSpecError::new(format!("seed: {value:?} is not an integer")))?,
                "burst" => {
                    let (a, b) = value.split_once('+').ok_or_else(|| FaultSpecError::new(format!("burst={value}: expected FIRST+COUNT")))?;
                    let a = a.parse().map_err(|_| FaultSpecError::new(format!("burst: {a:?} is not a frame index")))?;
                    let b = b.parse().map_err(|_| FaultSpecError::new(format!("burst: {b:?} is not a count")))?;
                    s.burst = Some((a, b));
                }
                "only" => {
                    let names: Vec<&str> = crate::cob::Function::FAULT_NAMES.iter().map(|(n, _)| *n).collect();
                    let function = crate::cob::Function::FAULT_NAMES.iter().find(|(n, _)| *n == value).map(|(_, f)| *f);
                    s.only = Some(function.ok_or_else(|| FaultSpecError::new(format!("only: {value:?} is not one of {}", names.join(", "))))?);
                }
                _ => return Err(FaultSpecError::new(format!("unknown key {key:?} (drop, delay, duplicate, reorder, corrupt, seed, burst, only)"))),
            }
        }
        Ok(s)
    }
}


const MAX_DELAYED: usize = 64;

/// Injects faults into the frames sent through `inner` (any transport: a boxed real bus, or a
/// modelled one by reference).
pub struct FaultyTransport<T: Transport = Box<dyn Transport + Send>> {
    inner: T,
    spec: FaultSpec,
    rng: SplitMix64,
    /// Frames held back, with when they are due (ns, the inner bus's clock).
    delayed: [(Option<u64>, Frame); MAX_DELAYED],
    held: Option<Frame>,
    pub counters: FaultCounters,
    /// Frames of each COB-ID function dropped (index: id >> 7).
    pub dropped_by_function: [u64; 16],
}

impl<T: Transport> FaultyTransport<T> {
    pub fn new(inner: T, spec: FaultSpec) -> FaultyTransport<T> {
        let placeholder = Frame::standard(0, &[]);
        FaultyTransport {
            inner,
            rng: SplitMix64(spec.seed),
            spec,
            delayed: [(None, placeholder); MAX_DELAYED],
            held: None,
            counters: FaultCounters::default(),
            dropped_by_function: [0; 16],
        }
    }

    /// The transport behind the fault injection.
    pub fn inner(&self) -> &T {
        &self.inner
    }

    fn flush_delayed(&mut self) -> Result<(), TransportError> {
        let now = self.inner.now_ns();
        for i in 0..MAX_DELAYED {
            if let (Some(due), f) = self.delayed[i] {
                if due <= now {
                    self.delayed[i].0 = None;
                    self.inner.send(&f)?;
                }
            }
        }
        Ok(())
    }
}

impl<T: Transport> Transport for FaultyTransport<T> {
    fn name(&self) -> String {
        format!("{} (fault injection)", self.inner.name())
    }

    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        self.flush_delayed()?;
        let index = self.counters.sent;
        self.counters.sent += 1;
        let targeted = self.spec.only.is_none_or(|f| !frame.extended && crate::cob::Function::of(frame.id) == Some(f));
        let in_burst = self.spec.burst.is_some_and(|(a, n)| index >= a && index - a < n);
        if targeted && (in_burst || self.rng.chance(self.spec.drop)) {
            self.counters.dropped += 1;
            self.dropped_by_function[((frame.id >> 7) & 0xF) as usize] += 1;
            return Ok(());
        }
        let mut f = *frame;
        if targeted && self.rng.chance(self.spec.corrupt) && !f.is_empty() {
            // Flip one bit of the payload, or cut the frame short: both must be caught.
            self.counters.corrupted += 1;
            let r = self.rng.next_u64();
            if r & 1 == 0 {
                let data = f.data();
                let bit = (r >> 8) as usize % (data.len() * 8);
                let mut bytes = [0u8; 64];
                bytes[..data.len()].copy_from_slice(data);
                bytes[bit / 8] ^= 1 << (bit % 8);
                if let Ok(g) = Frame::build(f.id, f.extended, f.fd, &bytes[..data.len()]) {
                    f = g;
                }
            } else if let Ok(g) = Frame::build(f.id, f.extended, false, &f.data()[..f.len() - 1]) {
                f = g;
            }
        }
        if targeted && self.rng.chance(self.spec.delay) {
            if let Some(slot) = self.delayed.iter_mut().find(|d| d.0.is_none()) {
                *slot = (Some(super::deadline_after(&self.inner, self.spec.delay_by)), f);
                self.counters.delayed += 1;
                return Ok(());
            }
        }
        if targeted && self.held.is_none() && self.rng.chance(self.spec.reorder) {
            // Held back and sent after the next frame.
            self.held = Some(f);
            self.counters.reordered += 1;
            return Ok(());
        }
        self.inner.send(&f)?;
        if let Some(h) = self.held.take() {
            self.inner.send(&h)?;
        }
        if targeted && self.rng.chance(self.spec.duplicate) {
            self.counters.duplicated += 1;
            self.inner.send(&f)?;
        }
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError> {
        self.flush_delayed()?;
        // Wake for a due delayed frame, not only for traffic.
        let next_due = self.delayed.iter().filter_map(|d| d.0).min();
        let wait = next_due.map_or(timeout, |due| super::time_left(&self.inner, due).min(timeout));
        let r = self.inner.recv(wait)?;
        self.flush_delayed()?;
        if r.is_none() && wait < timeout {
            return self.inner.recv(timeout - wait);
        }
        Ok(r)
    }

    fn set_filters(&mut self, filters: &[IdFilter]) -> Result<(), TransportError> {
        self.inner.set_filters(filters)
    }

    fn fault_counters(&self) -> Option<FaultCounters> {
        Some(self.counters)
    }

    fn queue_full_waits(&self) -> u64 {
        self.inner.queue_full_waits()
    }

    fn now_ns(&self) -> u64 {
        self.inner.now_ns()
    }

    fn sleep_until_ns(&mut self, t_ns: u64) {
        self.inner.sleep_until_ns(t_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::memory_bus;

    fn run(spec: &str, n: usize) -> (FaultCounters, Vec<Frame>) {
        let mut ends = memory_bus(2);
        let rx = ends.pop().unwrap();
        let tx = ends.pop().unwrap();
        let mut faulty = FaultyTransport::new(Box::new(tx), FaultSpec::parse(spec).unwrap());
        for k in 0..n {
            faulty.send(&Frame::new(0x181, &(k as u32).to_le_bytes()).unwrap()).unwrap();
        }
        std::thread::sleep(Duration::from_millis(5));
        faulty.recv(Duration::from_millis(1)).unwrap();
        let mut rx = rx;
        let mut got = Vec::new();
        while let Some(r) = rx.recv(Duration::from_millis(20)).unwrap() {
            got.push(r.frame);
        }
        (faulty.counters, got)
    }

    #[test]
    fn drops_are_seeded_reproducible_and_counted() {
        let (a, got_a) = run("drop=0.1,seed=7", 5000);
        let (b, got_b) = run("drop=0.1,seed=7", 5000);
        assert_eq!(a, b);
        assert_eq!(got_a, got_b);
        assert_eq!(got_a.len() as u64, 5000 - a.dropped);
        assert!((400..600).contains(&a.dropped), "{a:?}");
        let (c, _) = run("drop=0.1,seed=8", 5000);
        assert_ne!(a.dropped, c.dropped);
    }

    #[test]
    fn a_burst_drops_exactly_its_frames() {
        let (c, got) = run("burst=100+20", 300);
        assert_eq!(c.dropped, 20);
        let seqs: Vec<u32> = got.iter().map(|f| u32::from_le_bytes(f.data()[..4].try_into().unwrap())).collect();
        assert!(!seqs.contains(&100) && !seqs.contains(&119) && seqs.contains(&99) && seqs.contains(&120));
    }

    #[test]
    fn duplicates_reorders_corruptions_and_delays_happen() {
        let (c, got) = run("duplicate=0.05,reorder=0.05,corrupt=0.05,delay=0.05:1000,seed=3", 2000);
        assert!(c.duplicated > 50 && c.reordered > 50 && c.corrupted > 50 && c.delayed > 50, "{c:?}");
        assert_eq!(got.len() as u64, 2000 + c.duplicated, "delayed and reordered frames arrive, duplicates twice");
        let seqs: Vec<u32> = got.iter().filter(|f| f.len() == 4).map(|f| u32::from_le_bytes(f.data()[..4].try_into().unwrap())).collect();
        assert!(seqs.windows(2).any(|w| w[1] < w[0]), "out of order");
        assert!(got.iter().any(|f| f.len() == 3), "some frames were cut short");
    }

    #[test]
    fn a_burst_at_the_end_of_the_counter_does_not_overflow() {
        let s = FaultSpec::parse(&format!("burst={}+{}", u64::MAX - 1, u64::MAX)).unwrap();
        let (a, n) = s.burst.unwrap();
        assert!(!(5 >= a && 5 - a < n));
        let (c, _) = run(&format!("burst=3+{}", u64::MAX), 10);
        assert_eq!(c.dropped, 7);
    }

    proptest::proptest! {
        #[test]
        fn fault_spec_parse_never_panics(text in ".*") {
            let _ = FaultSpec::parse(&text);
        }

        #[test]
        fn fault_spec_parse_of_spec_like_text_never_panics(text in "((drop|delay|burst|only|seed|corrupt)=[0-9.:+a-z]{0,24},?){0,4}") {
            let _ = FaultSpec::parse(&text);
        }
    }

    #[test]
    fn bad_specs_name_the_key() {
        assert!(FaultSpec::parse("drop=2").unwrap_err().to_string().contains("drop"));
        assert!(FaultSpec::parse("lag=0.1").unwrap_err().to_string().contains("unknown key"));
        assert!(FaultSpec::parse("delay=0.1").unwrap_err().to_string().contains("MICROSECONDS"));
        assert_eq!(FaultSpec::parse("only=tpdo").unwrap().only, Some(crate::cob::Function::Tpdo1));
        assert!(FaultSpec::parse("only=pdo").unwrap_err().to_string().contains("nmt, sync, emcy, tpdo, rpdo, sdo, heartbeat"));
    }
}
