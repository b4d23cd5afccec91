//! `hil-bridge export`: the protocol's DBC file.

use std::path::PathBuf;

use super::Outcome;

#[derive(clap::Args)]
pub struct Args {
    /// dbc
    what: String,
    /// Output file (stdout when absent).
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn main(a: Args) -> Outcome {
    let text = match a.what.as_str() {
        "dbc" => bridge::files::default_dbc(),
        "eds" => return Err("export eds: the emulated drive's EDS is `plant-emulator eds [--out FILE]`".into()),
        what => return Err(format!("export: unknown file kind {what:?}: expected dbc")),
    };
    match a.out {
        Some(p) => std::fs::write(&p, text).map_err(|e| format!("--out {}: {e}", p.display()))?,
        None => print!("{text}"),
    }
    Ok(())
}
