//! Latency reports that answer "is the 1 kHz loop met?", built from per-cycle controller samples
//! (the controller's own run, or what the monitor recorded): `latency.json` (the
//! `LatencyReport`), `latency.hlog` (an HdrHistogram interval log, V2 + deflate, one tagged
//! interval per second per histogram), `report.md` with the percentile table and a plain verdict,
//! and plots (PNG and SVG). The report is also returned as a value, so its writer prints and
//! publishes it without reading a file back.
//!
//! What the run knows beyond its samples (tracking, why it stopped, the stall probes) comes in as
//! `findings::RunFindings`, the report's own vocabulary: this crate reads no key of anyone's summary.

use std::path::Path;
use std::time::Duration;

use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

use crate::findings::{findings_blocks, findings_md, RunFindings, LISTED_RANGES};
use crate::plot::{write_figure, Figure, Line, Panel};
use bridge::telemetry::{flag, ControllerSample, GapCounter, PlantSample};
use bridge::timing::{histogram, percentiles_us, record, LatencyPercentiles, Percentiles};

pub const HISTOGRAMS: [&str; 5] = ["wakeup", "period", "compute", "bus_rtt", "cycle"];
/// What each histogram measures (below the table).
const LEGEND: &str = "wakeup: actual wake − scheduled t_k; period: wake_k − wake_k−1; compute: the control law; bus_rtt: SYNC sent → sixth TPDO1 in; cycle: wake → last RPDO1 out. An overrun is a cycle that ends after the next cycle's start.";
/// The report's plots (file stem, caption), as the page shows them.
const PLOTS: [(&str, &str); 4] = [
    ("latency_distribution", "Latency by percentile, every histogram"),
    ("wakeup_over_time", "Wake-up latency over the run"),
    ("tracking_errors", "Joint tracking errors"),
    ("forces", "Leg forces"),
];
/// Plot series are reduced to one point per this many seconds (max or mean within).
const BUCKET_S: f64 = 0.01;
/// The delivered forces' buckets: 10 SYNCs (10 ms at 1 kHz), up to a day's at 1 kHz.
const SYNCS_PER_BUCKET: u64 = 10;
const MAX_PLOTTED_SYNCS: u64 = 86_400_000;
/// Overrunning cycles listed by index (all are counted).
const LISTED_OVERRUNS: usize = 1000;

/// "71–82, 171–186, 300" — at most `max` runs, then how many more.
pub fn ranges_text(ranges: &[(u64, u64)], max: usize) -> String {
    let mut parts: Vec<String> = ranges.iter().take(max).map(|&(a, b)| if a == b { a.to_string() } else { format!("{a}–{b}") }).collect();
    if ranges.len() > max {
        parts.push(format!("… ({} more runs)", ranges.len() - max));
    }
    parts.join(", ")
}

fn paced_by_default() -> bool {
    true
}

/// Is the loop met, and the figures behind the answer (`latency.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatencyReport {
    /// MET, NOT MET or (lockstep) NOT JUDGED, in a sentence.
    pub verdict: String,
    pub met: bool,
    /// A clock set the cycles' starts (a real-time run): only then is `met` a judgement.
    #[serde(default = "paced_by_default")]
    pub paced: bool,
    pub table_us: LatencyPercentiles,
    /// Controller samples the report was built from.
    pub recorded_cycles: u64,
    /// Overrunning cycles among them (a stall's swallowed periods included).
    pub overruns: u64,
    /// The first overrunning cycles (at most 1000).
    pub overrun_cycles: Vec<u64>,
    /// Every run of consecutive overrunning cycles (first, last).
    pub overrun_ranges: Vec<(u64, u64)>,
    pub cycles_missing_feedback: u64,
    /// Samples lost on the way to the report (gaps in the cycle index).
    pub samples_lost: u64,
    /// report.md, whole.
    #[serde(skip)]
    pub markdown: String,
}

fn values(s: &ControllerSample) -> [Option<u64>; 5] {
    [
        Some(s.wakeup_ns),
        if s.period_ns > 0 { Some(s.period_ns) } else { None },
        Some(s.compute_ns),
        if s.bus_rtt_ns > 0 { Some(s.bus_rtt_ns) } else { None },
        Some(s.cycle_ns),
    ]
}

#[derive(Debug, Clone, Copy, Default)]
struct Bucket {
    t: f64,
    max_wakeup_us: f64,
    max_abs_error_mm: [f64; 6],
    force_sum_kn: [f64; 6],
    n: u32,
}

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{}: {source}", .path.display())]
    Io { path: std::path::PathBuf, source: std::io::Error },
    #[error("latency.json: {0}")]
    Json(#[source] serde_json::Error),
    #[error(transparent)]
    Plot(#[from] crate::plot::PlotError),
}

pub struct ReportBuilder {
    totals: [Histogram<u64>; 5],
    interval: [Histogram<u64>; 5],
    interval_start_s: Option<f64>,
    hlog: Vec<u8>,
    serializer: V2DeflateSerializer,
    pub samples: u64,
    pub overruns: u64,
    pub missing_cycles: u64,
    pub overrun_cycles: Vec<u64>,
    /// Every run of consecutive overrunning cycles (first, last).
    pub overrun_ranges: Vec<(u64, u64)>,
    pub gaps: GapCounter,
    buckets: Vec<Bucket>,
    current: Option<Bucket>,
    nominal_period_ns: u64,
    /// Some cycle's start was set by a clock (not lockstep): a real-time run, or one on the
    /// modelled bus's virtual clock. Lockstep cycles start when the previous one ends, and
    /// their report says so.
    paced: bool,
    first_t: f64,
    last_t: f64,
    /// With actuators behind the drives (the plant's samples say): per `SYNCS_PER_BUCKET` SYNCs
    /// from the first (the plant's clock need not be the controller's; its SYNC count is the
    /// controller's cycle + 1), the sum of the delivered forces (kN) and their count.
    delivered: Vec<([f64; 6], u32)>,
}

impl Default for ReportBuilder {
    fn default() -> ReportBuilder {
        ReportBuilder::new()
    }
}

impl ReportBuilder {
    pub fn new() -> ReportBuilder {
        let h = || [histogram(), histogram(), histogram(), histogram(), histogram()];
        ReportBuilder {
            totals: h(),
            interval: h(),
            interval_start_s: None,
            hlog: Vec::new(),
            serializer: V2DeflateSerializer::new(),
            samples: 0,
            overruns: 0,
            missing_cycles: 0,
            overrun_cycles: Vec::new(),
            overrun_ranges: Vec::new(),
            gaps: GapCounter::default(),
            buckets: Vec::new(),
            current: None,
            nominal_period_ns: 0,
            paced: false,
            first_t: 0.0,
            last_t: 0.0,
            delivered: Vec::new(),
        }
    }

    fn close_interval(&mut self, end_s: f64) {
        let Some(start) = self.interval_start_s else { return };
        let length = (end_s - start).max(0.0);
        for (k, name) in HISTOGRAMS.iter().enumerate() {
            if self.interval[k].is_empty() {
                continue;
            }
            if let Ok(mut w) = IntervalLogWriterBuilder::new().begin_log_with(&mut self.hlog, &mut self.serializer) {
                let _ = w.write_histogram(&self.interval[k], Duration::from_secs_f64(start), Duration::from_secs_f64(length), Tag::new(name));
            }
            self.interval[k].reset();
        }
        self.interval_start_s = Some(end_s);
    }

    fn overrun(&mut self, cycle: u64) {
        self.overruns += 1;
        if self.overrun_cycles.len() < LISTED_OVERRUNS {
            self.overrun_cycles.push(cycle);
        }
        match self.overrun_ranges.last_mut() {
            Some(r) if r.1 + 1 == cycle => r.1 = cycle,
            _ => self.overrun_ranges.push((cycle, cycle)),
        }
    }

    pub fn add(&mut self, s: &ControllerSample) {
        if self.samples == 0 {
            self.first_t = s.t_s;
            self.interval_start_s = Some(s.t_s);
        }
        self.samples += 1;
        self.last_t = s.t_s;
        self.gaps.see(s.cycle);
        self.nominal_period_ns = s.nominal_period_ns;
        self.paced |= s.flags & flag::LOCKSTEP == 0;
        if self.interval_start_s.is_some_and(|start| s.t_s - start >= 1.0 - 1e-9) {
            self.close_interval(s.t_s);
        }
        if s.flags & flag::MISSED_PERIOD != 0 {
            // A period a stall took whole: an overrun, with no latencies to record.
            self.overrun(s.cycle);
            return;
        }
        for (k, v) in values(s).iter().enumerate() {
            if let Some(v) = v {
                record(&mut self.totals[k], *v);
                record(&mut self.interval[k], *v);
            }
        }
        if s.flags & flag::OVERRUN != 0 {
            self.overrun(s.cycle);
        }
        if s.missing_legs != 0 {
            self.missing_cycles += 1;
        }
        let bucket_t = (s.t_s / BUCKET_S).floor() * BUCKET_S;
        if self.current.is_some_and(|b| b.t != bucket_t) {
            self.buckets.push(self.current.take().expect("checked"));
        }
        let b = self.current.get_or_insert(Bucket { t: bucket_t, ..Bucket::default() });
        b.max_wakeup_us = b.max_wakeup_us.max(s.wakeup_ns as f64 / 1e3);
        for i in 0..6 {
            b.max_abs_error_mm[i] = b.max_abs_error_mm[i].max(s.joint_error[i].abs() * 1e3);
            b.force_sum_kn[i] += s.forces[i] / 1e3;
        }
        b.n += 1;
    }

    /// A plant sample: with actuators (its motor strokes known), its delivered forces go into
    /// the force plot beside the commanded ones.
    pub fn plant(&mut self, p: &PlantSample) {
        if !p.motor_strokes.iter().all(|x| x.is_finite()) || p.sync == 0 || p.sync > MAX_PLOTTED_SYNCS {
            return;
        }
        let k = ((p.sync - 1) / SYNCS_PER_BUCKET) as usize;
        if self.delivered.len() <= k {
            self.delivered.resize(k + 1, ([0.0; 6], 0));
        }
        let (sum, n) = &mut self.delivered[k];
        for i in 0..6 {
            sum[i] += p.delivered_forces[i] / 1e3;
        }
        *n += 1;
    }

    fn percentile_table(&self) -> LatencyPercentiles {
        let [wakeup, period, compute, bus_rtt, cycle] = self.totals.each_ref().map(percentiles_us);
        LatencyPercentiles { wakeup, period, compute, bus_rtt, cycle }
    }

    /// Met: every cycle finished before the next cycle's start and every drive's feedback came
    /// in before its deadline, with no sample lost on the way to this report. Never for an
    /// unpaced (lockstep) run: no clock set its deadlines.
    pub fn met(&self) -> bool {
        self.samples > 0 && self.paced && self.overruns == 0 && self.missing_cycles == 0 && self.gaps.lost == 0
    }

    fn verdict(&self) -> String {
        let rate = if self.nominal_period_ns > 0 { 1e9 / self.nominal_period_ns as f64 } else { 0.0 };
        let worst = if self.totals[4].is_empty() { 0.0 } else { self.totals[4].max() as f64 / 1e3 };
        if self.samples == 0 {
            return "NOT MET: no cycles were recorded".into();
        }
        if !self.paced {
            return format!(
                "NOT JUDGED: the {} cycles were unpaced (lockstep: each began when the one before ended, no clock set a deadline), so this run says nothing about the {rate:.0} Hz loop; worst cycle {worst:.1} µs",
                self.samples
            );
        }
        if self.met() {
            format!("MET: all {} cycles at {rate:.0} Hz finished within their period (worst cycle {worst:.1} µs) with complete feedback", self.samples)
        } else {
            let mut why = Vec::new();
            if self.overruns > 0 {
                why.push(format!(
                    "{} of {} cycles overran their period (worst cycle {worst:.1} µs; cycles {})",
                    self.overruns,
                    self.samples,
                    ranges_text(&self.overrun_ranges, LISTED_RANGES)
                ));
            }
            if self.missing_cycles > 0 {
                why.push(format!("{} cycles missed a drive's feedback deadline", self.missing_cycles));
            }
            if self.gaps.lost > 0 {
                why.push(format!("{} samples were lost before this report", self.gaps.lost));
            }
            format!("NOT MET at {rate:.0} Hz: {}", why.join("; "))
        }
    }

    /// Writes the report directory (latency.json, latency.hlog, report.md, plots) and returns
    /// the report.
    pub fn finish(mut self, dir: &Path, findings: &RunFindings) -> Result<LatencyReport, ReportError> {
        std::fs::create_dir_all(dir).map_err(|source| ReportError::Io { path: dir.to_path_buf(), source })?;
        if let Some(b) = self.current.take() {
            self.buckets.push(b);
        }
        let end = self.last_t + self.nominal_period_ns as f64 * 1e-9;
        self.close_interval(end);
        let table = self.percentile_table();
        let verdict = self.verdict();
        let write = |name: &str, bytes: &[u8]| std::fs::write(dir.join(name), bytes).map_err(|source| ReportError::Io { path: dir.join(name), source });

        let start = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0) - (self.last_t - self.first_t);
        let mut hlog = String::new();
        hlog.push_str("#[Histogram log format version 1.3]\n");
        hlog.push_str(&format!("#[StartTime: {start:.3} (seconds since epoch)]\n"));
        hlog.push_str("#[Values in nanoseconds; tags: wakeup, period, compute, bus_rtt, cycle]\n");
        hlog.push_str("\"StartTimestamp\",\"Interval_Length\",\"Interval_Max\",\"Interval_Compressed_Histogram\"\n");
        let mut bytes = hlog.into_bytes();
        bytes.extend_from_slice(&self.hlog);
        write("latency.hlog", &bytes)?;

        let mut md = String::new();
        md.push_str("# Latency report\n\n");
        md.push_str(&format!("**{verdict}**\n\n"));
        md.push_str(&format!("| µs | count | {} |\n|---|---|---|---|---|---|---|---|\n", Percentiles::COLUMNS.join(" | ")));
        for (name, row) in table.rows() {
            let cells: Vec<String> = row.values().iter().map(|v| v.map(|v| format!("{v:.1}")).unwrap_or_else(|| "-".into())).collect();
            md.push_str(&format!("| {name} | {} | {} |\n", row.count, cells.join(" | ")));
        }
        md.push_str(&format!("\n{LEGEND}\n"));
        let overruns = (!self.overrun_ranges.is_empty()).then(|| format!("Overrunning cycles ({} in all, {} runs): {}", self.overruns, self.overrun_ranges.len(), ranges_text(&self.overrun_ranges, LISTED_RANGES)));
        if let Some(o) = &overruns {
            md.push_str(&format!("\n{o}\n"));
        }
        md.push_str(&findings_md(findings));
        md.push_str("\nFiles: `report.html` (this report as one page), `latency.json` (this report's figures), `latency.hlog` (HdrHistogram interval log, V2 + deflate), `latency_distribution`, `wakeup_over_time`, `tracking_errors`, `forces` (.svg and .png).\n");
        write("report.md", md.as_bytes())?;
        self.plots(dir)?;
        let mut figures = Vec::new();
        for (stem, caption) in PLOTS {
            if let Ok(svg) = std::fs::read_to_string(dir.join(format!("{stem}.svg"))) {
                figures.push((caption, svg));
            }
        }
        let blocks = findings_blocks(findings);
        let page = crate::html::Page { verdict: &verdict, met: self.met(), paced: self.paced, table_us: &table, overruns, findings: &blocks, stopped: findings.stop.as_ref().map(|s| s.reason.as_str()), figures: &figures, legend: LEGEND };
        write("report.html", crate::html::render(&page).as_bytes())?;
        let report = LatencyReport {
            verdict,
            met: self.met(),
            paced: self.paced,
            table_us: table,
            recorded_cycles: self.samples,
            overruns: self.overruns,
            overrun_cycles: std::mem::take(&mut self.overrun_cycles),
            overrun_ranges: std::mem::take(&mut self.overrun_ranges),
            cycles_missing_feedback: self.missing_cycles,
            samples_lost: self.gaps.lost,
            markdown: md,
        };
        write("latency.json", serde_json::to_string_pretty(&report).map_err(ReportError::Json)?.as_bytes())?;
        Ok(report)
    }

    fn plots(&self, dir: &Path) -> Result<(), ReportError> {
        // Percentile distribution: x = 1/(1 − q) on a log axis (1 = p0, 10 = p90, 100 = p99, …).
        let mut lines = Vec::new();
        for (k, name) in HISTOGRAMS.iter().enumerate() {
            let h = &self.totals[k];
            if h.is_empty() {
                continue;
            }
            let points = h
                .iter_quantiles(1)
                .filter(|v| v.quantile_iterated_to() < 1.0)
                .map(|v| (1.0 / (1.0 - v.quantile_iterated_to()), v.value_iterated_to() as f64 / 1e3))
                .collect();
            lines.push(Line { label: name, points });
        }
        write_figure(dir, "latency_distribution", &Figure {
            title: "Latency by percentile".into(),
            x_label: "1/(1 − p): 10 = p90, 100 = p99, 1000 = p99.9".into(),
            y_label: "µs".into(),
            panels: vec![Panel { title: "all histograms".into(), lines }],
            columns: 1,
            log_x: true,
            log_y: true,
        })?;
        let b = &self.buckets;
        write_figure(dir, "wakeup_over_time", &Figure {
            title: "Wake-up latency over time (max per 10 ms)".into(),
            x_label: "t (s)".into(),
            y_label: "µs".into(),
            panels: vec![Panel { title: "wake-up".into(), lines: vec![Line { label: "wake-up", points: b.iter().map(|x| (x.t, x.max_wakeup_us)).collect() }] }],
            columns: 1,
            log_x: false,
            log_y: false,
        })?;
        let per_leg = |f: &dyn Fn(&Bucket, usize) -> f64| -> Vec<Panel> {
            (0..6).map(|i| Panel { title: format!("leg {}", i + 1), lines: vec![Line { label: "leg", points: b.iter().map(|x| (x.t, f(x, i))).collect() }] }).collect()
        };
        write_figure(dir, "tracking_errors", &Figure {
            title: "Tracking error |q - q_d| (max per 10 ms)".into(),
            x_label: "t (s)".into(),
            y_label: "mm".into(),
            panels: per_leg(&|x, i| x.max_abs_error_mm[i]),
            columns: 3,
            log_x: false,
            log_y: false,
        })?;
        write_figure(dir, "forces", &Figure {
            title: "Leg forces (mean per 10 ms)".into(),
            x_label: "t (s)".into(),
            y_label: "kN".into(),
            panels: (0..6)
                .map(|i| {
                    let mut lines = vec![Line { label: "commanded", points: b.iter().map(|x| (x.t, x.force_sum_kn[i] / x.n.max(1) as f64)).collect() }];
                    if !self.delivered.is_empty() {
                        let points = self.delivered.iter().enumerate().filter(|(_, (_, n))| *n > 0).map(|(k, (sum, n))| ((k as u64 * SYNCS_PER_BUCKET) as f64 * self.nominal_period_ns as f64 * 1e-9, sum[i] / *n as f64)).collect();
                        lines.push(Line { label: "delivered (actuator)", points });
                    }
                    Panel { title: format!("leg {}", i + 1), lines }
                })
                .collect(),
            columns: 3,
            log_x: false,
            log_y: false,
        })?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A report's interval log read back: the draws follow what the run recorded.
    #[test]
    fn draws_from_a_reports_interval_log_follow_the_recorded_run() {
        use bridge::latency_model::{histogram_from_hlog, LatencyModel, LatencyModelError};
        use bridge::telemetry::ControllerSample;
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().to_path_buf();
        let mut b = ReportBuilder::new();
        for k in 0..3000u64 {
            // Every tenth cycle woke 2 ms late; the others 20 µs.
            let wakeup_ns = if k % 10 == 0 { 2_000_000 } else { 20_000 };
            b.add(&ControllerSample { cycle: k, t_s: k as f64 * 1e-3, wakeup_ns, compute_ns: 7_000, cycle_ns: 100_000, period_ns: 1_000_000, nominal_period_ns: 1_000_000, ..ControllerSample::default() });
        }
        b.finish(&dir, &RunFindings::default()).unwrap();
        let log = std::fs::read(dir.join("latency.hlog")).unwrap();
        let wakeup = histogram_from_hlog(&log, "wakeup").unwrap();
        assert_eq!(wakeup.len(), 3000);
        let mut m = LatencyModel::recorded(&wakeup, 3).unwrap();
        let long = (0..10_000).map(|_| m.draw()).filter(|&d| d > 1_000_000).count();
        assert!((850..=1150).contains(&long), "{long}");
        let compute = histogram_from_hlog(&log, "compute").unwrap();
        assert!(compute.equivalent(compute.max(), 7_000));
        let e = histogram_from_hlog(&log, "nonsense").unwrap_err();
        assert!(e.to_string().contains("wakeup") && e.to_string().contains("nonsense"), "{e}");
        assert!(matches!(histogram_from_hlog(b"Tag=wakeup,0.0,1.0,1.0,@@@@\n", "wakeup"), Err(LatencyModelError::Log { .. })));
    }

    fn sample(cycle: u64, wakeup_us: u64, overrun: bool) -> ControllerSample {
        ControllerSample {
            cycle,
            t_s: cycle as f64 * 1e-3,
            wakeup_ns: wakeup_us * 1000,
            period_ns: 1_000_000,
            compute_ns: 5_000,
            bus_rtt_ns: 150_000,
            cycle_ns: if overrun { 1_500_000 } else { 300_000 },
            nominal_period_ns: 1_000_000,
            flags: if overrun { flag::OVERRUN } else { 0 },
            ..ControllerSample::default()
        }
    }

    #[test]
    fn report_has_every_file_an_interval_per_second_and_a_verdict() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().to_path_buf();
        let mut b = ReportBuilder::new();
        for k in 0..3000 {
            b.add(&sample(k, 10 + k % 50, k == 1234));
        }
        let report = b.finish(&dir, &RunFindings::default()).unwrap();
        assert!(!report.met);
        let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
        assert!(md.contains("NOT MET") && md.contains("1 of 3000 cycles overran") && md.contains("1234"), "{md}");
        let hlog = std::fs::read_to_string(dir.join("latency.hlog")).unwrap();
        assert!(hlog.starts_with("#[Histogram log format version 1.3]\n"));
        assert!(hlog.contains("\"StartTimestamp\",\"Interval_Length\",\"Interval_Max\",\"Interval_Compressed_Histogram\""));
        // Three seconds: three intervals per histogram.
        assert_eq!(hlog.lines().filter(|l| l.starts_with("Tag=wakeup,")).count(), 3);
        // Our own reader of the crate parses every interval back.
        let body: String = hlog.lines().filter(|l| l.starts_with("Tag=")).map(|l| format!("{l}\n")).collect();
        let parsed: Vec<_> = hdrhistogram::serialization::interval_log::IntervalLogIterator::new(body.as_bytes()).collect();
        assert_eq!(parsed.len(), 15);
        assert!(parsed.iter().all(|p| p.is_ok()));
        let back: LatencyReport = serde_json::from_str(&std::fs::read_to_string(dir.join("latency.json")).unwrap()).unwrap();
        assert_eq!(back, LatencyReport { markdown: String::new(), ..report.clone() });
        assert!(!back.met && back.overruns == 1 && back.overrun_ranges == [(1234, 1234)]);
        assert_eq!(back.table_us.wakeup.count, 3000);
        assert!((back.table_us.wakeup.max.unwrap() - 59.0).abs() < 0.1);
        assert_eq!(report.markdown, md, "the returned markdown is report.md");
        for stem in ["latency_distribution", "wakeup_over_time", "tracking_errors", "forces"] {
            assert!(dir.join(format!("{stem}.svg")).exists() && dir.join(format!("{stem}.png")).exists(), "{stem}");
        }
        // report.html says the same as report.md, with the four plots inline.
        let html = std::fs::read_to_string(dir.join("report.html")).unwrap();
        assert!(html.contains(&crate::html::escape(&report.verdict)), "the verdict");
        assert!(html.contains("Overrunning cycles (1 in all, 1 runs): 1234"));
        assert_eq!(html.matches("<figure>\n<svg").count() + html.matches("<figure class=\"wide\">\n<svg").count(), 4);
        // The per-leg plots (three panels a row) span the page; the single-panel ones share it.
        assert_eq!(html.matches("<figure class=\"wide\">").count(), 2);
    }

    /// With actuators behind the drives the force plot shows what they delivered beside what was
    /// commanded, at the SYNC's cycle; without (motor strokes NaN) only the commands.
    #[test]
    fn the_force_plot_shows_the_delivered_forces_beside_the_commanded_with_actuators() {
        let plot = |motor: f64| {
            let tmp = tempfile::tempdir().unwrap();
            let mut b = ReportBuilder::new();
            for k in 0..300 {
                b.add(&ControllerSample { forces: [1000.0; 6], ..sample(k, 20, false) });
                b.plant(&PlantSample { sync: k + 1, delivered_forces: [900.0; 6], motor_strokes: [motor; 6], ..PlantSample::default() });
            }
            assert_eq!(b.delivered.len(), if motor.is_finite() { 30 } else { 0 });
            if motor.is_finite() {
                assert!(b.delivered.iter().all(|(sum, n)| *n == 10 && (sum[0] / 10.0 - 0.9).abs() < 1e-12), "10 SYNCs a bucket, 0.9 kN each");
            }
            b.finish(tmp.path(), &RunFindings::default()).unwrap();
            std::fs::read_to_string(tmp.path().join("forces.svg")).unwrap()
        };
        let with = plot(0.5);
        assert_eq!(with.matches("delivered (actuator)").count(), 6, "a legend per leg");
        assert!(with.contains("commanded"));
        assert!(!plot(f64::NAN).contains("delivered"));
    }

    #[test]
    fn a_clean_run_is_met() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().to_path_buf();
        let mut b = ReportBuilder::new();
        for k in 0..500 {
            b.add(&sample(k, 12, false));
        }
        assert!(b.finish(&dir, &RunFindings::default()).unwrap().met);
        assert!(std::fs::read_to_string(dir.join("report.md")).unwrap().contains("MET: all 500 cycles at 1000 Hz"));
    }

    /// Lockstep cycles (each began when the one before ended) are not judged against the
    /// period, however long or short they were.
    #[test]
    fn an_unpaced_run_is_not_judged_against_the_period() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().to_path_buf();
        let mut b = ReportBuilder::new();
        for k in 0..500 {
            b.add(&ControllerSample { flags: flag::LOCKSTEP, wakeup_ns: 0, cycle_ns: if k == 7 { 8_000_000 } else { 300_000 }, ..sample(k, 0, false) });
        }
        let report = b.finish(&dir, &RunFindings::default()).unwrap();
        assert!(!report.met && !report.paced);
        assert!(report.verdict.starts_with("NOT JUDGED: the 500 cycles were unpaced") && report.verdict.contains("worst cycle 800"), "{}", report.verdict);
    }
}
