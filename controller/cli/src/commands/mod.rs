//! One module per subcommand. Each declares its flags (clap parses and bounds them, so a bad
//! value exits 2 with clap's usage), assembles its run from the library, and prints.

pub mod attribute;
pub mod check;
pub mod commission;
pub mod judge_run;
pub mod live_view;
pub mod loop_bench;
pub mod report;
pub mod run;
pub mod sim;
pub mod sweep;
pub mod campaign;

use bridge::cli::FlagError;
use controller::laws::LawKind;

/// Why a subcommand failed.
#[derive(Debug)]
pub enum Failure {
    /// A flag's value or a combination of flags that clap could not judge alone: reported as
    /// clap reports its own (usage, exit status 2).
    Usage(String),
    /// The run itself failed, or ended early in the safe state (exit status 1).
    Run(String),
}

impl From<FlagError> for Failure {
    fn from(e: FlagError) -> Failure {
        Failure::Usage(e.to_string())
    }
}

impl From<String> for Failure {
    fn from(e: String) -> Failure {
        Failure::Run(e)
    }
}

pub type Outcome = Result<(), Failure>;

/// A usage error as a `Failure`, from the flag and why.
pub fn usage(flag: &str, reason: impl std::fmt::Display) -> Failure {
    Failure::Usage(format!("{flag}: {reason}"))
}

/// clap value parser of `--law`: one law.
pub fn law(text: &str) -> Result<LawKind, String> {
    LawKind::parse(text).map_err(|e| e.to_string())
}

/// clap value parser of a law or `all`.
pub fn laws_or_all(text: &str) -> Result<Laws, String> {
    if text == "all" {
        Ok(Laws(LawKind::ALL.to_vec()))
    } else {
        text.split(',').map(|l| law(l.trim())).collect::<Result<Vec<_>, _>>().map(Laws)
    }
}

/// Laws from `--law all`, `--law ftsm` or `--laws ftsm,pid`.
#[derive(Debug, Clone, PartialEq)]
pub struct Laws(pub Vec<LawKind>);

/// What a run writes besides its summary, and the Table 3 window (`sim` and `run` alike).
#[derive(clap::Args)]
pub struct OutputArgs {
    /// Table 3 maxima are taken over t >= this (s).
    #[arg(long, default_value_t = 1.0)]
    pub after: f64,
    /// Print the run summary as JSON (one line) instead of the tables.
    #[arg(long)]
    pub json: bool,
    /// Write plots (SVG and PNG) of errors and forces to this directory.
    #[arg(long)]
    pub plot: Option<std::path::PathBuf>,
    /// Record every cycle (measured q, q̇, references, errors, forces) to this CSV file (one law only).
    #[arg(long)]
    pub trace: Option<std::path::PathBuf>,
    /// Record the run as MCAP for Foxglove, Lichtblick or PlotJuggler: each cycle on
    /// `/controller`, the summary as metadata and `summary.json` (one law only).
    #[arg(long)]
    pub mcap: Option<std::path::PathBuf>,
    /// Serve the run's channels live over Foxglove's WebSocket protocol (Foxglove, Lichtblick:
    /// Open connection → Foxglove WebSocket) on this address (default 127.0.0.1:8765; a wider
    /// one is announced with a warning). The server offers no services: viewing only.
    #[arg(long, num_args = 0..=1, default_missing_value = hil_report::live::DEFAULT_ADDR, value_name = "ADDR")]
    pub live: Option<String>,
    /// With --live: wait up to this many seconds for a viewer to subscribe to /controller
    /// before the run starts.
    #[arg(long, value_parser = bridge::cli::seconds_value, value_name = "SECONDS")]
    pub live_wait: Option<f64>,
}

impl OutputArgs {
    /// `--live`'s address, checked (`--live-wait` needs it).
    pub fn live_addr(&self) -> Result<Option<std::net::SocketAddr>, String> {
        if self.live_wait.is_some() && self.live.is_none() {
            return Err(FlagError::new("--live-wait", "needs --live".into()).to_string());
        }
        self.live.as_deref().map(hil_report::live::parse_addr).transpose().map_err(|e| e.to_string())
    }

    /// The first flag given that keeps every cycle's record, if any.
    pub fn recording_flag(&self) -> Option<&'static str> {
        [("--plot", self.plot.is_some()), ("--trace", self.trace.is_some()), ("--mcap", self.mcap.is_some()), ("--live", self.live.is_some())].into_iter().find(|(_, given)| *given).map(|(flag, _)| flag)
    }
}

/// Bytes a per-cycle record (trace, plots, report) may take in memory.
const MAX_RECORD_BYTES: u64 = 8 << 30;

/// Refuses a run whose per-cycle record of `bytes_per_cycle` would not fit in memory.
pub fn check_record_memory(flag: &str, cycles: u64, bytes_per_cycle: usize) -> Result<(), FlagError> {
    let need = cycles.saturating_mul(bytes_per_cycle as u64);
    if need > MAX_RECORD_BYTES {
        return Err(FlagError::new(flag, format!("recording {cycles} cycles needs {:.1} GiB (at most {} GiB); shorten --duration", need as f64 / (1u64 << 30) as f64, MAX_RECORD_BYTES >> 30)));
    }
    Ok(())
}

/// Longest modelled node latency (µs): a second.
pub const MAX_MODELLED_LATENCY_US: f64 = 1e6;

/// clap value parser of a modelled latency in µs (0 to a second).
pub fn latency_us(text: &str) -> Result<f64, String> {
    bridge::cli::number_in(0.0, MAX_MODELLED_LATENCY_US, " µs")(text)
}
