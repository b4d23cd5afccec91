//! `hil-bridge`: bus tools — dump and record traffic, send a frame, compute the bus load.
//! One module per subcommand (`commands/`); this file parses and dispatches.

mod commands;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "hil-bridge", version, about = "CAN tools of the hexapod HIL bridge")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print (and record) bus traffic in candump's log format.
    Dump(commands::dump::Args),
    /// Send one frame, cansend syntax: 123#DEADBEEF, 12345678#00, 123##1AABB (FD), 123#R.
    Send(commands::send::Args),
    /// Subscribe to the controller's and the emulator's telemetry: live status, record, report.
    /// Locally (iceoryx2), or from a relay on another host (--zenoh-connect).
    Monitor(commands::monitor::Args),
    /// Republish this host's telemetry (controller, plant, end-of-run report) on Zenoh keys
    /// <telemetry>/controller, /plant, /report for monitors on other hosts.
    Relay(commands::relay::Args),
    /// Export a monitor record file as CSV (to stdout, or --out FILE).
    Csv(commands::csv::Args),
    /// Write the protocol file `dbc` (cyclic frames with scaling); the emulated drive's EDS is
    /// `plant-emulator eds`.
    Export(commands::export::Args),
    /// Bit times and load of one control cycle of the PDO mapping.
    Busload(commands::busload::Args),
    /// Read or write one object of one node by SDO (expedited or segmented), e.g.
    /// `hil-bridge sdo --bus udp read --node 3 0x1008:0`, `... write --node 3 0x1017:0 250 --type u16`.
    Sdo(commands::sdo::Args),
    /// The control cycle on a modelled bus (exact frame lengths, arbitration), cycle after cycle:
    /// which drives' feedback misses the deadline, bus round trip, bus load.
    BusTimeline(commands::bus_timeline::Args),
}

fn main() -> ExitCode {
    let Some(cli) = bridge::cli::parse_command_line::<Cli>(|_| {}) else { return ExitCode::SUCCESS };
    let result = match cli.command {
        Command::Dump(a) => commands::dump::main(a),
        Command::Send(a) => commands::send::main(a),
        Command::Monitor(a) => commands::monitor::main(a),
        Command::Relay(a) => commands::relay::main(a),
        Command::Csv(a) => commands::csv::main(a),
        Command::Export(a) => commands::export::main(a),
        Command::Busload(a) => commands::busload::main(a),
        Command::Sdo(a) => commands::sdo::main(a),
        Command::BusTimeline(a) => commands::bus_timeline::main(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("hil-bridge: error: {e}");
            ExitCode::FAILURE
        }
    }
}

