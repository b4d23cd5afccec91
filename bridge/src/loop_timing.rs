//! The instants that shaped a real-time run's loop, as the controller and the drives recorded
//! them: the input of `controller sim --replay-timing`, which runs the same scenario offline with
//! exactly those instants (and each jitter source taken out in turn).
//!
//! Two files, one per process, on the same clock (CLOCK_MONOTONIC: one host, or clocks the user
//! aligned):
//! - the controller's (`controller run --timing FILE`), one row per cycle, instants relative to
//!   the cycle's scheduled start t_k = t0 + k·T (t0 and T in the header);
//! - the drives' (`plant-emulator --timing FILE`), one row per SYNC: the instant the drives
//!   latched their feedback and, per leg, when the first command after it acted on the plant.
//!
//! Both are CSV, µs with three decimals (ns) where relative, so that a spreadsheet opens them.

use std::fmt::Write as _;

use crate::LEGS;

/// One cycle as the controller saw it (relative to its scheduled start t_k, ns).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ControllerCycleTiming {
    pub cycle: u64,
    pub sync_sent_ns: i64,
    /// The reading ended: the sixth feedback in, or the deadline.
    pub feedback_in_ns: i64,
    /// The last RPDO1 out.
    pub commands_sent_ns: i64,
    /// How old the law was told its feedback is when its forces act.
    pub told_age_ns: i64,
    /// Legs whose feedback was missing this cycle (bit per leg).
    pub missing_legs: u8,
}

/// A run's cycles as the controller recorded them.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ControllerTimingRecord {
    /// When cycle 0 was scheduled (ns, the controller's clock).
    pub t0_ns: u64,
    pub period_ns: u64,
    pub cycles: Vec<ControllerCycleTiming>,
}

/// One SYNC as the drives handled it (ns, the bus's clock).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DriveSyncTiming {
    /// Where the drives latched their feedback: the SYNC's receive stamp, or later if the plant
    /// had been carried past it.
    pub latch_ns: u64,
    /// When each leg's first command after this SYNC acted on the plant (None: none came before
    /// the next SYNC).
    pub actuation_ns: [Option<u64>; LEGS],
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TimingFileError {
    #[error("line {line}: {what}")]
    Line { line: usize, what: String },
    #[error("the header line `{expected}` is missing")]
    Header { expected: &'static str },
    #[error("no rows")]
    Empty,
}

/// The longest period a timing file may give (1 s: 1 Hz).
const MAX_PERIOD_NS: u64 = 1_000_000_000;

const CONTROLLER_COLUMNS: &str = "cycle,sync_sent_us,feedback_in_us,commands_sent_us,told_age_us,missing_legs";
const DRIVE_COLUMNS: &str = "latch_ns,actuation1_us,actuation2_us,actuation3_us,actuation4_us,actuation5_us,actuation6_us";

fn us(ns: i64) -> String {
    let sign = if ns < 0 { "-" } else { "" };
    let a = ns.unsigned_abs();
    format!("{sign}{}.{:03}", a / 1000, a % 1000)
}

/// A µs figure with at most three decimals, as ns.
fn parse_us(line: usize, column: &str, text: &str) -> Result<i64, TimingFileError> {
    let bad = || TimingFileError::Line { line, what: format!("{column}: {text:?} is not a number of µs with at most three decimals") };
    let (negative, digits) = match text.strip_prefix('-') {
        Some(rest) => (true, rest),
        None => (false, text),
    };
    let (whole, fraction) = digits.split_once('.').unwrap_or((digits, ""));
    if whole.is_empty() || fraction.len() > 3 || !whole.bytes().chain(fraction.bytes()).all(|b| b.is_ascii_digit()) {
        return Err(bad());
    }
    let whole: i64 = whole.parse().map_err(|_| bad())?;
    let fraction: i64 = format!("{fraction:0<3}").parse().map_err(|_| bad())?;
    let ns = whole.checked_mul(1000).and_then(|w| w.checked_add(fraction)).ok_or_else(bad)?;
    Ok(if negative { -ns } else { ns })
}

fn parse_int<T: std::str::FromStr>(line: usize, column: &str, text: &str) -> Result<T, TimingFileError> {
    text.parse().map_err(|_| TimingFileError::Line { line, what: format!("{column}: {text:?} is not a whole number in range") })
}

/// The data rows of a file (1-based line numbers), after the `#` header lines and the column
/// line, which must be `columns`.
fn rows<'a>(text: &'a str, columns: &'static str) -> Result<impl Iterator<Item = (usize, Vec<&'a str>)> + 'a, TimingFileError> {
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l.trim_end())).filter(|(_, l)| !l.starts_with('#') && !l.is_empty());
    match lines.next() {
        Some((_, l)) if l == columns => {}
        _ => return Err(TimingFileError::Header { expected: columns }),
    }
    Ok(lines.map(|(n, l)| (n, l.split(',').collect())))
}

fn expect_fields(line: usize, fields: &[&str], n: usize) -> Result<(), TimingFileError> {
    if fields.len() != n {
        return Err(TimingFileError::Line { line, what: format!("{} fields, expected {n}", fields.len()) });
    }
    Ok(())
}

impl ControllerTimingRecord {
    pub fn to_csv(&self) -> String {
        let mut s = format!("# controller loop timing: t_k = t0_ns + cycle * period_ns on CLOCK_MONOTONIC; instants relative to t_k\n# t0_ns={},period_ns={}\n{CONTROLLER_COLUMNS}\n", self.t0_ns, self.period_ns);
        for c in &self.cycles {
            let _ = writeln!(s, "{},{},{},{},{},{}", c.cycle, us(c.sync_sent_ns), us(c.feedback_in_ns), us(c.commands_sent_ns), us(c.told_age_ns), c.missing_legs);
        }
        s
    }

    pub fn parse(text: &str) -> Result<ControllerTimingRecord, TimingFileError> {
        let header = text.lines().enumerate().find_map(|(i, l)| l.strip_prefix("# t0_ns=").map(|rest| (i + 1, rest))).ok_or(TimingFileError::Header { expected: "# t0_ns=…,period_ns=…" })?;
        let (line, rest) = header;
        let (t0, period) = rest.split_once(",period_ns=").ok_or(TimingFileError::Header { expected: "# t0_ns=…,period_ns=…" })?;
        let mut timing = ControllerTimingRecord { t0_ns: parse_int(line, "t0_ns", t0)?, period_ns: parse_int(line, "period_ns", period.trim())?, cycles: Vec::new() };
        if !(1..=MAX_PERIOD_NS).contains(&timing.period_ns) {
            return Err(TimingFileError::Line { line, what: format!("period_ns: {} is not within 1 ns and 1 s", timing.period_ns) });
        }
        for (line, f) in rows(text, CONTROLLER_COLUMNS)? {
            expect_fields(line, &f, 6)?;
            let c = ControllerCycleTiming {
                cycle: parse_int(line, "cycle", f[0])?,
                sync_sent_ns: parse_us(line, "sync_sent_us", f[1])?,
                feedback_in_ns: parse_us(line, "feedback_in_us", f[2])?,
                commands_sent_ns: parse_us(line, "commands_sent_us", f[3])?,
                told_age_ns: parse_us(line, "told_age_us", f[4])?,
                missing_legs: parse_int(line, "missing_legs", f[5])?,
            };
            if timing.t0_ns.checked_add(c.cycle.saturating_mul(timing.period_ns)).is_none() {
                return Err(TimingFileError::Line { line, what: format!("cycle {}: its t_k is beyond the clock's range", c.cycle) });
            }
            if c.missing_legs >> LEGS != 0 {
                return Err(TimingFileError::Line { line, what: format!("missing_legs: {} names a leg beyond the sixth", c.missing_legs) });
            }
            if let Some(last) = timing.cycles.last() {
                if c.cycle <= last.cycle {
                    return Err(TimingFileError::Line { line, what: format!("cycle {} after cycle {}: cycles must increase", c.cycle, last.cycle) });
                }
            }
            timing.cycles.push(c);
        }
        if timing.cycles.is_empty() {
            return Err(TimingFileError::Empty);
        }
        Ok(timing)
    }

    /// The scheduled start of a cycle (ns, absolute; saturating: `parse` refuses a cycle whose
    /// start is beyond the clock's range).
    pub fn start_ns(&self, cycle: u64) -> u64 {
        self.t0_ns.saturating_add(cycle.saturating_mul(self.period_ns))
    }
}

/// The drives' SYNCs in order.
pub fn drive_timing_csv(syncs: &[DriveSyncTiming]) -> String {
    let mut s = format!("# drives' loop timing: each SYNC's latch on CLOCK_MONOTONIC; each leg's first command after it acted this long after the latch (empty: none)\n{DRIVE_COLUMNS}\n");
    for r in syncs {
        let _ = write!(s, "{}", r.latch_ns);
        for a in r.actuation_ns {
            let _ = write!(s, ",{}", a.map_or(String::new(), |a| us(a as i64 - r.latch_ns as i64)));
        }
        s.push('\n');
    }
    s
}

pub fn parse_drive_timing(text: &str) -> Result<Vec<DriveSyncTiming>, TimingFileError> {
    let mut syncs: Vec<DriveSyncTiming> = Vec::new();
    for (line, f) in rows(text, DRIVE_COLUMNS)? {
        expect_fields(line, &f, 1 + LEGS)?;
        let latch_ns: u64 = parse_int(line, "latch_ns", f[0])?;
        let mut r = DriveSyncTiming { latch_ns, actuation_ns: [None; LEGS] };
        for leg in 0..LEGS {
            if !f[1 + leg].is_empty() {
                let column = format!("actuation{}_us", leg + 1);
                let after = parse_us(line, &column, f[1 + leg])?;
                let at = (latch_ns as i64).checked_add(after).filter(|a| *a >= 0).ok_or_else(|| TimingFileError::Line { line, what: format!("{column}: before the clock's zero") })?;
                r.actuation_ns[leg] = Some(at as u64);
            }
        }
        if syncs.last().is_some_and(|last| latch_ns <= last.latch_ns) {
            return Err(TimingFileError::Line { line, what: "latch_ns: SYNCs must be in order".into() });
        }
        syncs.push(r);
    }
    if syncs.is_empty() {
        return Err(TimingFileError::Empty);
    }
    Ok(syncs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_files_read_back_what_was_written() {
        let c = ControllerTimingRecord {
            t0_ns: 123_456_789_000,
            period_ns: 1_000_000,
            cycles: vec![
                ControllerCycleTiming { cycle: 0, sync_sent_ns: 6_123, feedback_in_ns: 55_001, commands_sent_ns: 77_999, told_age_ns: 78_000, missing_legs: 0 },
                ControllerCycleTiming { cycle: 2, sync_sent_ns: -5, feedback_in_ns: 800_000, commands_sent_ns: 1_200_000, told_age_ns: 0, missing_legs: 0b100001 },
            ],
        };
        assert_eq!(ControllerTimingRecord::parse(&c.to_csv()).unwrap(), c);
        let d = vec![
            DriveSyncTiming { latch_ns: 123_456_795_000, actuation_ns: [Some(123_456_873_000), None, Some(123_456_795_000), Some(1), Some(123_456_873_001), Some(u32::MAX as u64)] },
            DriveSyncTiming { latch_ns: 123_457_795_000, actuation_ns: [None; LEGS] },
        ];
        assert_eq!(parse_drive_timing(&drive_timing_csv(&d)).unwrap(), d);
    }

    #[test]
    fn bad_rows_are_named_by_line_and_column() {
        let good = ControllerTimingRecord { t0_ns: 1, period_ns: 1_000_000, cycles: vec![ControllerCycleTiming::default()] }.to_csv();
        let cases = [
            (good.replace("0.000,0.000,0.000,0.000,0", "0.000,x,0.000,0.000,0"), "line 4: feedback_in_us"),
            (good.replace("0.000,0.000,0.000,0.000,0", "0.0001,0.000,0.000,0.000,0"), "line 4: sync_sent_us"),
            (good.replace("0.000,0.000,0.000,0.000,0", "0.000,0.000,0.000,0"), "line 4: 5 fields"),
            (good.replace(",0\n", ",64\n"), "missing_legs: 64"),
            (good.replace("period_ns=1000000", "period_ns=0"), "period_ns: 0 is not within"),
            (good.replace("period_ns=1000000", "period_ns=2000000000"), "period_ns: 2000000000 is not within"),
            (good.clone() + "18446744073709551615,0,0,0,0,0\n", "line 5: cycle 18446744073709551615: its t_k is beyond"),
            (good.replace("cycle,", "cycles,"), "header line"),
            (good.clone() + "0,0,0,0,0,0\n", "line 5: cycle 0 after cycle 0"),
            (good.lines().take(3).collect::<Vec<_>>().join("\n"), "no rows"),
        ];
        for (text, expected) in cases {
            let e = ControllerTimingRecord::parse(&text).unwrap_err().to_string();
            assert!(e.contains(expected), "{e:?} should name {expected:?}");
        }
        let drives = drive_timing_csv(&[DriveSyncTiming { latch_ns: 5_000, actuation_ns: [Some(6_000); LEGS] }]);
        let e = parse_drive_timing(&drives.replace(",1.000,1.000\n", ",1.000,-9.000\n")).unwrap_err().to_string();
        assert!(e.contains("line 3: actuation6_us: before the clock's zero"), "{e}");
        let e = parse_drive_timing(&(drives.clone() + "4000,,,,,,\n")).unwrap_err().to_string();
        assert!(e.contains("line 4: latch_ns: SYNCs must be in order"), "{e}");
    }
}
