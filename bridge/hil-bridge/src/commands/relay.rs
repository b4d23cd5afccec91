//! `hil-bridge relay`: this host's telemetry republished on Zenoh for monitors on other hosts.

use std::time::Duration;

use super::Outcome;

#[derive(clap::Args)]
pub struct Args {
    #[arg(long, default_value = "hexapod/paper")]
    telemetry: String,
    /// Listen for monitors here (default tcp/0.0.0.0:7447 unless --zenoh-connect is given).
    #[arg(long)]
    zenoh_listen: Vec<String>,
    /// Or connect to a monitor or a Zenoh router.
    #[arg(long)]
    zenoh_connect: Vec<String>,
    /// Samples per batch at most.
    #[arg(long, default_value_t = 50)]
    batch: usize,
    /// The longest a sample waits for its batch (ms).
    #[arg(long, default_value_t = 10.0, value_parser = bridge::cli::positive_number)]
    flush_ms: f64,
    /// Stop after this many seconds (default: until a signal).
    #[arg(long, value_parser = bridge::cli::seconds_value)]
    duration: Option<f64>,
}

pub fn main(a: Args) -> Outcome {
    let listen = if a.zenoh_listen.is_empty() && a.zenoh_connect.is_empty() { vec!["tcp/0.0.0.0:7447".to_string()] } else { a.zenoh_listen };
    let opts = hil_remote::RelayOptions {
        prefix: a.telemetry,
        endpoints: hil_remote::Endpoints { listen, connect: a.zenoh_connect },
        batch: a.batch,
        flush_after: Duration::from_secs_f64(a.flush_ms / 1e3),
        duration: a.duration.map(Duration::from_secs_f64),
    };
    eprintln!("relay: {}/{{controller,plant,report}} on {:?}{:?}", opts.prefix, opts.endpoints.listen, opts.endpoints.connect);
    let stop = bridge::signals::stop_flag();
    let out = hil_remote::run_relay(&opts, &stop).map_err(|e| e.to_string())?;
    println!(
        "relay: controller samples {} in {} batches (lost before the relay {}), plant samples {} in {} batches (lost {}), reports {}",
        out.controller.samples, out.controller.batches, out.controller.gaps.lost, out.plant.samples, out.plant.batches, out.plant.gaps.lost, out.reports
    );
    Ok(())
}
