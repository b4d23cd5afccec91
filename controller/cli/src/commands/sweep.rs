//! `controller sweep`: the offline loop over a grid (laws × feedback delays × plant mass
//! scales) on all cores; or one grid point of a sweep spread over machines, or the merge of such
//! points' rows.

use std::path::PathBuf;

use bridge::Rig;
use controller::gains::Gains;
use controller::sim::{MAX_FEEDBACK_DELAY_CYCLES, PLANT_MASS_SCALE_RANGE};
use controller::sweep::{self, SweepRow};

use super::{usage, Laws, Outcome};

fn delay(text: &str) -> Result<f64, String> {
    bridge::cli::number_in(0.0, MAX_FEEDBACK_DELAY_CYCLES as f64, " periods")(text)
}

fn mass_scale(text: &str) -> Result<f64, String> {
    bridge::cli::number_in(PLANT_MASS_SCALE_RANGE.0, PLANT_MASS_SCALE_RANGE.1, "")(text)
}

#[derive(clap::Args)]
pub struct Args {
    /// Laws, comma-separated (or all).
    #[arg(long, default_value = "all", value_parser = super::laws_or_all)]
    laws: Laws,
    /// Feedback delays (periods, fractions allowed), comma-separated.
    #[arg(long, default_value = "0,0.5,1,1.5,2", value_delimiter = ',', value_parser = delay)]
    delays: Vec<f64>,
    /// Plant mass and inertia scales (the laws keep the rig file's), comma-separated.
    #[arg(long, default_value = "0.8,1,1.2", value_delimiter = ',', value_parser = mass_scale)]
    mass_scales: Vec<f64>,
    #[arg(long, default_value_t = 6.0, value_parser = bridge::cli::seconds_value)]
    duration: f64,
    #[arg(long)]
    rig: Option<PathBuf>,
    /// An actuator behind each drive: a preset (ideal, ballscrew-servo: rigs/actuators/) or a
    /// file; ideal when absent.
    #[arg(long, value_name = "NAME|FILE")]
    actuator: Option<String>,
    #[arg(long)]
    gains: Option<PathBuf>,
    /// Write one row per grid point to this CSV file.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Write sweep.svg and sweep.png to this directory.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Worker threads (all cores when absent).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1024))]
    jobs: Option<u64>,
    /// Print the grid's points, one per line with its index, and run nothing.
    #[arg(long, conflicts_with_all = ["point", "merge"])]
    list: bool,
    /// Run only the grid point with this index (0-based, as --list numbers them): one task
    /// of a sweep spread over machines (scripts/sweep-hq.py).
    #[arg(long, conflicts_with = "merge")]
    point: Option<usize>,
    /// Merge the CSV files of such tasks (in the order given) into --csv, --plot and the
    /// table, running nothing.
    #[arg(long, num_args = 1..)]
    merge: Vec<PathBuf>,
}

pub fn main(a: Args) -> Outcome {
    let rows = if a.merge.is_empty() {
        let rig = Rig::load_or_paper(a.rig.as_deref()).map_err(|e| e.to_string())?;
        let gains = Gains::load_or_paper(a.gains.as_deref()).map_err(|e| e.to_string())?;
        let actuator = hexapod_plant::actuator_flag(a.actuator.as_deref())?;
        let scenario = sweep::Scenario { duration_s: a.duration, actuator, ..sweep::Scenario::default() };
        let mut points = sweep::grid(&a.laws.0, &a.delays, &a.mass_scales);
        if a.list {
            for (k, p) in points.iter().enumerate() {
                println!("{k} {} {} {}", p.law.name(), p.delay_cycles, p.plant_mass_scale);
            }
            return Ok(());
        }
        if let Some(k) = a.point {
            let n = points.len();
            points = vec![*points.get(k).ok_or_else(|| usage(&format!("--point {k}"), format!("the grid has {n} points (0..{})", n.saturating_sub(1))))?];
        }
        let results = sweep::run_grid(&rig, &gains, &scenario, &points, a.jobs.map(|j| j as usize))?;
        results.iter().map(SweepRow::from).collect()
    } else {
        let texts = a.merge.iter().map(|f| std::fs::read_to_string(f).map(|t| (f.display().to_string(), t)).map_err(|e| format!("--merge {}: {e}", f.display()))).collect::<Result<Vec<_>, _>>()?;
        sweep::merge(&texts).map_err(|e| format!("--merge {e}"))?
    };
    print!("{}", sweep::table(&rows));
    if let Some(p) = &a.csv {
        std::fs::write(p, sweep::csv(&rows)).map_err(|e| format!("--csv {}: {e}", p.display()))?;
    }
    if let Some(dir) = &a.plot {
        sweep::write_plot(dir, &rows).map_err(|e| format!("--plot {}: {e}", dir.display()))?;
        println!("plot written to {}", dir.join("sweep.svg").display());
    }
    Ok(())
}
