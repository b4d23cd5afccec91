//! A node's modelled latency on a virtual clock: fixed, or drawn (seeded) from a latency
//! histogram recorded on a real run, so a modelled bus can replay what a real host did.

use hdrhistogram::Histogram;

pub use crate::protocol::split_mix::SplitMix64;

#[derive(Debug, Clone, PartialEq)]
pub enum LatencyModel {
    Fixed { ns: u64 },
    /// Drawn from a recorded distribution: `cumulative[i]` samples are at most `values[i]` ns.
    Recorded { values: Vec<u64>, cumulative: Vec<u64>, rng: SplitMix64 },
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LatencyModelError {
    #[error("the recorded histogram has no samples")]
    Empty,
    #[error("interval log, entry {entry}: {reason}")]
    Log { entry: usize, reason: String },
    #[error("interval log: no interval tagged {tag:?} (tags found: {found})")]
    NoTag { tag: String, found: String },
}

/// All intervals tagged `tag` of an HdrHistogram interval log (the `latency.hlog` a run's report
/// writes: tags wakeup, period, compute, bus_rtt, cycle; values in ns), added into one histogram.
pub fn histogram_from_hlog(log: &[u8], tag: &str) -> Result<Histogram<u64>, LatencyModelError> {
    use base64::Engine;
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
    use hdrhistogram::serialization::Deserializer;
    let mut total: Option<Histogram<u64>> = None;
    let mut found = std::collections::BTreeSet::new();
    let mut deserializer = Deserializer::new();
    for (entry, e) in IntervalLogIterator::new(log).enumerate() {
        let bad = |reason: String| LatencyModelError::Log { entry, reason };
        let LogEntry::Interval(interval) = e.map_err(|e| bad(format!("{e:?}")))? else { continue };
        let name = interval.tag().map(|t| t.as_str()).unwrap_or("");
        found.insert(name.to_string());
        if name != tag {
            continue;
        }
        let bytes = base64::engine::general_purpose::STANDARD.decode(interval.encoded_histogram()).map_err(|e| bad(format!("base64: {e}")))?;
        let h: Histogram<u64> = deserializer.deserialize(&mut &bytes[..]).map_err(|e| bad(format!("histogram: {e:?}")))?;
        match total.as_mut() {
            Some(t) => t.add(&h).map_err(|e| bad(format!("histogram bounds: {e:?}")))?,
            None => total = Some(h),
        }
    }
    total.ok_or_else(|| LatencyModelError::NoTag { tag: tag.to_string(), found: found.into_iter().collect::<Vec<_>>().join(", ") })
}

impl LatencyModel {
    pub fn fixed_s(s: f64) -> LatencyModel {
        LatencyModel::Fixed { ns: (s.max(0.0) * 1e9).round() as u64 }
    }

    /// Draws from `h` (values in ns), each draw a recorded value picked with its frequency.
    pub fn recorded(h: &Histogram<u64>, seed: u64) -> Result<LatencyModel, LatencyModelError> {
        let (mut values, mut cumulative, mut total) = (Vec::new(), Vec::new(), 0u64);
        for v in h.iter_recorded() {
            total += v.count_at_value();
            values.push(h.highest_equivalent(v.value_iterated_to()));
            cumulative.push(total);
        }
        if total == 0 {
            return Err(LatencyModelError::Empty);
        }
        Ok(LatencyModel::Recorded { values, cumulative, rng: SplitMix64(seed) })
    }

    /// The next latency (ns). Allocates nothing.
    pub fn draw(&mut self) -> u64 {
        match self {
            LatencyModel::Fixed { ns } => *ns,
            LatencyModel::Recorded { values, cumulative, rng } => {
                let total = *cumulative.last().unwrap_or(&1);
                let pick = rng.next_u64() % total;
                let i = cumulative.partition_point(|&c| c <= pick);
                values.get(i).copied().unwrap_or(0)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fixed_latency_is_always_the_same() {
        let mut m = LatencyModel::fixed_s(50e-6);
        assert_eq!((m.draw(), m.draw()), (50_000, 50_000));
    }

    #[test]
    fn recorded_draws_follow_the_histogram_and_repeat_with_the_seed() {
        let mut h = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).unwrap();
        h.record_n(10_000, 900).unwrap();
        h.record_n(2_000_000, 100).unwrap();
        let mut a = LatencyModel::recorded(&h, 7).unwrap();
        let draws: Vec<u64> = (0..10_000).map(|_| a.draw()).collect();
        let long = draws.iter().filter(|&&d| d > 1_000_000).count();
        // 10 % of the recorded samples are 2 ms: the draws agree within sampling noise (σ = 30).
        assert!((850..=1150).contains(&long), "{long} of 10000 draws were long");
        assert!(draws.iter().all(|&d| h.equivalent(d, 10_000) || h.equivalent(d, 2_000_000)));
        let mut b = LatencyModel::recorded(&h, 7).unwrap();
        assert_eq!(draws, (0..10_000).map(|_| b.draw()).collect::<Vec<_>>());
        let mean = draws.iter().sum::<u64>() as f64 / draws.len() as f64;
        assert!((mean - (0.9 * 10_000.0 + 0.1 * 2_000_000.0)).abs() < 0.15 * 209_000.0, "mean draw {mean} ns");
    }

    #[test]
    fn an_empty_histogram_is_an_error() {
        let h = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).unwrap();
        assert_eq!(LatencyModel::recorded(&h, 1), Err(LatencyModelError::Empty));
    }
}
