use super::*;
use crate::campaign;
use crate::gains::Gains;
use bridge::Rig;

#[test]
fn spearman_is_pearson_of_the_ranks_ties_sharing_theirs() {
    let x = [1.0, 2.0, 3.0, 4.0, 5.0];
    assert_eq!(spearman(&x, &x.map(|v| 10.0 * v + 3.0)), Some(1.0));
    assert_eq!(spearman(&x, &x.map(|v| -v.powi(3))), Some(-1.0));
    // 1 − 6 Σd² / (n (n² − 1)) without ties: Σd² = 4 here.
    let rho = spearman(&x, &[2.0, 1.0, 4.0, 3.0, 5.0]).unwrap();
    assert!((rho - 0.8).abs() < 1e-12, "{rho}");
    // x² over a symmetric x: ranks 4.5 2.5 1 2.5 4.5 against 1..5, no monotone relation at all.
    let sym = [-2.0, -1.0, 0.0, 1.0, 2.0];
    assert!(spearman(&sym, &sym.map(|v| v * v)).unwrap().abs() < 1e-12);
    assert_eq!(ranks(&[3.0, 1.0, 3.0, 2.0]), vec![3.5, 1.0, 3.5, 2.0]);
    assert_eq!(spearman(&x, &[1.0; 5]), None, "a constant has no ranks to follow");
    assert_eq!(spearman(&x[..2], &x[..2]), None);
}

#[test]
fn quantiles_intervals_and_cdfs() {
    assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0], 0.5), 2.5);
    assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0], 1.0), 4.0);
    assert!(quantile(&[], 0.5).is_nan());
    // Wilson's interval for none of ten: [0, z²/(n + z²)].
    let (lo, hi) = wilson(0, 10);
    assert!(lo == 0.0 && (hi - 1.96f64.powi(2) / (10.0 + 1.96f64.powi(2))).abs() < 1e-12, "{lo} {hi}");
    let (lo, hi) = wilson(50, 100);
    assert!((lo + hi - 1.0).abs() < 1e-12 && lo < 0.5 && hi > 0.5 && hi - lo < 0.2);
    let v: Vec<f64> = (0..1000).map(|k| k as f64).collect();
    let p = cdf_points(&v, 200);
    assert!(p.len() <= 400 && p.windows(2).all(|w| w[1].0 >= w[0].0 && w[1].1 >= w[0].1), "a staircase, rising");
    assert_eq!(p.last(), Some(&(999.0, 1.0)));
    assert_eq!(cdf_points(&[7.0], 200), vec![(7.0, 0.0), (7.0, 1.0)]);
    assert!(cdf_points(&[], 200).is_empty());
    assert_eq!((significant(1e-6), significant(1.23456e8), significant(0.812345), significant(150.0), significant(0.0)), ("1.000e-6".into(), "1.235e8".into(), "0.8123".into(), "150.0".into(), "0".into()));
}

fn row(run: u64, law: LawKind, mass: f64, joint_mm: f64, stopped: Option<f64>) -> CampaignRow {
    CampaignRow {
        run,
        law,
        values: vec![mass],
        mean_abs_force_step_n: 100.0 + run as f64,
        max_joint_error_m: joint_mm * 1e-3,
        max_sync_error: 2.0 * joint_mm * 1e-3,
        max_position_error_m: joint_mm * 1e-3,
        max_force_n: 5e4,
        time_at_force_limit_s: 0.0,
        ended_at_s: stopped.unwrap_or(2.0),
        stop_reason: stopped.map_or(String::new(), |t| format!("at t = {t} s: node 5: EMCY error code 0x2310")),
    }
}

fn two_law_campaign(tolerance: &str) -> Campaign {
    Campaign::from_toml_str(&format!("laws = [\"pid\", \"asstc\"]\nduration_s = 2.0\nruns = 20\n[parameters]\nplant_mass_scale = {{ uniform = [0.8, 1.2] }}\n{tolerance}"), "t.toml").unwrap()
}

/// The page: the shares inside the tolerance as the rows give them, the worst runs (stopped
/// first) with their replay commands, the plot inline, and nothing that leaves the page.
#[test]
fn the_page_counts_the_rows_names_the_worst_and_refers_to_nothing_outside() {
    let c = two_law_campaign("[tolerance]\nmax_joint_error_m = 0.005\n");
    // pid: error rises with the mass, runs 0..20, 6 of them above 5 mm, run 7 stopped early.
    let mut rows: Vec<CampaignRow> = (0..20).map(|k| row(k, LawKind::Pid, 0.8 + 0.02 * k as f64, 3.0 + 0.15 * k as f64, (k == 7).then_some(1.5))).collect();
    rows.extend((0..20).map(|k| row(k, LawKind::Asstc, 0.8 + 0.02 * k as f64, 2.0, None)));
    let laws = by_law(&c, &rows);
    let pid_inside = rows.iter().filter(|r| r.law == LawKind::Pid && r.stop_reason.is_empty() && r.max_joint_error_m <= 0.005).count();
    assert_eq!((laws[0].inside, laws[0].completed, laws[1].inside), (pid_inside, 19, 20));
    assert_eq!(pid_inside, 13, "runs 0..=13 are at most 5 mm, less run 7");
    let page = render(&c, &rows, "t.toml", "target/c").unwrap();
    assert!(page.contains("inside the tolerance: pid 65.0 %, asstc 100.0 %"), "{}", &page[..600]);
    let worst = page.split("<h3>pid</h3>").nth(1).unwrap();
    let first_runs: Vec<&str> = worst.split("<tr><td>").skip(1).take(3).map(|r| r.split('<').next().unwrap()).collect();
    assert_eq!(first_runs, ["7", "19", "18"], "stopped first, then the largest errors");
    assert!(worst.contains("<code>controller sim --campaign target/c --run 7</code>"));
    // The mass and pid's error rise together: a strong correlation, shown in bold.
    let sensitivity = page.split("What the results follow").nth(1).unwrap();
    assert!(sensitivity.contains("<td class=\"strong\">+1.00</td>"), "{sensitivity}");
    assert!(page.contains("<svg") && page.contains("tolerance"));
    for outside in ["src=", "href=", "url(", "@import", "<script", "<link"] {
        assert!(!page.contains(outside), "{outside}");
    }
    let lines = summary_lines(&c, &rows);
    assert!(lines[0].starts_with("pid: 20 runs, 19 ran to the end, 13 inside the tolerance (65.0 %"), "{}", lines[0]);
}

#[test]
fn a_bad_tolerance_is_refused_naming_it() {
    for (text, says) in [
        ("[tolerance]\nmax_joint_error = 0.005\n", "tolerance.max_joint_error: is not a metric"),
        ("[tolerance]\nmax_joint_error_m = 0.0\n", "tolerance.max_joint_error_m: the bound must be a finite number > 0"),
        ("[tolerance]\nmax_joint_error_m = \"5 mm\"\n", "max_joint_error_m = \"5 mm\""),
    ] {
        let e = Campaign::from_toml_str(&format!("laws = [\"pid\"]\n{text}"), "t.toml").unwrap_err();
        assert!(e.contains("t.toml") && e.contains(says), "{e}");
    }
}

/// runs.csv read back gives the rows that wrote it, every number to the bit.
#[test]
fn rows_read_back_from_csv_are_the_rows_written() {
    let c = Campaign { runs: 1, ..two_law_campaign("") };
    let rows = vec![row(0, LawKind::Pid, 0.8123456789012345, 3.3, None), row(0, LawKind::Asstc, 0.8123456789012345, 2.0, Some(1.25))];
    let text = campaign::csv(&c, &rows);
    let back = campaign::rows_from_csv(&c, &text, "runs.csv").unwrap();
    assert_eq!(back, rows);
    // Another campaign's file: a gap, a law it does not have, a row twice.
    let e = campaign::rows_from_csv(&Campaign { runs: 2, ..c.clone() }, &text, "runs.csv").unwrap_err();
    assert!(e.contains("runs.csv: 2 rows for 2 runs of 2 laws"), "{e}");
    let e = campaign::rows_from_csv(&Campaign { laws: vec![LawKind::Pid], ..c.clone() }, &text, "runs.csv").unwrap_err();
    assert!(e.contains("run 0 of asstc is not this campaign's"), "{e}");
    let twice = campaign::csv(&c, &[rows[0].clone(), rows[0].clone()]);
    assert!(campaign::rows_from_csv(&c, &twice, "runs.csv").unwrap_err().contains("or there twice"));
    let e = campaign::rows_from_csv(&c, "run,law\n", "runs.csv").unwrap_err();
    assert!(e.contains("runs.csv: the header"), "{e}");
}

/// On the real closed loop: PID's joint error grows with the plant's mass (the sweep's 0.8, 1
/// and 1.2 give 6.9, 8.0 and 9.3 mm), and the rank correlation finds it.
#[test]
fn the_sensitivity_finds_that_pids_error_follows_the_plants_mass() {
    let c = Campaign { laws: vec![LawKind::Pid], runs: 16, ..two_law_campaign("") };
    let (rig, gains) = (Rig::paper(), Gains::paper());
    let rows: Vec<CampaignRow> = (0..c.runs).map(|k| campaign::run_one(&c, &rig, &gains, LawKind::Pid, k).unwrap()).collect();
    let mass: Vec<f64> = rows.iter().map(|r| r.values[0]).collect();
    let error: Vec<f64> = rows.iter().map(|r| r.max_joint_error_m).collect();
    let rho = spearman(&mass, &error).unwrap();
    assert!(rho > 0.9, "ρ = {rho}: {mass:?} {error:?}");
}

/// Another law's gains change nothing of a law's runs: its table leaves them out (they could
/// only show chance).
#[test]
fn a_laws_sensitivity_leaves_out_the_other_laws_gains() {
    assert!(acts_on("gain_factor.ftsm.k1", LawKind::Ftsm) && acts_on("gain_factor.ftsm.k1", LawKind::FtsmDc));
    assert!(acts_on("gain_factor.ftsm_dc.max_overshoot", LawKind::FtsmDc) && !acts_on("gain_factor.ftsm_dc.max_overshoot", LawKind::Ftsm));
    assert!(!acts_on("gain_factor.asstc.kr", LawKind::Pid) && acts_on("gain_factor.pid.kp", LawKind::Pid));
    assert!(acts_on("plant_mass_scale", LawKind::Pid) && acts_on("actuator.leg.2.coulomb_n", LawKind::Asstc));
}
