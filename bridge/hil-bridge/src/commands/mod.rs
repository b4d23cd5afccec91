//! One module per subcommand. Each declares its flags (clap parses and bounds them) and runs;
//! the work is the libraries'. An error is one line for `main` to print (exit status 1).

pub mod bus_timeline;
pub mod busload;
pub mod csv;
pub mod dump;
pub mod export;
pub mod monitor;
pub mod relay;
pub mod sdo;
pub mod send;

/// What a subcommand returns: `Err` is the line `main` prints after `hil-bridge: error: `.
pub type Outcome = Result<(), String>;

/// Opens the bus the flags name, saying first why `auto` chose it.
fn open_bus(bus: &bridge::cli::BusArgs) -> Result<Box<dyn bridge::transport::Transport + Send>, String> {
    if let Some(why) = &bus.bus.auto {
        eprintln!("{why}");
    }
    bus.bus.spec.open().map_err(|e| e.to_string())
}
