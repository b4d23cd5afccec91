//! `controller`: runs the paper's control laws offline (`sim`).

use std::path::PathBuf;
use std::process::ExitCode;

use bridge::Rig;
use bridge::cli::positive;
use clap::{Parser, Subcommand};
use controller::cycle::ControlCycle;
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use controller::sim::{self, SimOptions};
use controller::trajectory::PaperTrajectory;
use serde_json::json;

#[derive(Parser)]
#[command(name = "controller", version, about = "Synchronised FTSM control of the 6-SPS platform")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Offline closed loop at 1 kHz against the simulated plant (the paper's section 4).
    Sim {
        /// ftsm, asstc, pid, or all.
        #[arg(long, default_value = "ftsm")]
        law: String,
        #[arg(long, default_value_t = 6.0)]
        duration: f64,
        /// Control rate (Hz).
        #[arg(long, default_value_t = 1000.0)]
        rate: f64,
        /// Rig file (TOML); the paper's rig when absent.
        #[arg(long)]
        rig: Option<PathBuf>,
        /// Gains file (TOML); Table 2 when absent.
        #[arg(long)]
        gains: Option<PathBuf>,
        /// Feedback reaches the law this many periods late.
        #[arg(long, default_value_t = 0)]
        feedback_delay_cycles: usize,
        /// Do not quantise feedback and forces as the PDOs do.
        #[arg(long)]
        no_quantise: bool,
        /// Blend the trajectory's corners over this many seconds (sharp corners when absent).
        #[arg(long)]
        smooth_corners: Option<f64>,
        /// RK4 step of the plant (s).
        #[arg(long, default_value_t = 1e-4)]
        plant_step: f64,
        /// Table 3 maxima are taken over t >= this (s).
        #[arg(long, default_value_t = 1.0)]
        after: f64,
        #[arg(long)]
        json: bool,
        /// Write plots (SVG and PNG) of errors and forces to this directory.
        #[arg(long)]
        plot: Option<PathBuf>,
    },
}

fn laws_of(spec: &str) -> Result<Vec<LawKind>, String> {
    if spec == "all" {
        Ok(LawKind::ALL.to_vec())
    } else {
        Ok(vec![LawKind::parse(spec)?])
    }
}


fn run(cli: Cli) -> Result<(), String> {
    match cli.command {
        Command::Sim {
            law, duration, rate, rig, gains, feedback_delay_cycles, no_quantise, smooth_corners, plant_step, after, json, plot,
        } => {
            let kinds = laws_of(&law)?;
            let rig = Rig::load_or_paper(rig.as_deref()).map_err(|e| e.to_string())?;
            let gains = Gains::load_or_paper(gains.as_deref()).map_err(|e| e.to_string())?;
            let duration = positive("--duration", duration)?;
            let period = 1.0 / positive("--rate", rate)?;
            let plant_step = positive("--plant-step", plant_step)?;
            if let Some(w) = smooth_corners {
                positive("--smooth-corners", w)?;
            }
            let cycles = (duration / period).round() as u64;
            let options = SimOptions { period_s: period, integrator_step_s: plant_step, feedback_delay_cycles, quantise: !no_quantise };
            let mut results = Vec::new();
            let mut traces = Vec::new();
            for kind in kinds {
                let trajectory = PaperTrajectory::new(smooth_corners);
                let mut cycle = ControlCycle::new(rig.clone(), Law::new(kind, &gains), trajectory, period, after);
                if plot.is_some() {
                    cycle = cycle.with_trace(cycles as usize);
                }
                cycle.check_run(cycles)?;
                sim::run(&mut cycle, options, cycles).map_err(|e| format!("{}: {e}", kind.name()))?;
                let summary = json!({
                    "law": kind.name(),
                    "duration_s": duration,
                    "rate_hz": rate,
                    "cycles": cycles,
                    "after_s": cycle.metrics.after_s,
                    "feedback_delay_cycles": feedback_delay_cycles,
                    "quantised": !no_quantise,
                    "smooth_corners_s": smooth_corners,
                    "max_abs_joint_error_m": cycle.metrics.max_abs_joint_error_m,
                    "max_abs_sync_error": cycle.metrics.max_abs_sync_error,
                    "max_abs_pose_error": cycle.metrics.max_abs_pose_error,
                    "max_abs_force_n": cycle.metrics.max_abs_force_n,
                    "mean_abs_force_step_n": cycle.metrics.mean_abs_force_step_n,
                    "fk_failures": cycle.metrics.fk_failures,
                });
                results.push(summary);
                if plot.is_some() {
                    traces.push((kind, cycle.trace().to_vec()));
                }
            }
            if let Some(dir) = &plot {
                controller::plots::write_run_plots(dir, &traces).map_err(|e| format!("--plot {}: {e}", dir.display()))?;
            }
            if json {
                if results.len() == 1 {
                    println!("{}", results[0]);
                } else {
                    println!("{}", serde_json::Value::Array(results));
                }
            } else {
                print!("{}", controller::report::table3(&results));
                if let Some(dir) = &plot {
                    println!("plots written to {}", dir.display());
                }
            }
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("controller: error: {e}");
            ExitCode::FAILURE
        }
    }
}
