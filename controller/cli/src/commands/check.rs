//! `controller check`: a dry run for the first contact with a rig. Finds the nodes, identifies
//! each, prints its mappings and what the boot would write; uploads only (no SDO download, no
//! NMT command).

use std::path::PathBuf;

use bridge::Rig;

use super::Outcome;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    bus: bridge::cli::BusArgs,
    /// Bus configuration file; the emulator's six drives when absent.
    #[arg(long)]
    bus_config: Option<PathBuf>,
    #[arg(long)]
    rig: Option<PathBuf>,
    /// Seconds to wait for every node's heartbeat or boot-up.
    #[arg(long, default_value_t = 5.0, value_parser = bridge::cli::seconds_value)]
    boot_timeout: f64,
    #[arg(long)]
    json: bool,
}

pub fn main(a: Args) -> Outcome {
    let rig = Rig::load_or_paper(a.rig.as_deref()).map_err(|e| e.to_string())?;
    let setup = match &a.bus_config {
        Some(p) => bridge::bus_file::BusSetup::load(p).map_err(|e| format!("--bus-config: {e}"))?,
        None => bridge::bus_file::BusSetup::linear(bridge::canopen::BusConfig::default_six(), bridge::canopen::PdoMapping::default(), rig.rated_force_n, 100),
    };
    let opts = controller::bus_port::RunOptions { boot_timeout: std::time::Duration::from_secs_f64(a.boot_timeout), ..Default::default() };
    if let Some(why) = &a.bus.bus.auto {
        eprintln!("controller: {why}");
    }
    let mut transport = a.bus.bus.spec.open().map_err(|e| e.to_string())?;
    let drives = controller::boot::survey_as(transport.as_mut(), &setup, &opts, rig.max_force_n, controller::boot::DEFAULT_PERIOD_S).map_err(|e| e.to_string())?;
    if a.json {
        println!("{}", serde_json::to_string(&drives).map_err(|e| e.to_string())?);
    } else {
        print!("{}", controller::boot::describe_survey(&setup, &drives));
    }
    Ok(())
}
