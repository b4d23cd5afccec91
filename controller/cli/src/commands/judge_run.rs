//! `controller judge-run`: the demo's decisions on one run, from the run's files
//! (`controller::demo_verdict`): it prints what the run shows and answers by its exit status
//! what the demo does next, so the script only starts processes. `--conclude` gives the demo's
//! own exit status from the steps judged.

use std::path::{Path, PathBuf};

use controller::demo_verdict::{self, DrivesReport, Mode, RunFiles, Step};
use controller::summary::RunSummary;

use super::{usage, Failure, Outcome};

#[derive(clap::Args)]
pub struct Args {
    /// The law's name, for the lines it prints.
    #[arg(long, required_unless_present = "conclude")]
    law: Option<String>,
    /// The run's summary (`controller run --json`); missing or empty: the run failed with nothing
    /// to judge (exit 4).
    #[arg(long, required_unless_present = "conclude")]
    summary: Option<PathBuf>,
    /// The controller's exit status.
    #[arg(long, required_unless_present = "conclude", allow_hyphen_values = true)]
    status: Option<i32>,
    /// The controller's stderr (host check, warnings, the slowest cycle).
    #[arg(long)]
    controller_log: Option<PathBuf>,
    /// The drives' report (`plant-emulator --report-json`; real time only).
    #[arg(long)]
    drives: Option<PathBuf>,
    /// The emulator's stderr (its stamp lag and stall probes).
    #[arg(long)]
    emulator_log: Option<PathBuf>,
    /// The bus the runs use (for the fallback's line).
    #[arg(long, default_value = "auto")]
    bus: String,
    /// The demo's --strict: no fallback, any early end fails.
    #[arg(long)]
    strict: bool,
    /// The demo was asked for lockstep: no fallback, an early end fails.
    #[arg(long)]
    lockstep: bool,
    /// This run is the lockstep fallback after a host-attributed stop.
    #[arg(long, conflicts_with_all = ["strict", "lockstep", "drives"])]
    fallback: bool,
    /// Append the step's judgement to this file (one JSON line), for --conclude.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Instead of judging a run: the demo's exit status from the steps recorded in this file
    /// (0: the product behaved as designed in every step; 1 otherwise), with its last line.
    #[arg(long, conflicts_with_all = ["law", "summary", "status", "fallback", "record"])]
    conclude: Option<PathBuf>,
}

/// A file's text; absent when it does not exist or is empty (a step that wrote nothing).
fn optional_text(path: Option<&Path>, flag: &str) -> Result<Option<String>, Failure> {
    let Some(path) = path else { return Ok(None) };
    match std::fs::read_to_string(path) {
        Ok(t) if t.trim().is_empty() => Ok(None),
        Ok(t) => Ok(Some(t)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(usage(flag, format!("{}: {e}", path.display()))),
    }
}

/// Runs the command and exits with its answer: `Next::exit_code` (or the demo's with
/// --conclude); a bad file or flag is a usage error (exit 2) naming the flag.
pub fn main(a: Args) -> Outcome {
    let code = judge(a)?;
    std::process::exit(i32::from(code))
}

fn judge(a: Args) -> Result<u8, Failure> {
    if let Some(file) = &a.conclude {
        let text = std::fs::read_to_string(file).map_err(|e| usage("--conclude", format!("{}: {e}", file.display())))?;
        let steps = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
            .map(|(i, l)| serde_json::from_str::<Step>(l).map_err(|e| usage("--conclude", format!("{} line {}: not a judged step: {e}", file.display(), i + 1))))
            .collect::<Result<Vec<_>, _>>()?;
        println!("{}", demo_verdict::conclusion(&steps));
        return Ok(demo_verdict::exit_status(&steps));
    }
    let (Some(law), Some(summary_path), Some(status)) = (a.law.as_deref(), a.summary.as_deref(), a.status) else {
        return Err(usage("--law, --summary, --status", "all three are needed to judge a run"));
    };
    let summary = match optional_text(Some(summary_path), "--summary")? {
        Some(t) => Some(serde_json::from_str::<RunSummary>(&t).map_err(|e| usage("--summary", format!("{}: not a run summary: {e}", summary_path.display())))?),
        None => None,
    };
    let drives = match optional_text(a.drives.as_deref(), "--drives")? {
        Some(t) => Some(DrivesReport::parse(&t, &a.drives.as_deref().unwrap().display().to_string()).map_err(|e| usage("--drives", e))?),
        None => None,
    };
    let controller_log = optional_text(a.controller_log.as_deref(), "--controller-log")?.unwrap_or_default();
    let emulator_log = optional_text(a.emulator_log.as_deref(), "--emulator-log")?.unwrap_or_default();
    let judgement = if a.fallback {
        demo_verdict::judge_fallback(law, summary.as_ref(), status, &controller_log)
    } else {
        let files = RunFiles { law, summary: summary.as_ref(), status, drives: drives.as_ref(), controller_log: &controller_log, emulator_log: &emulator_log };
        demo_verdict::judge_run(&files, Mode { strict: a.strict, lockstep: a.lockstep }, &a.bus)
    };
    for line in &judgement.lines {
        println!("{line}");
    }
    if let Some(record) = &a.record {
        use std::io::Write;
        let step = Step { law: law.to_string(), fallback: a.fallback, next: judgement.next };
        let line = serde_json::to_string(&step).map_err(|e| e.to_string())?;
        let mut f = std::fs::OpenOptions::new().create(true).append(true).open(record).map_err(|e| usage("--record", format!("{}: {e}", record.display())))?;
        writeln!(f, "{line}").map_err(|e| usage("--record", format!("{}: {e}", record.display())))?;
    }
    Ok(judgement.next.exit_code())
}
