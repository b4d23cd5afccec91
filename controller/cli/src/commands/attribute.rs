//! `controller attribute`: who held a real-time run that ended early, by the stall probes of the
//! drives' process too (the emulator's `--report-json`). The rule is the library's
//! (`controller::demo_verdict::drives_side`: the drives' probe on their own CPU, judged by
//! `stall_probe::attribute_stop` as the controller's own probes are).

use std::path::PathBuf;

use controller::demo_verdict::{drives_side, DrivesReport};
use controller::summary::RunSummary;

use super::Outcome;

#[derive(clap::Args)]
pub struct Args {
    /// The run's summary (`controller run --json`).
    summary: PathBuf,
    /// The drives' report (`plant-emulator --report-json`).
    #[arg(long)]
    drives: PathBuf,
}

pub fn main(a: Args) -> Outcome {
    let read = |p: &PathBuf| std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()));
    let run: RunSummary = serde_json::from_str(&read(&a.summary)?).map_err(|e| format!("{}: not a run summary: {e}", a.summary.display()))?;
    let drives = DrivesReport::parse(&read(&a.drives)?, &a.drives.display().to_string())?;
    println!("{}", drives_side(&run, &drives).line);
    Ok(())
}
