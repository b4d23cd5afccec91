//! `hil-bridge busload`: bit times and load of one control cycle of the PDO mapping.

use bridge::busload;
use bridge::canopen::PdoMapping;

use super::Outcome;

#[derive(clap::Args)]
pub struct Args {
    #[arg(long, default_value_t = 1_000_000.0, value_parser = bridge::cli::positive_number)]
    bitrate: f64,
    /// CAN FD data-phase bit rate (PDOs as FD frames with bit rate switch).
    #[arg(long, value_parser = bridge::cli::positive_number)]
    data_bitrate: Option<f64>,
    /// Control rate (Hz).
    #[arg(long, default_value_t = 1000.0, value_parser = bridge::cli::rate_hz)]
    rate: f64,
    #[arg(long, default_value_t = 6, value_parser = clap::value_parser!(u64).range(1..=127))]
    drives: u64,
    #[arg(long)]
    json: bool,
}

pub fn main(a: Args) -> Outcome {
    let (bitrate, data_bitrate, rate) = (a.bitrate, a.data_bitrate, a.rate);
    let layout = PdoMapping::default().layout().map_err(|e| e.to_string())?;
    let load = busload::cycle_load(&layout, a.drives as usize, bitrate, data_bitrate, rate);
    if a.json {
        println!("{}", serde_json::to_string(&load).map_err(|e| e.to_string())?);
        return Ok(());
    }
    println!(
        "one cycle at {rate} Hz on {:.3} Mbit/s{}:",
        bitrate / 1e6,
        data_bitrate.map(|d| format!(" (FD data phase {:.3} Mbit/s)", d / 1e6)).unwrap_or_default()
    );
    for f in &load.frames {
        println!("  {:>2} x {:<6} {} bytes: {} bits worst case, {} unstuffed", f.count, f.name, f.bytes, f.worst_bits, f.unstuffed_bits);
    }
    println!(
        "cycle: {:.1} µs worst case, {:.1} µs unstuffed, period {:.1} µs: load {:.1} % worst case, {:.1} % unstuffed",
        load.cycle_worst_us, load.cycle_unstuffed_us, load.period_us, load.load_worst_percent, load.load_unstuffed_percent
    );
    if load.fits {
        println!("fits: yes");
    } else {
        println!("WARNING: one cycle does not fit its period. What would fit:");
        for s in &load.suggestions {
            println!("  - {s}");
        }
    }
    Ok(())
}
