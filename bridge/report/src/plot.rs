//! Plots without system libraries: plotters' SVG and bitmap backends with an embedded font.

use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

static DEJAVU_SANS: &[u8] = include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/DejaVuSans.ttf"));

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded file is a valid TTF; a failure here would only lose the text.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, DEJAVU_SANS);
    });
}

/// One line of a panel: a label and its (x, y) points.
pub struct Line<'a> {
    pub label: &'a str,
    pub points: Vec<(f64, f64)>,
}

/// One panel of a grid.
pub struct Panel<'a> {
    pub title: String,
    pub lines: Vec<Line<'a>>,
}

/// A figure: a grid of panels sharing an x label and a y label.
pub struct Figure<'a> {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub panels: Vec<Panel<'a>>,
    pub columns: usize,
    /// Logarithmic y axis (for latency distributions).
    pub log_y: bool,
    /// Logarithmic x axis.
    pub log_x: bool,
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

fn bounds(panel: &Panel, log_x: bool, log_y: bool) -> (f64, f64, f64, f64) {
    let mut b = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for l in &panel.lines {
        for &(x, y) in &l.points {
            if !x.is_finite() || !y.is_finite() || (log_x && x <= 0.0) || (log_y && y <= 0.0) {
                continue;
            }
            b = (b.0.min(x), b.1.max(x), b.2.min(y), b.3.max(y));
        }
    }
    if !b.0.is_finite() {
        return (0.0, 1.0, if log_y { 1.0 } else { 0.0 }, if log_y { 10.0 } else { 1.0 });
    }
    if b.1 <= b.0 {
        b.1 = b.0 + 1.0;
    }
    if b.3 <= b.2 {
        let pad = if b.2 == 0.0 { 1.0 } else { b.2.abs() * 0.1 };
        b.2 -= pad;
        b.3 += pad;
    }
    if !log_y {
        let pad = (b.3 - b.2) * 0.05;
        b.2 -= pad;
        b.3 += pad;
    }
    b
}

fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, fig: &Figure, panel: &Panel) -> Result<(), PlotError>
where
    DB::ErrorType: 'static,
{
    let (x0, x1, y0, y1) = bounds(panel, fig.log_x, fig.log_y);
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(&panel.title, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(64);
    macro_rules! finish {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc(fig.x_label.as_str())
                .y_desc(fig.y_label.as_str())
                .label_style(("sans-serif", 12))
                .draw()
                .map_err(draw_error)?;
            for (k, line) in panel.lines.iter().enumerate() {
                let colour = COLOURS[k % COLOURS.len()];
                let pts = line.points.iter().copied().filter(|(x, y)| {
                    x.is_finite() && y.is_finite() && !(fig.log_x && *x <= 0.0) && !(fig.log_y && *y <= 0.0)
                });
                chart
                    .draw_series(LineSeries::new(pts, colour.stroke_width(1)))
                    .map_err(draw_error)?
                    .label(line.label)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(2)));
            }
            if panel.lines.len() > 1 {
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .label_font(("sans-serif", 12))
                    .draw()
                    .map_err(draw_error)?;
            }
        }};
    }
    match (fig.log_x, fig.log_y) {
        (false, false) => finish!(builder.build_cartesian_2d(x0..x1, y0..y1).map_err(draw_error)?),
        (false, true) => finish!(builder.build_cartesian_2d(x0..x1, (y0..y1).log_scale()).map_err(draw_error)?),
        (true, false) => finish!(builder.build_cartesian_2d((x0..x1).log_scale(), y0..y1).map_err(draw_error)?),
        (true, true) => finish!(builder
            .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
            .map_err(draw_error)?),
    }
    Ok(())
}

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{}: {source}", .path.display())]
    Io { path: std::path::PathBuf, source: std::io::Error },
    /// plotters' drawing error (generic over the backend: its text is kept).
    #[error("drawing: {0}")]
    Draw(String),
}

fn draw_error<E: std::error::Error + Send + Sync>(e: plotters::drawing::DrawingAreaErrorKind<E>) -> PlotError {
    PlotError::Draw(e.to_string())
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, fig: &Figure) -> Result<(), PlotError>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(draw_error)?;
    let root = root.titled(&fig.title, ("sans-serif", 20)).map_err(draw_error)?;
    let columns = fig.columns.max(1);
    let rows = fig.panels.len().div_ceil(columns).max(1);
    let areas = root.split_evenly((rows, columns));
    for (panel, area) in fig.panels.iter().zip(areas.iter()) {
        draw_panel(area, fig, panel)?;
    }
    root.present().map_err(draw_error)
}

fn figure_size(fig: &Figure) -> (u32, u32) {
    let columns = fig.columns.max(1) as u32;
    let rows = fig.panels.len().div_ceil(columns as usize).max(1) as u32;
    (420 * columns, 280 * rows + 40)
}

/// The figure as an SVG document in memory (for a page that carries its plots inline).
pub fn figure_svg(fig: &Figure) -> Result<String, PlotError> {
    register_font();
    let mut svg = String::new();
    draw(SVGBackend::with_string(&mut svg, figure_size(fig)).into_drawing_area(), fig)?;
    Ok(svg)
}

/// Writes `stem.svg` and `stem.png` in `dir`.
pub fn write_figure(dir: &Path, stem: &str, fig: &Figure) -> Result<(), PlotError> {
    register_font();
    std::fs::create_dir_all(dir).map_err(|source| PlotError::Io { path: dir.to_path_buf(), source })?;
    let size = figure_size(fig);
    let svg = dir.join(format!("{stem}.svg"));
    draw(SVGBackend::new(&svg, size).into_drawing_area(), fig)?;
    let png = dir.join(format!("{stem}.png"));
    draw(BitMapBackend::new(&png, size).into_drawing_area(), fig)?;
    Ok(())
}

/// One frame of a bus timeline: its row (e.g. "bus 0 · node 3"), its time on the wire (µs from
/// the chart's origin), its label and its kind (for the colour).
pub struct GanttBox {
    pub row: String,
    pub start_us: f64,
    pub end_us: f64,
    pub label: String,
    pub kind: usize,
}

/// A Gantt-style chart: frame boxes on a time axis, one row per sending node; `kinds` name the
/// colours (legend). A dashed vertical line at each of `marks` (µs, label).
pub struct Gantt<'a> {
    pub title: String,
    pub boxes: Vec<GanttBox>,
    pub kinds: &'a [&'a str],
    pub marks: Vec<(f64, String)>,
}

fn draw_gantt<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, g: &Gantt) -> Result<(), PlotError>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(draw_error)?;
    let mut rows: Vec<&str> = g.boxes.iter().map(|b| b.row.as_str()).collect();
    rows.sort();
    rows.dedup();
    let x0 = g.boxes.iter().map(|b| b.start_us).chain(g.marks.iter().map(|m| m.0)).fold(f64::INFINITY, f64::min).min(0.0);
    // Room right of the last mark for its label.
    let x1 = g.boxes.iter().map(|b| b.end_us).chain(g.marks.iter().map(|m| m.0)).fold(f64::NEG_INFINITY, f64::max).max(x0 + 1.0) * 1.08;
    let n = rows.len().max(1) as f64;
    let labels: Vec<String> = rows.iter().map(|r| r.to_string()).collect();
    let mut chart = ChartBuilder::on(&root)
        .caption(&g.title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(110)
        .build_cartesian_2d(x0..x1, -0.5..n - 0.5)
        .map_err(draw_error)?;
    chart
        .configure_mesh()
        .x_desc("µs from t_k")
        .y_labels(rows.len().max(1) * 4)
        .y_label_formatter(&|y| if (y - y.round()).abs() < 1e-6 && *y >= 0.0 { labels.get(y.round() as usize).cloned().unwrap_or_default() } else { String::new() })
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(draw_error)?;
    for (k, name) in g.kinds.iter().enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        let boxes: Vec<&GanttBox> = g.boxes.iter().filter(|b| b.kind == k).collect();
        let rect = |b: &GanttBox| {
            let r = rows.iter().position(|r| *r == b.row).unwrap_or(0) as f64;
            Rectangle::new([(b.start_us, r - 0.35), (b.end_us, r + 0.35)], colour.mix(0.7).filled())
        };
        chart
            .draw_series(boxes.iter().map(|b| rect(b)))
            .map_err(draw_error)?
            .label(*name)
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], colour.filled()));
        chart
            .draw_series(boxes.iter().map(|b| {
                let r = rows.iter().position(|r| *r == b.row).unwrap_or(0) as f64;
                Text::new(b.label.clone(), (b.start_us, r + 0.1), ("sans-serif", 10).into_font())
            }))
            .map_err(draw_error)?;
    }
    for (x, label) in &g.marks {
        chart.draw_series(DashedLineSeries::new(vec![(*x, -0.5), (*x, n - 0.5)], 4, 4, BLACK.stroke_width(1))).map_err(draw_error)?;
        chart.draw_series(std::iter::once(Text::new(label.clone(), (*x, n - 0.6), ("sans-serif", 11).into_font()))).map_err(draw_error)?;
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.85)).border_style(BLACK).label_font(("sans-serif", 12)).draw().map_err(draw_error)?;
    root.present().map_err(draw_error)
}

/// Writes `stem.svg` and `stem.png` of a Gantt chart in `dir`.
pub fn write_gantt(dir: &Path, stem: &str, g: &Gantt) -> Result<(), PlotError> {
    register_font();
    std::fs::create_dir_all(dir).map_err(|source| PlotError::Io { path: dir.to_path_buf(), source })?;
    let rows = g.boxes.iter().map(|b| b.row.as_str()).collect::<std::collections::BTreeSet<_>>().len() as u32;
    let size = (1100, 120 + 34 * rows.max(1));
    let svg = dir.join(format!("{stem}.svg"));
    draw_gantt(SVGBackend::new(&svg, size).into_drawing_area(), g)?;
    let png = dir.join(format!("{stem}.png"));
    draw_gantt(BitMapBackend::new(&png, size).into_drawing_area(), g)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_svg_and_png_with_text() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().to_path_buf();
        let fig = Figure {
            title: "test figure".into(),
            x_label: "t (s)".into(),
            y_label: "value".into(),
            panels: vec![Panel { title: "sine".into(), lines: vec![Line { label: "a", points: (0..100).map(|k| (k as f64, (k as f64 / 10.0).sin())).collect() }] }],
            columns: 1,
            log_y: false,
            log_x: false,
        };
        write_figure(&dir, "t", &fig).unwrap();
        let svg = std::fs::read_to_string(dir.join("t.svg")).unwrap();
        assert!(svg.contains("test figure") && svg.contains("<polyline"));
        let png = std::fs::read(dir.join("t.png")).unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }

    #[test]
    fn a_gantt_chart_draws_a_box_per_frame_in_its_row() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().to_path_buf();
        let boxes = vec![
            GanttBox { row: "node 0".into(), start_us: 50.0, end_us: 101.0, label: "080".into(), kind: 0 },
            GanttBox { row: "node 1".into(), start_us: 160.0, end_us: 280.0, label: "181".into(), kind: 1 },
        ];
        write_gantt(&dir, "g", &Gantt { title: "one cycle".into(), boxes, kinds: &["SYNC", "TPDO1"], marks: vec![(800.0, "deadline".into())] }).unwrap();
        let svg = std::fs::read_to_string(dir.join("g.svg")).unwrap();
        assert!(svg.contains("one cycle") && svg.contains("181") && svg.contains("deadline"));
        assert!(svg.matches("<rect").count() >= 3, "two frame boxes and the background");
    }
}
