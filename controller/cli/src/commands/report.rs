//! `controller report`: the Table 3 analogue and latency percentiles of `run --json` or
//! `sim --json` summaries.

use std::path::PathBuf;

use controller::summary::RunSummary;

use super::Outcome;

#[derive(clap::Args)]
pub struct Args {
    /// Summary files (JSON).
    #[arg(required = true)]
    files: Vec<PathBuf>,
}

pub fn main(a: Args) -> Outcome {
    let mut summaries = Vec::new();
    for f in &a.files {
        let text = std::fs::read_to_string(f).map_err(|e| format!("{}: {e}", f.display()))?;
        // One run's summary, or the array `sim --law all --json` prints.
        match serde_json::from_str::<Vec<RunSummary>>(&text) {
            Ok(runs) => summaries.extend(runs),
            Err(_) => summaries.push(serde_json::from_str::<RunSummary>(&text).map_err(|e| format!("{}: not a run summary: {e}", f.display()))?),
        }
    }
    print!("{}", controller::report::table3(&summaries));
    print!("{}", controller::report::latency_table(&summaries));
    Ok(())
}
