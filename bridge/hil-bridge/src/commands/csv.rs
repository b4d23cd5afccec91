//! `hil-bridge csv`: a monitor record file as CSV.

use std::path::PathBuf;

use super::Outcome;

#[derive(clap::Args)]
pub struct Args {
    file: PathBuf,
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn main(a: Args) -> Outcome {
    let file = &a.file;
    let mut f = std::fs::File::open(file).map_err(|e| format!("{}: {e}", file.display()))?;
    let samples = bridge::telemetry::read_records(&mut f).map_err(|e| format!("{}: {e}", file.display()))?;
    match a.out {
        Some(p) => {
            let mut w = std::io::BufWriter::new(std::fs::File::create(&p).map_err(|e| format!("--out {}: {e}", p.display()))?);
            bridge::telemetry::write_csv(&mut w, &samples).map_err(|e| format!("--out: {e}"))?;
        }
        None => bridge::telemetry::write_csv(&mut std::io::stdout().lock(), &samples).map_err(|e| e.to_string())?,
    }
    Ok(())
}
