//! `report.html`: the latency report as one self-contained page (no network, no other file: the
//! styles and the plots' SVG are inline), readable on a phone and on a desk screen. It says what
//! report.md says, from the same words (`findings::findings_blocks`).

use crate::findings::Block;
use bridge::timing::{LatencyPercentiles, Percentiles};

/// What the page shows.
pub struct Page<'a> {
    pub verdict: &'a str,
    pub met: bool,
    /// A clock set the cycles' starts (else the verdict judges nothing).
    pub paced: bool,
    pub table_us: &'a LatencyPercentiles,
    /// "Overrunning cycles (…): 71–82, …", when there were some.
    pub overruns: Option<String>,
    pub findings: &'a [Block],
    /// Why the run ended early in the safe state, if it did.
    pub stopped: Option<&'a str>,
    /// (caption, SVG document) of each plot.
    pub figures: &'a [(&'a str, String)],
    pub legend: &'a str,
}

/// Text as HTML (element content and attribute values).
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// An SVG document as an element of the page: without its XML prolog, scaled to the page's width.
fn inline_svg(svg: &str) -> &str {
    let start = svg.find("<svg").unwrap_or(0);
    &svg[start..]
}

/// A plot of several panels side by side (wider than tall) gets the page's whole width.
fn is_wide(svg: &str) -> bool {
    let number = |name: &str| svg.split(&format!(" {name}=\"")).nth(1).and_then(|rest| rest.split('"').next()).and_then(|v| v.parse::<f64>().ok());
    matches!((number("width"), number("height")), (Some(w), Some(h)) if w > 2.0 * h)
}

const STYLE: &str = "
:root { color-scheme: light; --ink: #1b1f24; --muted: #57606a; --line: #d0d7de; }
* { box-sizing: border-box; }
body { margin: 0 auto; max-width: 72rem; padding: 1rem; font: 16px/1.5 system-ui, -apple-system, 'Segoe UI', sans-serif; color: var(--ink); background: #fff; }
h1 { font-size: 1.5rem; margin: 0 0 .75rem; }
h2 { font-size: 1.15rem; margin: 1.5rem 0 .5rem; }
h3 { font-size: 1rem; margin: 1rem 0 .25rem; }
td.strong { font-weight: 700; }
td.why { white-space: normal; min-width: 12rem; text-align: left; }
code { font-size: .85rem; }
.verdict { padding: .75rem 1rem; border-radius: .4rem; font-weight: 600; overflow-wrap: anywhere; }
.met { background: #dafbe1; border-left: .4rem solid #1a7f37; }
.not-met { background: #ffebe9; border-left: .4rem solid #cf222e; }
.not-judged, .info { background: #f6f8fa; border-left: .4rem solid #57606a; }
.stopped { margin-top: .5rem; background: #fff8c5; border-left: .4rem solid #9a6700; }
.scroll { overflow-x: auto; }
table { border-collapse: collapse; font-variant-numeric: tabular-nums; min-width: 100%; }
th, td { padding: .3rem .6rem; border-bottom: 1px solid var(--line); text-align: right; white-space: nowrap; }
th:first-child, td:first-child { text-align: left; }
.legend { color: var(--muted); font-size: .9rem; }
.figures { display: grid; grid-template-columns: repeat(auto-fit, minmax(min(100%, 26rem), 1fr)); gap: 1rem; }
figure { margin: 0; }
figure.wide { grid-column: 1 / -1; }
figure svg { width: 100%; height: auto; display: block; border: 1px solid var(--line); border-radius: .3rem; }
figcaption { color: var(--muted); font-size: .9rem; }
";

/// A self-contained page's head and heading: the styles inline, and a policy that lets no
/// request leave it (nothing to load, nothing to connect to). The caller closes body and html.
pub fn page_start(title: &str) -> String {
    let mut h = String::new();
    h.push_str("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n");
    h.push_str("<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n");
    h.push_str("<meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; style-src 'unsafe-inline'\">\n");
    h.push_str(&format!("<title>{0}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n<h1>{0}</h1>\n", escape(title)));
    h
}

/// A plot (an SVG document) as a figure of the page, with its caption; a wide one (several panels
/// side by side) spans the page.
pub fn figure(caption: &str, svg: &str) -> String {
    let class = if is_wide(svg) { " class=\"wide\"" } else { "" };
    format!("<figure{class}>\n{}\n<figcaption>{}</figcaption>\n</figure>\n", inline_svg(svg), escape(caption))
}

pub fn render(p: &Page) -> String {
    let class = if !p.paced {
        "not-judged"
    } else if p.met {
        "met"
    } else {
        "not-met"
    };
    let mut h = page_start("Latency report");
    h.push_str(&format!("<p id=\"verdict\" class=\"verdict {class}\">{}</p>\n", escape(p.verdict)));
    if let Some(reason) = p.stopped {
        h.push_str(&format!("<p id=\"stopped\" class=\"verdict stopped\">The run ended early in the safe state: {}</p>\n", escape(reason)));
    }
    h.push_str("<h2>Latencies (µs)</h2>\n<div class=\"scroll\"><table id=\"percentiles\">\n<thead><tr><th>µs</th><th>count</th>");
    for c in Percentiles::COLUMNS {
        h.push_str(&format!("<th>{c}</th>"));
    }
    h.push_str("</tr></thead>\n<tbody>\n");
    for (name, row) in p.table_us.rows() {
        h.push_str(&format!("<tr><td>{name}</td><td>{}</td>", row.count));
        for v in row.values() {
            h.push_str(&format!("<td>{}</td>", v.map_or("-".to_string(), |v| format!("{v:.1}"))));
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</tbody></table></div>\n");
    h.push_str(&format!("<p class=\"legend\">{}</p>\n", escape(p.legend)));
    if let Some(o) = &p.overruns {
        h.push_str(&format!("<p id=\"overruns\">{}</p>\n", escape(o)));
    }
    if !p.findings.is_empty() {
        h.push_str("<h2>Findings</h2>\n<section id=\"findings\">\n");
        for block in p.findings {
            match block {
                Block::Text(text) => h.push_str(&format!("<p>{}</p>\n", escape(text))),
                Block::List { intro, items } => {
                    h.push_str(&format!("<p>{}</p>\n<ul>\n", escape(intro)));
                    for item in items {
                        h.push_str(&format!("<li>{}</li>\n", escape(item)));
                    }
                    h.push_str("</ul>\n");
                }
            }
        }
        h.push_str("</section>\n");
    }
    if !p.figures.is_empty() {
        h.push_str("<h2>Plots</h2>\n<div class=\"figures\">\n");
        for (caption, svg) in p.figures {
            h.push_str(&figure(caption, svg));
        }
        h.push_str("</div>\n");
    }
    h.push_str("<p class=\"legend\">Beside this page: latency.json (the figures), latency.hlog (HdrHistogram interval log), report.md, the plots as SVG and PNG.</p>\n");
    h.push_str("</body>\n</html>\n");
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_escaped() {
        assert_eq!(escape("a < b & \"c\" > 'd'"), "a &lt; b &amp; &quot;c&quot; &gt; &#39;d&#39;");
    }

    /// The page carries the verdict, every table row, the findings and the plots inline, and
    /// refers to nothing outside itself.
    #[test]
    fn the_page_is_whole_and_refers_to_nothing_outside() {
        let table = LatencyPercentiles::default();
        let findings = [Block::Text("x < y".into()), Block::List { intro: "Overrun bursts: 1".into(), items: vec!["cycle 5: host".into()] }];
        let figures = [("latency by percentile", "<?xml version=\"1.0\"?>\n<svg viewBox=\"0 0 10 10\" xmlns=\"http://www.w3.org/2000/svg\"><rect width=\"1\" height=\"1\"/></svg>".to_string())];
        let page = render(&Page { verdict: "NOT MET at 1000 Hz: 1 of 10 cycles overran", met: false, paced: true, table_us: &table, overruns: Some("Overrunning cycles (1 in all, 1 runs): 5".into()), findings: &findings, stopped: Some("node 1: heartbeat lost"), figures: &figures, legend: "wakeup: …" });
        assert!(page.contains("<p id=\"verdict\" class=\"verdict not-met\">NOT MET at 1000 Hz"));
        assert!(page.contains("id=\"stopped\" class=\"verdict stopped\">The run ended early in the safe state: node 1: heartbeat lost</p>"));
        assert_eq!(page.matches("<tr><td>").count(), 5);
        assert!(page.contains("<p>x &lt; y</p>") && page.contains("<li>cycle 5: host</li>"));
        assert!(page.contains("<figure>\n<svg viewBox") && !page.contains("<?xml"));
        for outside in ["src=", "href=", "url(", "@import", "<script", "<link"] {
            assert!(!page.contains(outside), "{outside}");
        }
    }
}
