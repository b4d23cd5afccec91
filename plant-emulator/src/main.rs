//! `plant-emulator`: the rig engineer's calculator for the platform model (statics, ik, fk).

use std::path::PathBuf;
use std::process::ExitCode;

use bridge::cli::parse_six;
use bridge::kinematics;
use bridge::Rig;
use clap::{Parser, Subcommand};
use plant_emulator::PlatformDynamics;
use serde_json::json;

#[derive(Parser)]
#[command(name = "plant-emulator", version, about = "Emulated 6-SPS Stewart platform: model calculations")]
struct Cli {
    /// Rig file (TOML); the paper's rig when absent.
    #[arg(long, global = true)]
    rig: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The six leg forces that hold the platform still at a pose (actuator sizing).
    Statics {
        /// X,Y,Z,α,β,γ in m and rad.
        #[arg(long, allow_hyphen_values = true)]
        pose: String,
        #[arg(long)]
        json: bool,
    },
    /// Leg lengths, strokes and the Jacobian's condition number at a pose.
    Ik {
        #[arg(long, allow_hyphen_values = true)]
        pose: String,
        #[arg(long)]
        json: bool,
    },
    /// The pose for six strokes q = l − L0 (m).
    Fk {
        #[arg(long, allow_hyphen_values = true)]
        q: String,
        /// Starting guess for Newton–Raphson (the rig's home pose by default).
        #[arg(long, allow_hyphen_values = true)]
        guess: Option<String>,
        #[arg(long)]
        json: bool,
    },
}

fn fmt6(v: &nalgebra::Vector6<f64>, digits: usize) -> String {
    v.iter().map(|x| format!("{x:.digits$}")).collect::<Vec<_>>().join(", ")
}

fn check_reach(rig: &Rig, strokes: &nalgebra::Vector6<f64>) -> Result<(), String> {
    for (i, q) in strokes.iter().enumerate() {
        if *q < rig.stroke_min_m || *q > rig.stroke_max_m {
            return Err(format!(
                "out of reach: leg {} stroke {q:.4} m is outside [{}, {}] m",
                i + 1,
                rig.stroke_min_m,
                rig.stroke_max_m
            ));
        }
    }
    Ok(())
}

/// Inverse kinematics of a pose that must be inside the strokes and away from singularity.
fn reachable_legs(rig: &Rig, pose: &nalgebra::Vector6<f64>) -> Result<(kinematics::LegGeometry, f64), String> {
    let legs = kinematics::inverse_kinematics(rig, pose).map_err(|e| e.to_string())?;
    check_reach(rig, &legs.strokes)?;
    let cond = kinematics::condition_number(&kinematics::jacobian_from_geometry(&legs, pose));
    if cond > kinematics::SINGULAR_CONDITION {
        return Err(format!("singular pose: Jacobian condition number {cond:.3e}"));
    }
    Ok((legs, cond))
}

fn run(cli: Cli) -> Result<(), String> {
    let rig = Rig::load_or_paper(cli.rig.as_deref()).map_err(|e| e.to_string())?;
    match cli.command {
        Command::Statics { pose, json } => {
            let pose = parse_six(&pose, "--pose")?;
            let (_, cond) = reachable_legs(&rig, &pose)?;
            let forces = PlatformDynamics::new(rig.clone()).holding_forces(&pose).map_err(|e| e.to_string())?;
            if json {
                println!("{}", json!({ "pose": pose.as_slice(), "forces_n": forces.as_slice(), "jacobian_condition": cond }));
            } else {
                println!("holding forces (N): {}", fmt6(&forces, 1));
                let over = forces.iter().any(|f| f.abs() > rig.rated_force_n);
                println!(
                    "largest {:.1} N; rated {} N, maximum {} N{}",
                    forces.amax(),
                    rig.rated_force_n,
                    rig.max_force_n,
                    if over { " (above rated)" } else { "" }
                );
            }
        }
        Command::Ik { pose, json } => {
            let pose = parse_six(&pose, "--pose")?;
            let (legs, cond) = reachable_legs(&rig, &pose)?;
            if json {
                println!(
                    "{}",
                    json!({ "pose": pose.as_slice(), "leg_lengths_m": legs.lengths.as_slice(),
                            "q_m": legs.strokes.as_slice(), "jacobian_condition": cond })
                );
            } else {
                println!("leg lengths l (m): {}", fmt6(&legs.lengths, 6));
                println!("strokes q = l - L0 (m): {}", fmt6(&legs.strokes, 6));
                println!("Jacobian condition number: {cond:.2}");
            }
        }
        Command::Fk { q, guess, json } => {
            let strokes = parse_six(&q, "--q")?;
            check_reach(&rig, &strokes)?;
            let guess = match guess {
                Some(g) => parse_six(&g, "--guess")?,
                None => rig.home_pose,
            };
            let pose = kinematics::forward_kinematics(&rig, &strokes, &guess).map_err(|e| e.to_string())?;
            if json {
                println!("{}", json!({ "q_m": strokes.as_slice(), "pose": pose.as_slice() }));
            } else {
                println!("pose X,Y,Z (m), α,β,γ (rad): {}", fmt6(&pose, 9));
            }
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("plant-emulator: error: {e}");
            ExitCode::FAILURE
        }
    }
}
