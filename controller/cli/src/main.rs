//! `controller`: the paper's control laws offline (`sim`, `sweep`) and on a bus against real or
//! emulated CiA 402 drives (`run`, `check`), and the tools around them (`report`, `loop-bench`).
//! One module per subcommand (`commands/`); the work is the library's.

mod commands;

use std::process::ExitCode;

use clap::{CommandFactory, Parser, Subcommand};
use commands::Failure;

#[derive(Parser)]
#[command(name = "controller", version, about = "Synchronised FTSM control of the 6-SPS platform")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Who held a real-time run that ended early, by the drives' stall probes too (their
    /// `--report-json`): one line, "drives' side: host: …" when they make it the host's.
    Attribute(commands::attribute::Args),
    /// The controller's timing loop alone (absolute sleeps + the law), no bus: what the OS gives it.
    LoopBench(commands::loop_bench::Args),
    /// Print the Table 3 analogue and latency percentiles of `run --json` or `sim --json` summaries.
    Report(commands::report::Args),
    /// The 1 kHz loop on a bus against six CiA 402 drives (emulated or real).
    Run(Box<commands::run::Args>),
    /// A dry run for the first contact with a rig: find the nodes, identify each, print its
    /// mappings and what the boot would write. Reads only: no SDO download, no NMT command.
    Check(commands::check::Args),
    /// The demo's decisions on one run from its files (scripts/demo.sh): what the run shows, and
    /// by the exit status what comes next — 0 its Table 3 stands, 1 the demo fails (Table 3
    /// still printed), 3 a host-attributed safe stop: run it again in lockstep, 4 nothing to
    /// judge (the demo stops); `--conclude` the demo's own exit status.
    JudgeRun(commands::judge_run::Args),
    /// Give drives out of the box their node ids by LSS (CiA 305), by the serial numbers the bus
    /// file names per node; a second run changes nothing.
    Commission(commands::commission::Args),
    /// Offline closed loop at 1 kHz against the simulated plant (the paper's section 4).
    Sim(Box<commands::sim::Args>),
    /// The offline loop over a grid: laws × feedback delays × plant mass scales, on all cores.
    Sweep(commands::sweep::Args),
    /// Many offline runs over an uncertain plant (a campaign file's distributions), on all
    /// cores: one row per law and run in DIR/runs.csv; `sim --campaign DIR --run K` replays one.
    Campaign(commands::campaign::Args),
}

fn main() -> ExitCode {
    let Some(cli) = bridge::cli::parse_command_line::<Cli>(|_| {}) else { return ExitCode::SUCCESS };
    let (name, result) = match cli.command {
        Command::Attribute(a) => ("attribute", commands::attribute::main(a)),
        Command::LoopBench(a) => ("loop-bench", commands::loop_bench::main(a)),
        Command::Report(a) => ("report", commands::report::main(a)),
        Command::Run(a) => ("run", commands::run::main(*a)),
        Command::Check(a) => ("check", commands::check::main(a)),
        Command::Commission(a) => ("commission", commands::commission::main(a)),
        Command::JudgeRun(a) => ("judge-run", commands::judge_run::main(a)),
        Command::Sim(a) => ("sim", commands::sim::main(*a)),
        Command::Sweep(a) => ("sweep", commands::sweep::main(a)),
        Command::Campaign(a) => ("campaign", commands::campaign::main(a)),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        // As clap reports its own: the subcommand's usage, exit status 2.
        Err(Failure::Usage(message)) => {
            let mut cli = Cli::command();
            cli.build();
            let sub = cli.find_subcommand_mut(name).expect("the subcommand parsed");
            sub.error(clap::error::ErrorKind::ValueValidation, message).exit()
        }
        Err(Failure::Run(message)) => {
            eprintln!("controller: error: {message}");
            ExitCode::FAILURE
        }
    }
}

