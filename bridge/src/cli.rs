//! What the three binaries share on the command line: flag groups (`BusArgs`, `DriveArgs`,
//! `TelemetryArgs`, `FaultArgs`, `RealTimeArgs`) that each flattens into its own, and clap value
//! parsers for bounded numbers, so a bad value exits with clap's usage (status 2) naming the flag
//! once; plus the checks that need the flag's name after parsing (`FlagError`).

use std::path::PathBuf;

use nalgebra::Vector6;

use crate::canopen::NodeId;
use crate::faults::FaultSpec;
use crate::transport::BusSpec;

/// A `--bus` value, resolved: `auto` becomes the bus it chose, with why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BusChoice {
    pub spec: BusSpec,
    /// Why `auto` chose this bus (None when the bus was named).
    pub auto: Option<String>,
}

/// clap value parser of `--bus`.
pub fn bus_choice(text: &str) -> Result<BusChoice, String> {
    if text == "auto" {
        let (spec, why) = BusSpec::auto();
        return Ok(BusChoice { spec, auto: Some(why) });
    }
    BusSpec::parse(text).map(|spec| BusChoice { spec, auto: None }).map_err(|e| e.to_string())
}

/// The bus a tool opens.
#[derive(clap::Args, Debug, Clone)]
pub struct BusArgs {
    /// socketcan:<iface>, udp, udp:<group>:<port>, udp-lan[:<group>:<port>] (peers on other
    /// hosts), or auto (socketcan:vcan0 if it exists, else udp).
    #[arg(long, default_value = "auto", value_parser = bus_choice)]
    pub bus: BusChoice,
}

/// clap value parser of `--nodes`: six distinct node ids 1..=127, comma-separated.
pub fn node_ids(text: &str) -> Result<NodeIds, String> {
    let nodes = text
        .split(',')
        .map(|n| n.trim().parse::<u8>().map_err(|_| format!("{n:?} is not a node id")).and_then(|n| NodeId::new(n).map_err(|e| e.to_string())))
        .collect::<Result<Vec<_>, _>>()?;
    if nodes.len() != crate::LEGS {
        return Err(format!("a 6-SPS platform has six drives, got {}", nodes.len()));
    }
    Ok(NodeIds(nodes))
}

/// Six node ids from `--nodes`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeIds(pub Vec<NodeId>);

/// The six drives when no bus configuration file describes them: their node ids and PDO mapping.
#[derive(clap::Args, Debug, Clone)]
pub struct DriveArgs {
    /// Node ids of the six drives, comma-separated.
    #[arg(long, default_value = "1,2,3,4,5,6", value_parser = node_ids)]
    pub nodes: NodeIds,
    /// PDO mapping file (TOML, like protocol/default-mapping.toml); the default mapping when absent.
    #[arg(long)]
    pub mapping: Option<PathBuf>,
}

impl DriveArgs {
    /// The bus of six drives, checked (the mapping carrying the cyclic objects). Errors name the flag.
    pub fn bus(&self) -> Result<(crate::canopen::BusConfig, crate::canopen::PdoMapping), FlagError> {
        use crate::canopen::{BusConfig, PdoMapping};
        let mapping = PdoMapping::load_or_default(self.mapping.as_deref()).map_err(|e| FlagError::new("--mapping", format!("{e}")))?;
        let bus = BusConfig::new(self.nodes.0.clone(), &mapping).map_err(|e| FlagError::new("--nodes", format!("{e}")))?;
        Ok((bus, mapping))
    }
}

/// Per-cycle telemetry over iceoryx2.
#[derive(clap::Args, Debug, Clone)]
pub struct TelemetryArgs {
    /// Telemetry service prefix (default hexapod/<rig name>): the controller publishes on
    /// PREFIX/controller, the emulator on PREFIX/plant.
    #[arg(long, conflicts_with = "no_telemetry")]
    pub telemetry: Option<String>,
    /// Publish no telemetry.
    #[arg(long)]
    pub no_telemetry: bool,
}

impl TelemetryArgs {
    /// The prefix to publish under, or None with --no-telemetry.
    pub fn prefix(&self, rig_name: &str) -> Option<String> {
        (!self.no_telemetry).then(|| self.telemetry.clone().unwrap_or_else(|| crate::telemetry::default_prefix(rig_name)))
    }
}

/// clap value parser of `--faults`.
pub fn fault_spec(text: &str) -> Result<FaultSpec, String> {
    FaultSpec::parse(text).map_err(|e| e.to_string())
}

/// Fault injection into the frames this process sends.
#[derive(clap::Args, Debug, Clone)]
pub struct FaultArgs {
    /// Inject faults into the frames this process sends, e.g. drop=0.01,seed=7 (see docs/faults.md).
    #[arg(long, value_parser = fault_spec)]
    pub faults: Option<FaultSpec>,
}

/// Real-time scheduling of the process's cyclic thread.
#[derive(clap::Args, Debug, Clone)]
pub struct RealTimeArgs {
    /// SCHED_FIFO priority (0: normal scheduling). Default: the controller 80, the emulator 70
    /// (below it), the stall probes one above the controller; in lockstep normal scheduling (no
    /// deadline to meet: real-time priority would only starve the monitors).
    #[arg(long, value_parser = clap::value_parser!(i32).range(0..=99))]
    pub priority: Option<i32>,
    /// Pin the cyclic thread to this CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Keep every CPU from halting while the run lasts (an idle-priority spinner per CPU): in a
    /// VM a halted vCPU waits for the host to wake it (docs/hil-loop.md).
    #[arg(long)]
    pub keep_awake: bool,
}

impl RealTimeArgs {
    /// The SCHED_FIFO priority to ask for (None: normal scheduling), `default` when not given.
    pub fn fifo_priority(&self, default: i32) -> Option<i32> {
        Some(self.priority.unwrap_or(default)).filter(|p| *p > 0)
    }
}

fn number(text: &str) -> Result<f64, String> {
    let v: f64 = text.trim().parse().map_err(|_| format!("{text:?} is not a number"))?;
    if !v.is_finite() {
        return Err(format!("{text} is not a finite number"));
    }
    Ok(v)
}

/// clap value parser: a finite number > 0.
pub fn positive_number(text: &str) -> Result<f64, String> {
    let v = number(text)?;
    check_positive(v)?;
    Ok(v)
}

/// clap value parser: a time in seconds, finite, > 0 and at most `MAX_SECONDS`.
pub fn seconds_value(text: &str) -> Result<f64, String> {
    let v = number(text)?;
    check_seconds(v)?;
    Ok(v)
}

/// clap value parser: seconds, 0 (off) up to a minute (a check before a run, not a run).
pub fn seconds_or_zero(text: &str) -> Result<f64, String> {
    let v = number(text)?;
    if v == 0.0 {
        return Ok(0.0);
    }
    if !(v > 0.0 && v <= 60.0) {
        return Err(format!("0 (off) to 60 s, got {v}"));
    }
    Ok(v)
}

/// clap value parser: a fraction of the period, strictly between 0 and 1.
pub fn fraction_below_one(text: &str) -> Result<f64, String> {
    let v = positive_number(text)?;
    if v >= 1.0 {
        return Err(format!("a fraction of the period below 1, got {v}"));
    }
    Ok(v)
}

/// clap value parser factory: a finite number in `[lo, hi]`, `unit` naming it in the error.
pub fn number_in(lo: f64, hi: f64, unit: &'static str) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |text| {
        let v = number(text)?;
        if (lo..=hi).contains(&v) {
            Ok(v)
        } else {
            Err(format!("between {lo} and {hi}{unit}, got {v}"))
        }
    }
}

/// Control rates the loops accept (Hz).
pub const RATE_RANGE_HZ: (f64, f64) = (1.0, 100_000.0);

/// clap value parser of a control rate (Hz).
pub fn rate_hz(text: &str) -> Result<f64, String> {
    number_in(RATE_RANGE_HZ.0, RATE_RANGE_HZ.1, " Hz")(text)
}

/// Parses six comma-separated numbers ("X,Y,Z,α,β,γ" or "q1,...,q6"); `what` names the flag.
pub fn parse_six(text: &str, what: &str) -> Result<Vector6<f64>, FlagError> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 6 {
        return Err(FlagError::new(what, format!("expected 6 comma-separated numbers, got {} in {text:?}", parts.len())));
    }
    let mut v = Vector6::zeros();
    for (k, p) in parts.iter().enumerate() {
        v[k] = p
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| FlagError::new(what, format!("element {} ({p:?}) is not a finite number", k + 1)))?;
    }
    Ok(v)
}

fn check_positive(v: f64) -> Result<f64, String> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(format!("must be a positive number, got {v}"))
    }
}


/// Longest time any flag accepts (s): a year, beyond any run, and far inside what `Duration`
/// and `Instant` arithmetic can hold.
pub const MAX_SECONDS: f64 = 366.0 * 86_400.0;

fn check_seconds(v: f64) -> Result<f64, String> {
    let v = check_positive(v)?;
    if v > MAX_SECONDS {
        return Err(format!("at most {MAX_SECONDS} s (a year), got {v}"));
    }
    Ok(v)
}


/// A command-line value that is not acceptable: the flag and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{flag}: {reason}")]
pub struct FlagError {
    pub flag: String,
    pub reason: String,
}

impl FlagError {
    pub fn new(flag: &str, reason: String) -> FlagError {
        FlagError { flag: flag.to_string(), reason }
    }
}

/// The tools' top level reports errors as text.
impl From<FlagError> for String {
    fn from(e: FlagError) -> String {
        e.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_and_rates_are_bounded() {
        assert_eq!(seconds_value("1.5"), Ok(1.5));
        assert!(seconds_value("1e300").unwrap_err().contains("a year"));
        for bad in ["inf", "NaN", "0", "-1", "1e300", "x"] {
            assert!(seconds_value(bad).is_err(), "{bad}");
        }
        assert!(rate_hz("1e-300").unwrap_err().contains("between"));
        assert_eq!(rate_hz("250").unwrap(), 250.0);
        assert!(fraction_below_one("1").is_err() && fraction_below_one("0.8").is_ok());
    }

    proptest::proptest! {
        #[test]
        fn parse_six_never_panics(text in ".*") {
            let _ = parse_six(&text, "--pose");
        }

        #[test]
        fn node_ids_never_panic(text in ".*") {
            let _ = node_ids(&text);
        }
    }

    #[test]
    fn parses_six_and_names_bad_elements() {
        assert_eq!(parse_six("1,2,3,4,5,6", "--pose").unwrap()[5], 6.0);
        assert!(parse_six("1,2,3", "--pose").unwrap_err().to_string().contains("expected 6"));
        let e = parse_six("1,2,x,4,5,6", "--q").unwrap_err().to_string();
        assert!(e.contains("--q") && e.contains("element 3"), "{e}");
        assert!(parse_six("1,2,3,4,5,NaN", "--q").is_err());
    }
}

/// The environment variable that makes a binary check its command-line definition
/// (`clap::Command::debug_assert`), parse its arguments with its real parser (every field read,
/// as a run reads them), print what it parsed (`parsed_line`) and exit 0 without running: the
/// tests run every command the docs show this way (`tests/tests/hil/docs_commands.rs`).
pub const PARSE_ONLY_ENV: &str = "HIL_CLI_PARSE_ONLY";

/// Whether `PARSE_ONLY_ENV` is set (to anything but empty or `0`).
pub fn parse_only() -> bool {
    std::env::var_os(PARSE_ONLY_ENV).is_some_and(|v| !v.is_empty() && v != "0")
}

/// The process's command line parsed as `C` (a bad one exits with clap's usage, status 2), after
/// `check` has seen the matches. With `PARSE_ONLY_ENV` set, the definition is checked too
/// (clap's `debug_assert`), the parsed line printed, and None returned: the caller exits 0.
pub fn parse_command_line<C: clap::Parser>(check: impl FnOnce(&clap::ArgMatches)) -> Option<C> {
    let parse_only = parse_only();
    if parse_only {
        C::command().debug_assert();
    }
    let matches = C::command().get_matches();
    check(&matches);
    let cli = C::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    if parse_only {
        println!("{}", parsed_line(&C::command(), &matches));
        return None;
    }
    Some(cli)
}

/// One line naming what a command line parsed to: the subcommand path and every argument given
/// on the command line with its values, e.g. `parsed: controller run --bus=udp --law=ftsm`
/// (positional arguments as `<name>=value`).
pub fn parsed_line(command: &clap::Command, matches: &clap::ArgMatches) -> String {
    fn args(c: &clap::Command, m: &clap::ArgMatches, top: bool, out: &mut String) {
        let mut given: Vec<(String, Vec<String>)> = c
            .get_arguments()
            .filter(|a| (top || !a.is_global_set()) && m.value_source(a.get_id().as_str()) == Some(clap::parser::ValueSource::CommandLine))
            .map(|a| {
                let id = a.get_id().as_str();
                let name = if a.is_positional() { format!("<{id}>") } else { format!("--{}", a.get_long().unwrap_or(id)) };
                // Flags without a value have no raw values to show.
                let values = match m.try_get_raw(id) {
                    Ok(Some(v)) if a.get_action().takes_values() => v.map(|v| v.to_string_lossy().into_owned()).collect(),
                    _ => Vec::new(),
                };
                (name, values)
            })
            .collect();
        given.sort();
        for (name, values) in given {
            out.push(' ');
            out.push_str(&name);
            if !values.is_empty() {
                out.push('=');
                out.push_str(&values.join(","));
            }
        }
        if let Some((name, sub)) = m.subcommand() {
            out.push(' ');
            out.push_str(name);
            if let Some(sc) = c.find_subcommand(name) {
                args(sc, sub, false, out);
            }
        }
    }
    let mut command = command.clone();
    command.build();
    let mut line = format!("parsed: {}", command.get_name());
    args(&command, matches, true, &mut line);
    line
}

/// Writes a file whole or not at all: the text goes to a file of its own beside it first (named
/// by the pid and the clock's nanoseconds, so hosts sharing the directory never pick the same)
/// and is renamed over `path`. A reader polling for the file (a ready file), or a merge after a
/// task that ran twice at once or died mid-write, never sees it torn.
pub fn write_whole(path: &std::path::Path, text: &str) -> std::io::Result<()> {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.subsec_nanos());
    let partial = path.with_extension(format!("partial.{}.{nanos}", std::process::id()));
    std::fs::write(&partial, text).and_then(|()| std::fs::rename(&partial, path)).inspect_err(|_| {
        let _ = std::fs::remove_file(&partial);
    })
}
