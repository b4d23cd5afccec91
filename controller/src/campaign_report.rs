//! A campaign's `report.html`: per law the distribution of each metric (empirical CDFs), the
//! fraction of runs inside the tolerance, the worst runs with the command that replays each, and
//! which parameters the metrics and the failures follow (Spearman's rank correlation). Pure: the
//! rows in, the page out, one self-contained file (the plots' SVG inline, no request leaves it).

use hil_report::html::{escape, figure, page_start};
use hil_report::plot::{figure_svg, Figure, Line, Panel};

use crate::campaign::{Campaign, CampaignRow, Distribution, Metric};
use crate::laws::LawKind;

/// How a metric is shown: its label (with the unit shown), the factor from runs.csv's unit and
/// the decimals a table gives it.
fn shown(m: Metric) -> (&'static str, f64, usize) {
    match m {
        Metric::JointError => ("max joint error (mm)", 1e3, 2),
        Metric::SyncError => ("max synchronisation error ε (mm)", 1e3, 2),
        Metric::PositionError => ("max position error (mm)", 1e3, 2),
        Metric::ForceStep => ("mean force step (N per cycle)", 1.0, 0),
        Metric::PeakForce => ("peak force command (N)", 1.0, 0),
        Metric::TimeAtForceLimit => ("time at the force limit (s)", 1.0, 3),
    }
}

/// Each value's rank from 1, ties sharing their mean rank.
fn ranks(v: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..v.len()).collect();
    order.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut r = vec![0.0; v.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && v[order[j + 1]] == v[order[i]] {
            j += 1;
        }
        let mean_rank = (i + j) as f64 / 2.0 + 1.0;
        for &k in &order[i..=j] {
            r[k] = mean_rank;
        }
        i = j + 1;
    }
    r
}

/// Spearman's rank correlation of x and y: Pearson's of their ranks. None when either is
/// constant or there are fewer than three pairs.
pub fn spearman(x: &[f64], y: &[f64]) -> Option<f64> {
    if x.len() != y.len() || x.len() < 3 {
        return None;
    }
    let (rx, ry) = (ranks(x), ranks(y));
    let mean = (x.len() as f64 + 1.0) / 2.0;
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in rx.iter().zip(&ry) {
        sxy += (a - mean) * (b - mean);
        sxx += (a - mean).powi(2);
        syy += (b - mean).powi(2);
    }
    (sxx > 0.0 && syy > 0.0).then(|| sxy / (sxx * syy).sqrt())
}

/// The q-quantile of sorted values, linear between order statistics.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    let Some(last) = sorted.len().checked_sub(1) else { return f64::NAN };
    let at = q.clamp(0.0, 1.0) * last as f64;
    let (lo, hi) = (at.floor() as usize, at.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (at - lo as f64)
}

/// Wilson's 95 % interval of a share of k in n.
pub fn wilson(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (z, n, p) = (1.96, n as f64, k as f64 / n as f64);
    let centre = (p + z * z / (2.0 * n)) / (1.0 + z * z / n);
    let half = z / (1.0 + z * z / n) * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt();
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// An empirical CDF as a staircase through at most `steps` evenly spaced quantiles.
fn cdf_points(sorted: &[f64], steps: usize) -> Vec<(f64, f64)> {
    let n = sorted.len();
    if n == 0 {
        return Vec::new();
    }
    let step = n.div_ceil(steps.max(1)).max(1);
    let mut points = Vec::new();
    let mut below = 0.0;
    for end in (step..n).step_by(step).chain([n]) {
        let x = sorted[end - 1];
        let share = end as f64 / n as f64;
        points.push((x, below));
        points.push((x, share));
        below = share;
    }
    points
}

/// One law's rows and what the page says of them.
pub struct LawResults<'a> {
    pub law: LawKind,
    pub rows: Vec<&'a CampaignRow>,
    pub completed: usize,
    pub inside: usize,
}

pub fn by_law<'a>(c: &Campaign, rows: &'a [CampaignRow]) -> Vec<LawResults<'a>> {
    c.laws
        .iter()
        .map(|&law| {
            let rows: Vec<&CampaignRow> = rows.iter().filter(|r| r.law == law).collect();
            let completed = rows.iter().filter(|r| r.stop_reason.is_empty()).count();
            let inside = rows.iter().filter(|r| r.inside(&c.tolerance)).count();
            LawResults { law, rows, completed, inside }
        })
        .collect()
}

fn sorted(rows: &[&CampaignRow], m: Metric) -> Vec<f64> {
    let mut v: Vec<f64> = rows.iter().map(|r| m.of(r)).collect();
    v.sort_by(f64::total_cmp);
    v
}

/// What the tolerance is, in words.
pub fn tolerance_words(c: &Campaign) -> String {
    let bounds: Vec<String> = c.tolerance.iter().map(|(m, b)| format!("{} ≤ {}", m.name(), b)).collect();
    match bounds.is_empty() {
        true => "ran to the end (no [tolerance] bounds)".into(),
        false => format!("ran to the end, {}", bounds.join(", ")),
    }
}

/// One line per law for the console and the README: the share inside the tolerance and the
/// joint error's and force step's median, 95th percentile and worst.
pub fn summary_lines(c: &Campaign, rows: &[CampaignRow]) -> Vec<String> {
    by_law(c, rows)
        .iter()
        .map(|l| {
            let n = l.rows.len();
            let (lo, hi) = wilson(l.inside, n);
            let figures = |m: Metric| {
                let (label, k, d) = shown(m);
                let v = sorted(&l.rows, m);
                format!("{label} median {:.d$}, p95 {:.d$}, worst {:.d$}", quantile(&v, 0.5) * k, quantile(&v, 0.95) * k, v.last().copied().unwrap_or(f64::NAN) * k)
            };
            format!(
                "{}: {n} runs, {} ran to the end, {} inside the tolerance ({:.1} %, 95 % interval {:.1}–{:.1} %); {}; {}",
                l.law.name(),
                l.completed,
                l.inside,
                100.0 * l.inside as f64 / n.max(1) as f64,
                100.0 * lo,
                100.0 * hi,
                figures(Metric::JointError),
                figures(Metric::ForceStep)
            )
        })
        .collect()
}

/// A law's worst runs: those stopped in the safe state (the earliest first), then by the largest
/// share of a bound used (by the joint error without bounds).
fn worst_runs<'a>(c: &Campaign, rows: &[&'a CampaignRow], count: usize) -> Vec<&'a CampaignRow> {
    let badness = |r: &CampaignRow| match c.tolerance.is_empty() {
        true => r.max_joint_error_m,
        false => c.tolerance.iter().map(|(m, b)| m.of(r) / b).fold(f64::NEG_INFINITY, f64::max),
    };
    let mut v: Vec<&CampaignRow> = rows.to_vec();
    v.sort_by(|a, b| {
        let stopped = |r: &CampaignRow| !r.stop_reason.is_empty();
        stopped(b).cmp(&stopped(a)).then(a.ended_at_s.total_cmp(&b.ended_at_s)).then(badness(b).total_cmp(&badness(a))).then(a.run.cmp(&b.run))
    });
    v.truncate(count);
    v
}

/// Four significant digits, whatever the scale (a noise of 1e-6 m, a stiffness of 1e8 N/m).
fn significant(v: f64) -> String {
    match v.abs() {
        0.0 => "0".into(),
        a if !(1e-3..1e5).contains(&a) => format!("{v:.3e}"),
        a => format!("{v:.*}", (3 - a.log10().floor() as i64).max(0) as usize),
    }
}

fn distribution_words(d: &Distribution) -> String {
    match d {
        Distribution::Fixed(x) => format!("fixed {x}"),
        Distribution::Uniform { lo, hi } => format!("uniform [{lo}, {hi}]"),
        Distribution::Normal { mean, sd } => format!("normal, mean {mean}, sd {sd}"),
        Distribution::LogNormal { median, sigma } => format!("log-normal, median {median}, σ {sigma}"),
        Distribution::Discrete(values) => format!("discrete {values:?}"),
    }
}

fn campaign_section(c: &Campaign, spec_file: &str) -> String {
    let mut h = String::from("<h2>The campaign</h2>\n<div class=\"scroll\"><table id=\"parameters\">\n<thead><tr><th>parameter</th><th>distribution</th><th>min</th><th>max</th></tr></thead>\n<tbody>\n");
    for p in &c.parameters {
        let bound = |x: f64| if x.is_finite() { x.to_string() } else { "-".into() };
        h.push_str(&format!("<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>\n", escape(&p.name), escape(&distribution_words(&p.distribution)), bound(p.min), bound(p.max)));
    }
    h.push_str("</tbody></table></div>\n");
    let actuator = c.actuator.as_ref().map_or("ideal (force sources, exact sensors)".to_string(), |a| a.source().to_string());
    h.push_str(&format!(
        "<p class=\"legend\">{}: {} runs of {} s, seed {}, laws {}, actuator {}; each run's draw from (seed, run, parameter) alone. Inside the tolerance: {}.</p>\n",
        escape(spec_file),
        c.runs,
        c.duration_s,
        c.seed,
        c.laws.iter().map(|l| l.name()).collect::<Vec<_>>().join(", "),
        escape(&actuator),
        escape(&tolerance_words(c))
    ));
    h
}

fn inside_section(laws: &[LawResults]) -> String {
    let mut h = String::from("<h2>Inside the tolerance</h2>\n<div class=\"scroll\"><table id=\"inside\">\n<thead><tr><th>law</th><th>runs</th><th>ran to the end</th><th>inside</th><th>share</th><th>95 % interval</th></tr></thead>\n<tbody>\n");
    for l in laws {
        let n = l.rows.len();
        let (lo, hi) = wilson(l.inside, n);
        h.push_str(&format!("<tr><td>{}</td><td>{n}</td><td>{}</td><td>{}</td><td>{:.1} %</td><td>{:.1}–{:.1} %</td></tr>\n", l.law.name(), l.completed, l.inside, 100.0 * l.inside as f64 / n.max(1) as f64, 100.0 * lo, 100.0 * hi));
    }
    h.push_str("</tbody></table></div>\n<p class=\"legend\">The interval is Wilson's for the share of runs inside.</p>\n");
    h
}

fn distributions_section(c: &Campaign, laws: &[LawResults]) -> Result<String, String> {
    let mut h = String::from("<h2>Distributions</h2>\n<div class=\"scroll\"><table id=\"quantiles\">\n<thead><tr><th>median / p95 / worst</th>");
    for l in laws {
        h.push_str(&format!("<th>{}</th>", l.law.name()));
    }
    h.push_str("</tr></thead>\n<tbody>\n");
    let mut panels = Vec::new();
    for m in Metric::ALL {
        let (label, k, d) = shown(m);
        let mut lines = Vec::new();
        h.push_str(&format!("<tr><td>{}</td>", escape(label)));
        for l in laws {
            let v = sorted(&l.rows, m);
            let figure = |x: f64| format!("{:.d$}", x * k);
            h.push_str(&format!("<td>{} / {} / {}</td>", figure(quantile(&v, 0.5)), figure(quantile(&v, 0.95)), figure(v.last().copied().unwrap_or(f64::NAN))));
            lines.push(Line { label: l.law.name(), points: cdf_points(&v, 200).into_iter().map(|(x, p)| (x * k, p)).collect() });
        }
        h.push_str("</tr>\n");
        if let Some((_, bound)) = c.tolerance.iter().find(|(t, _)| *t == m) {
            lines.push(Line { label: "tolerance", points: vec![(bound * k, 0.0), (bound * k, 1.0)] });
        }
        panels.push(Panel { title: label.to_string(), lines });
    }
    h.push_str("</tbody></table></div>\n");
    let fig = Figure { title: "Share of runs at or below a value (empirical CDF)".into(), x_label: String::new(), y_label: "share of runs".into(), panels, columns: 2, log_y: false, log_x: false };
    let svg = figure_svg(&fig).map_err(|e| format!("report.html's plot: {e}"))?;
    h.push_str("<div class=\"figures\">\n");
    h.push_str(&figure("Each panel one metric, each line one law; a vertical line is the metric's tolerance bound.", &svg));
    h.push_str("</div>\n");
    Ok(h)
}

fn worst_section(c: &Campaign, laws: &[LawResults], dir: &str) -> String {
    let mut h = String::from("<h2>The worst runs</h2>\n<p class=\"legend\">Per law: the runs stopped in the safe state first, then those nearest or beyond a bound. Each replays to the byte with its command.</p>\n");
    for l in laws {
        h.push_str(&format!("<h3>{}</h3>\n<div class=\"scroll\"><table class=\"worst\">\n<thead><tr><th>run</th>", l.law.name()));
        for p in &c.parameters {
            h.push_str(&format!("<th>{}</th>", escape(&p.name)));
        }
        h.push_str("<th>joint error (mm)</th><th>force step (N)</th><th>ended (s)</th><th>why</th><th>replay</th></tr></thead>\n<tbody>\n");
        for r in worst_runs(c, &l.rows, 5) {
            h.push_str(&format!("<tr><td>{}</td>", r.run));
            for v in &r.values {
                h.push_str(&format!("<td>{}</td>", significant(*v)));
            }
            let why = if r.stop_reason.is_empty() { "ran to the end" } else { &r.stop_reason };
            let command = format!("controller sim --campaign {dir} --run {}", r.run);
            h.push_str(&format!("<td>{:.3}</td><td>{:.0}</td><td>{}</td><td class=\"why\">{}</td><td><code>{}</code></td></tr>\n", r.max_joint_error_m * 1e3, r.mean_abs_force_step_n, r.ended_at_s, escape(why), escape(&command)));
        }
        h.push_str("</tbody></table></div>\n");
    }
    h
}

/// Whether a parameter can change a law's runs: another law's gains cannot (law (20)'s `[ftsm]`
/// gains are ftsm-dc's too).
fn acts_on(parameter: &str, law: LawKind) -> bool {
    match parameter.split('.').collect::<Vec<_>>()[..] {
        ["gain_factor", table, _] => match law {
            LawKind::Ftsm => table == "ftsm",
            LawKind::FtsmDc => table == "ftsm" || table == "ftsm_dc",
            LawKind::Asstc => table == "asstc",
            LawKind::Pid => table == "pid",
        },
        _ => true,
    }
}

fn sensitivity_section(c: &Campaign, laws: &[LawResults]) -> String {
    let mut h = String::from("<h2>What the results follow</h2>\n<p class=\"legend\">Spearman's rank correlation of each drawn parameter with each metric and with being outside the tolerance, per law (another law's gains left out); in bold where it is beyond what chance gives at this many runs (|ρ| ≥ 1.96/√(n−1): a parameter that changes nothing is bold in about one cell in twenty); – where a parameter or a metric does not vary.</p>\n");
    for l in laws {
        let n = l.rows.len();
        let noise = 1.96 / ((n as f64 - 1.0).max(1.0)).sqrt();
        h.push_str(&format!("<h3>{}</h3>\n<div class=\"scroll\"><table class=\"sensitivity\">\n<thead><tr><th>parameter</th>", l.law.name()));
        for m in Metric::ALL {
            h.push_str(&format!("<th>{}</th>", m.name()));
        }
        h.push_str("<th>outside</th></tr></thead>\n<tbody>\n");
        let outside: Vec<f64> = l.rows.iter().map(|r| if r.inside(&c.tolerance) { 0.0 } else { 1.0 }).collect();
        for (j, p) in c.parameters.iter().enumerate().filter(|(_, p)| acts_on(&p.name, l.law)) {
            let x: Vec<f64> = l.rows.iter().map(|r| r.values[j]).collect();
            h.push_str(&format!("<tr><td>{}</td>", escape(&p.name)));
            let columns = Metric::ALL.map(|m| l.rows.iter().map(|r| m.of(r)).collect::<Vec<f64>>());
            for y in columns.iter().chain([&outside]) {
                h.push_str(&match spearman(&x, y) {
                    Some(rho) if rho.abs() >= noise => format!("<td class=\"strong\">{rho:+.2}</td>"),
                    Some(rho) => format!("<td>{rho:+.2}</td>"),
                    None => "<td>–</td>".to_string(),
                });
            }
            h.push_str("</tr>\n");
        }
        h.push_str("</tbody></table></div>\n");
    }
    h
}

/// The page. `spec_file` names the campaign file, `dir` the campaign's directory as the replay
/// commands give it.
pub fn render(c: &Campaign, rows: &[CampaignRow], spec_file: &str, dir: &str) -> Result<String, String> {
    let laws = by_law(c, rows);
    let mut h = page_start("Campaign report");
    let shares: Vec<String> = laws.iter().map(|l| format!("{} {:.1} %", l.law.name(), 100.0 * l.inside as f64 / l.rows.len().max(1) as f64)).collect();
    h.push_str(&format!("<p id=\"verdict\" class=\"verdict info\">{} runs a law; inside the tolerance: {}.</p>\n", c.runs, shares.join(", ")));
    h.push_str(&campaign_section(c, spec_file));
    h.push_str(&inside_section(&laws));
    h.push_str(&distributions_section(c, &laws)?);
    h.push_str(&worst_section(c, &laws, dir));
    h.push_str(&sensitivity_section(c, &laws));
    h.push_str("<p class=\"legend\">Beside this page: runs.csv (one row per law and run: the draw and the metrics), campaign.json (what replays any run).</p>\n</body>\n</html>\n");
    Ok(h)
}

#[cfg(test)]
#[path = "campaign_report_tests.rs"]
mod tests;
