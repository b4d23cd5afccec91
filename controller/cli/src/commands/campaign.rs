//! `controller campaign`: many offline runs over an uncertain plant on all cores, one row per
//! (law, run) in `DIR/runs.csv` and `DIR/report.html`; `controller sim --campaign DIR --run K`
//! replays run K.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use bridge::Rig;
use controller::campaign::{self, Campaign, CampaignRow};
use controller::campaign_report;
use controller::gains::Gains;
use controller::laws::LawKind;
use rayon::prelude::*;

use super::Outcome;

#[derive(clap::Args)]
pub struct Args {
    /// The campaign file (TOML: laws, duration, runs, seed, an actuator, [parameters],
    /// [tolerance]); with --report-only, DIR/campaign.json's when absent.
    #[arg(long, required_unless_present = "report_only")]
    spec: Option<PathBuf>,
    /// Runs (each law runs each): the file's when absent.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    runs: Option<u64>,
    /// The seed of every draw: the file's when absent.
    #[arg(long)]
    seed: Option<u64>,
    /// Each run's length (s): the file's when absent.
    #[arg(long, value_parser = bridge::cli::seconds_value)]
    duration: Option<f64>,
    /// Where runs.csv and campaign.json (what replays a run) go; made if missing.
    #[arg(long)]
    out: PathBuf,
    /// Worker threads (all cores when absent).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1024))]
    jobs: Option<u64>,
    /// Run only runs FIRST..FIRST+COUNT, their rows to DIR/rows/FIRST.csv: one task of a
    /// campaign spread over machines (scripts/campaign-hq.py).
    #[arg(long, value_name = "FIRST:COUNT", value_parser = chunk, conflicts_with = "merge")]
    chunk: Option<(u64, u64)>,
    /// Merge DIR/rows/*.csv into DIR/runs.csv, running nothing: every run exactly once (a rerun
    /// task's equal rows are dropped; a gap or a conflicting duplicate is refused).
    #[arg(long)]
    merge: bool,
    /// Write DIR/report.html again from DIR/runs.csv (with other --tolerance bounds), running
    /// nothing.
    #[arg(long, conflicts_with_all = ["merge", "chunk", "runs", "seed", "duration", "jobs"])]
    report_only: bool,
    /// A bound a run must keep to count as inside the tolerance, e.g. max_joint_error_m=0.005
    /// (repeatable; over the file's [tolerance] entry of that metric).
    #[arg(long, value_name = "METRIC=BOUND", value_parser = tolerance_entry)]
    tolerance: Vec<(String, f64)>,
    /// Where the runs go: this machine's cores (local) or HyperQueue tasks of --hq-chunk runs
    /// each and a merge task after them (scripts/campaign-hq.py, run by --python).
    #[arg(long, value_enum, default_value = "local", conflicts_with_all = ["chunk", "merge", "report_only", "jobs"])]
    engine: Engine,
    /// With --engine hyperqueue: a running server's directory (its workers run the tasks; DIR and
    /// this binary at the same path on each); else a server and --hq-workers local workers.
    #[arg(long, value_name = "DIR")]
    hq_server: Option<PathBuf>,
    /// With --engine hyperqueue and no --hq-server: local workers of one core each (2).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1024), conflicts_with = "hq_server")]
    hq_workers: Option<u64>,
    /// With --engine hyperqueue: runs per task (25).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    hq_chunk: Option<u64>,
    /// With --engine hyperqueue: the Python that has HyperQueue's API, `pip install hyperqueue`
    /// (python3).
    #[arg(long)]
    python: Option<PathBuf>,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Engine {
    Local,
    Hyperqueue,
}

/// The HyperQueue driver, carried in the binary so that `--engine hyperqueue` needs nothing of
/// the source tree: written beside the campaign and run by `--python`.
const CAMPAIGN_HQ_PY: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/../../scripts/campaign-hq.py"));
const HQ_RUN_PY: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/../../scripts/hq_run.py"));

/// `--engine hyperqueue`: the campaign as HyperQueue tasks, this binary running each.
fn on_hyperqueue(a: &Args) -> Outcome {
    let spec = a.spec.as_ref().ok_or_else(|| "--engine hyperqueue: --spec is needed".to_string())?;
    let python_path = a.python.clone().unwrap_or_else(|| PathBuf::from("python3"));
    let python = python_path.display().to_string();
    let probe = std::process::Command::new(&python_path).args(["-c", "import hyperqueue"]).output().map_err(|e| format!("--python {python}: {e}"))?;
    if !probe.status.success() {
        return Err(format!("--engine hyperqueue: {python} cannot import hyperqueue (pip install hyperqueue, or --python a venv that has it): {}", String::from_utf8_lossy(&probe.stderr).trim()).into());
    }
    let driver = a.out.join("hq-driver");
    std::fs::create_dir_all(&driver).map_err(|e| format!("--out {}: {e}", a.out.display()))?;
    write(&driver.join("campaign-hq.py"), CAMPAIGN_HQ_PY)?;
    write(&driver.join("hq_run.py"), HQ_RUN_PY)?;
    let me = std::env::current_exe().map_err(|e| format!("this binary's path: {e}"))?;
    let mut command = std::process::Command::new(&python_path);
    command.arg(driver.join("campaign-hq.py")).arg("--controller").arg(&me).arg("--out").arg(&a.out).arg("--chunk").arg(a.hq_chunk.unwrap_or(25).to_string());
    match &a.hq_server {
        Some(dir) => command.arg("--server-dir").arg(dir),
        None => command.arg("--workers").arg(a.hq_workers.unwrap_or(2).to_string()),
    };
    command.arg("--").arg("--spec").arg(spec);
    let optional = [("--runs", a.runs.map(|v| v.to_string())), ("--seed", a.seed.map(|v| v.to_string())), ("--duration", a.duration.map(|v| v.to_string()))];
    for (flag, value) in optional.iter().filter_map(|(f, v)| v.as_ref().map(|v| (f, v))) {
        command.arg(flag).arg(value);
    }
    for (name, bound) in &a.tolerance {
        command.arg(format!("--tolerance={name}={bound}"));
    }
    let status = command.status().map_err(|e| format!("--python {python}: {e}"))?;
    match status.success() {
        true => Ok(()),
        false => Err(format!("--engine hyperqueue: the campaign's job failed ({status}); its tasks' output is in {}", a.out.join("rows").display()).into()),
    }
}

fn tolerance_entry(text: &str) -> Result<(String, f64), String> {
    let (name, bound) = text.split_once('=').ok_or("METRIC=BOUND, e.g. max_joint_error_m=0.005")?;
    let bound = bridge::cli::positive_number(bound)?;
    campaign::tolerance_bounds([(name, bound)], "--tolerance")?;
    Ok((name.to_string(), bound))
}

fn chunk(text: &str) -> Result<(u64, u64), String> {
    let (first, count) = text.split_once(':').ok_or("FIRST:COUNT, e.g. 0:50")?;
    let n = |s: &str, what: &str| s.parse::<u64>().map_err(|e| format!("{what} {s:?}: {e}"));
    Ok((n(first, "FIRST")?, n(count, "COUNT")?.max(1)))
}

/// What a campaign's directory keeps to replay any run: the file as given, its runs and seed.
#[derive(serde::Serialize, serde::Deserialize)]
struct Stored {
    spec_file: String,
    spec: String,
    runs: u64,
    seed: u64,
    duration_s: f64,
}

/// Loads a campaign, the flags over the file's runs, seed and duration, every draw checked.
fn load(file: &str, text: &str, runs: Option<u64>, seed: Option<u64>, duration_s: Option<f64>) -> Result<Campaign, String> {
    let c = Campaign::from_toml_str(text, file)?;
    let c = Campaign { runs: runs.unwrap_or(c.runs), seed: seed.unwrap_or(c.seed), duration_s: duration_s.unwrap_or(c.duration_s), ..c };
    c.check_draws(file)?;
    Ok(c)
}

pub fn main(a: Args) -> Outcome {
    if a.engine == Engine::Hyperqueue {
        return on_hyperqueue(&a);
    }
    let engine_flag = [(a.hq_server.is_some(), "--hq-server"), (a.hq_workers.is_some(), "--hq-workers"), (a.hq_chunk.is_some(), "--hq-chunk"), (a.python.is_some(), "--python")].into_iter().find(|(given, _)| *given);
    if let Some((_, flag)) = engine_flag {
        return Err(format!("{flag} is for --engine hyperqueue (this campaign runs on this machine's cores)").into());
    }
    let (file, text, c) = match &a.spec {
        Some(spec) => {
            let file = spec.display().to_string();
            let text = std::fs::read_to_string(spec).map_err(|e| format!("--spec {file}: {e}"))?;
            let c = load(&file, &text, a.runs, a.seed, a.duration)?;
            (file, text, c)
        }
        None => {
            let stored = stored(&a.out)?;
            let c = load(&stored.spec_file, &stored.spec, Some(stored.runs), Some(stored.seed), Some(stored.duration_s))?;
            (stored.spec_file, stored.spec, c)
        }
    };
    let extra: Vec<(&str, f64)> = a.tolerance.iter().map(|(n, b)| (n.as_str(), *b)).collect();
    let tolerance = campaign::tolerance_bounds(c.tolerance.iter().map(|(m, b)| (m.name(), *b)).chain(extra), "--tolerance")?;
    let c = Campaign { tolerance, ..c };
    if a.report_only {
        let runs_csv = a.out.join("runs.csv");
        let text = std::fs::read_to_string(&runs_csv).map_err(|e| format!("--report-only {}: {e}", runs_csv.display()))?;
        let rows = campaign::rows_from_csv(&c, &text, &runs_csv.display().to_string())?;
        return report(&c, &rows, &file, &a.out);
    }
    if a.merge {
        return merge(&c, &file, &a.out);
    }
    let (rig, gains) = (Rig::paper(), Gains::paper());
    campaign::check_laws(&c, &rig, &gains)?;
    std::fs::create_dir_all(a.out.join("rows")).map_err(|e| format!("--out {}: {e}", a.out.display()))?;
    let stored = Stored { spec_file: file.clone(), spec: text, runs: c.runs, seed: c.seed, duration_s: c.duration_s };
    write(&a.out.join("campaign.json"), &serde_json::to_string_pretty(&stored).map_err(|e| e.to_string())?)?;
    let runs = match a.chunk {
        Some((first, _)) if first >= c.runs => return Err(format!("--chunk {first}: the campaign has runs 0..{}", c.runs - 1).into()),
        Some((first, count)) => first..(first + count).min(c.runs),
        None => 0..c.runs,
    };
    let tasks: Vec<(u64, LawKind)> = runs.clone().flat_map(|run| c.laws.iter().map(move |&law| (run, law))).collect();
    let done = AtomicU64::new(0);
    let start = Instant::now();
    let finished = std::sync::atomic::AtomicBool::new(false);
    let rows = std::thread::scope(|scope| {
        let progress = scope.spawn(|| {
            while !finished.load(Ordering::Relaxed) {
                std::thread::park_timeout(Duration::from_secs(1));
                eprintln!("{}", progress_line(done.load(Ordering::Relaxed), tasks.len() as u64, start.elapsed()));
            }
        });
        let work = || tasks.par_iter().map(|&(run, law)| campaign::run_one(&c, &rig, &gains, law, run).inspect(|_| { done.fetch_add(1, Ordering::Relaxed); })).collect::<Result<Vec<CampaignRow>, String>>();
        let rows = match a.jobs {
            Some(n) => rayon::ThreadPoolBuilder::new().num_threads(n as usize).build().map_err(|e| format!("--jobs: {e}")).and_then(|p| p.install(work)),
            None => work(),
        };
        finished.store(true, Ordering::Relaxed);
        progress.thread().unpark();
        rows
    })?;
    let elapsed = start.elapsed().as_secs_f64();
    let written = match a.chunk {
        Some(_) => a.out.join("rows").join(format!("{}.csv", runs.start)),
        None => a.out.join("runs.csv"),
    };
    write(&written, &campaign::csv(&c, &rows))?;
    let stopped = rows.iter().filter(|r| !r.stop_reason.is_empty()).count();
    println!("campaign: {} runs of {} ({} rows) in {elapsed:.1} s, {:.1} rows/s on {} threads; {stopped} stopped early; {}", runs.end - runs.start, c.laws.iter().map(|l| l.name()).collect::<Vec<_>>().join(", "), rows.len(), rows.len() as f64 / elapsed, rayon::current_num_threads().min(a.jobs.unwrap_or(u64::MAX) as usize), written.display());
    match a.chunk {
        // A chunk's rows are a part: the merge writes the report.
        Some(_) => Ok(()),
        None => report(&c, &rows, &file, &a.out),
    }
}

/// DIR/report.html from the rows, and a line per law on the console.
fn report(c: &Campaign, rows: &[CampaignRow], file: &str, dir: &Path) -> Outcome {
    let page = campaign_report::render(c, rows, file, &dir.display().to_string())?;
    let path = dir.join("report.html");
    write(&path, &page)?;
    println!("campaign: inside the tolerance = {}", campaign_report::tolerance_words(c));
    for line in campaign_report::summary_lines(c, rows) {
        println!("campaign: {line}");
    }
    println!("campaign: {}", path.display());
    Ok(())
}

/// `--merge`: DIR/rows/*.csv into DIR/runs.csv, and its report.
fn merge(c: &Campaign, file: &str, dir: &Path) -> Outcome {
    let rows_dir = dir.join("rows");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&rows_dir).map_err(|e| format!("--merge {}: {e}", rows_dir.display()))?.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.extension().is_some_and(|x| x == "csv")).collect();
    files.sort();
    let texts = files.iter().map(|f| std::fs::read_to_string(f).map(|t| (f.display().to_string(), t)).map_err(|e| format!("--merge {}: {e}", f.display()))).collect::<Result<Vec<_>, _>>()?;
    let merged = campaign::merge(c, &texts).map_err(|e| format!("--merge {e}"))?;
    write(&dir.join("runs.csv"), &merged)?;
    println!("campaign: merged {} files into {} ({} rows)", files.len(), dir.join("runs.csv").display(), merged.lines().count() - 1);
    let rows = campaign::rows_from_csv(c, &merged, &dir.join("runs.csv").display().to_string())?;
    report(c, &rows, file, dir)
}

fn stored(dir: &Path) -> Result<Stored, String> {
    let path = dir.join("campaign.json");
    serde_json::from_str(&std::fs::read_to_string(&path).map_err(|e| format!("--campaign {}: {e}", path.display()))?).map_err(|e| format!("--campaign {}: {e}", path.display()))
}

fn progress_line(done: u64, total: u64, elapsed: Duration) -> String {
    let rate = done as f64 / elapsed.as_secs_f64().max(1e-9);
    let left = if done > 0 { format!("{:.0} s left", (total - done) as f64 / rate) } else { "time left unknown".into() };
    format!("campaign: {done}/{total} rows, {rate:.1} rows/s, {left}")
}

/// Whole or not at all (`write_whole`): a task run twice at once (its worker lost, the task rerun
/// elsewhere) or killed mid-write never leaves a torn file for the merge.
fn write(path: &Path, text: &str) -> Result<(), String> {
    bridge::cli::write_whole(path, text).map_err(|e| format!("{}: {e}", path.display()))
}

/// `controller sim --campaign DIR --run K`: run K again, its rows printed as runs.csv has them
/// (header first), each of the campaign's laws or `laws` only.
pub fn replay(dir: &Path, run: u64, laws: Option<&[LawKind]>) -> Outcome {
    let stored = stored(dir)?;
    let c = load(&stored.spec_file, &stored.spec, Some(stored.runs), Some(stored.seed), Some(stored.duration_s))?;
    if run >= c.runs {
        return Err(format!("--run {run}: the campaign has runs 0..{}", c.runs - 1).into());
    }
    let (rig, gains) = (Rig::paper(), Gains::paper());
    campaign::check_laws(&c, &rig, &gains)?;
    let laws: Vec<LawKind> = c.laws.iter().copied().filter(|l| laws.is_none_or(|only| only.contains(l))).collect();
    let rows = laws.iter().map(|&law| campaign::run_one(&c, &rig, &gains, law, run)).collect::<Result<Vec<_>, _>>()?;
    eprintln!("campaign {}: run {run}: {}", dir.display(), campaign::describe_draw(&c, run));
    print!("{}", campaign::csv(&c, &rows));
    Ok(())
}
