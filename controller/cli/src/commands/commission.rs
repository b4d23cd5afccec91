//! `controller commission`: gives six drives out of the box their node ids by LSS (CiA 305),
//! by the serial numbers the bus file names per node; prints the table of legs, serials and
//! node ids. Running it again changes nothing.

use std::path::PathBuf;

use super::Outcome;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    bus: bridge::cli::BusArgs,
    /// Bus configuration file with `serial = ...` in every [node.N] (protocol/bus-commission.toml
    /// is the emulator's `--unconfigured` drives).
    #[arg(long)]
    bus_config: PathBuf,
    /// Configure and activate this bit rate in every drive found (CiA 305's table).
    #[arg(long)]
    bitrate: Option<u32>,
    /// Store the configuration in each drive found (it keeps its node id over a power cycle).
    #[arg(long)]
    store: bool,
    /// How long an LSS or SDO answer may take (ms); every fastscan bit nobody answers costs it.
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u64).range(1..=5000))]
    timeout_ms: u64,
    #[arg(long)]
    json: bool,
}

pub fn main(a: Args) -> Outcome {
    let setup = bridge::bus_file::BusSetup::load(&a.bus_config).map_err(|e| format!("--bus-config: {e}"))?;
    let opts = controller::commission::CommissionOptions {
        bitrate: a.bitrate,
        store: a.store,
        timeout: std::time::Duration::from_millis(a.timeout_ms),
        boot_timeout: setup.boot_timeout.unwrap_or(std::time::Duration::from_secs(5)),
    };
    if let Some(why) = &a.bus.bus.auto {
        eprintln!("controller: {why}");
    }
    let mut transport = a.bus.bus.spec.open().map_err(|e| e.to_string())?;
    let done = controller::commission::commission(transport.as_mut(), &setup, &opts).map_err(|e| e.to_string())?;
    if a.json {
        println!("{}", serde_json::to_string(&done).map_err(|e| e.to_string())?);
    } else {
        print!("{}", controller::commission::describe(&done));
    }
    Ok(())
}
