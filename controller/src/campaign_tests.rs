use super::*;

fn campaign(extra: &str) -> Result<Campaign, String> {
    Campaign::from_toml_str(&format!("laws = [\"pid\"]\nduration_s = 1.5\nruns = 50\nseed = 7\n{extra}"), "c.toml")
}

#[test]
fn a_campaign_of_zero_width_distributions_is_the_nominal_simulation() {
    let c = campaign("[parameters]\nplant_mass_scale = { fixed = 1.0 }\nfeedback_delay_cycles = { uniform = [0.0, 0.0] }\n").unwrap();
    let (rig, gains) = (Rig::paper(), Gains::paper());
    let row = run_one(&c, &rig, &gains, LawKind::Pid, 3).unwrap();
    let nominal = crate::sweep::run_point(&rig, &gains, &crate::sweep::Scenario { duration_s: 1.5, ..Default::default() }, &crate::sweep::GridPoint { law: LawKind::Pid, delay_cycles: 0.0, plant_mass_scale: 1.0 }).unwrap();
    let n = crate::sweep::SweepRow::from(&nominal);
    assert_eq!((row.max_joint_error_m, row.mean_abs_force_step_n, row.max_force_n), (n.max_joint_error_m, n.mean_abs_force_step_n, n.max_force_n));
    assert!(row.max_joint_error_m > 1e-3 && row.mean_abs_force_step_n > 1.0, "the window t ≥ 1 s has samples: {row:?}");
    // The parameters in the order of their names (the CSV's columns too).
    assert_eq!(c.parameters.iter().map(|p| p.name.as_str()).collect::<Vec<_>>(), ["feedback_delay_cycles", "plant_mass_scale"]);
    assert_eq!((row.values.as_slice(), row.stop_reason.as_str()), ([0.0, 1.0].as_slice(), ""));
}

#[test]
fn a_draw_depends_on_the_seed_the_run_and_the_parameter_alone() {
    let c = campaign("[parameters]\nplant_mass_scale = { uniform = [0.8, 1.2] }\nfeedback_delay_cycles = { uniform = [0.8, 1.2] }\n").unwrap();
    assert_eq!(c.draw(11), c.draw(11));
    assert_ne!(c.draw(11), c.draw(12));
    let [a, b] = c.draw(11)[..] else { panic!() };
    assert_ne!(a, b, "two parameters of one run are drawn apart");
    let other_seed = Campaign { seed: 8, ..c.clone() };
    assert_ne!(c.draw(11), other_seed.draw(11));
    // Fewer runs, more runs: run 11's draw is the same.
    assert_eq!(Campaign { runs: 500, ..c.clone() }.draw(11), c.draw(11));
}

/// Many draws of each distribution against its definition (fixed seed: the same draws every time).
#[test]
fn the_distributions_draw_what_they_say() {
    let n = 20_000;
    let stats = |d: Distribution, min: f64, max: f64| {
        let p = Parameter { name: "x".into(), distribution: d, min, max };
        let xs: Vec<f64> = (0..n).map(|k| p.draw(3, k, 0)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        (xs, mean, sd)
    };
    let (xs, mean, sd) = stats(Distribution::Uniform { lo: 2.0, hi: 4.0 }, f64::NEG_INFINITY, f64::INFINITY);
    assert!(xs.iter().all(|x| (2.0..4.0).contains(x)) && (mean - 3.0).abs() < 0.02 && (sd - 2.0 / 12f64.sqrt()).abs() < 0.01, "{mean} {sd}");
    let (_, mean, sd) = stats(Distribution::Normal { mean: 150.0, sd: 30.0 }, f64::NEG_INFINITY, f64::INFINITY);
    assert!((mean - 150.0).abs() < 1.0 && (sd - 30.0).abs() < 0.6, "{mean} {sd}");
    let (xs, _, _) = stats(Distribution::Normal { mean: 10.0, sd: 30.0 }, 0.0, f64::INFINITY);
    assert!(xs.iter().all(|x| *x >= 0.0) && xs.iter().filter(|x| **x == 0.0).count() > n as usize / 5, "min cuts the tail");
    let (xs, _, _) = stats(Distribution::LogNormal { median: 1e8, sigma: 0.2 }, f64::NEG_INFINITY, f64::INFINITY);
    let mut sorted = xs.clone();
    sorted.sort_by(f64::total_cmp);
    let logs: Vec<f64> = xs.iter().map(|x| x.ln()).collect();
    let log_sd = (logs.iter().map(|l| (l - 1e8f64.ln()).powi(2)).sum::<f64>() / n as f64).sqrt();
    assert!((sorted[n as usize / 2] / 1e8 - 1.0).abs() < 0.01 && (log_sd - 0.2).abs() < 0.005, "median {} sigma {log_sd}", sorted[n as usize / 2]);
    let (xs, _, _) = stats(Distribution::Discrete(vec![0.0, 0.5, 1.0]), f64::NEG_INFINITY, f64::INFINITY);
    for v in [0.0, 0.5, 1.0] {
        let share = xs.iter().filter(|x| **x == v).count() as f64 / n as f64;
        assert!((share - 1.0 / 3.0).abs() < 0.02, "{v}: {share}");
    }
}

#[test]
fn actuator_parameters_change_every_legs_actuator() {
    let c = campaign("actuator = \"ballscrew-servo\"\n[parameters]\nactuator.coulomb_n = { uniform = [100.0, 200.0] }\n").unwrap();
    let drawn = c.draw(4)[0];
    let legs = c.setup(4, &Gains::paper()).unwrap().options.actuator.unwrap();
    assert!((0..6).all(|i| legs.leg(i).coulomb_n == drawn) && (100.0..200.0).contains(&drawn));
    assert_eq!(legs.leg(0).breakaway_n, 250.0, "the rest is the preset's");
}

#[test]
fn bad_campaign_files_are_refused_before_any_run_naming_the_field() {
    let refused = |extra: &str| campaign(extra).unwrap_err();
    let e = refused("[parameters]\nplant_mass_scale = { uniform = [-0.5, 1.0] }\n");
    assert!(e.contains("c.toml: run ") && e.contains("plant_mass_scale -") && e.contains("must be > 0"), "a negative mass: {e}");
    let e = refused("[parameters]\nplant_mass_scale = { uniform = [1.2, 0.8] }\n");
    assert!(e.contains("c.toml: parameters.plant_mass_scale: uniform's bounds cross: 1.2 > 0.8"), "{e}");
    let e = refused("[parameters]\npayload_kg = { fixed = 100.0 }\n");
    assert!(e.contains("c.toml: parameters.payload_kg: is not a parameter"), "{e}");
    let e = refused("actuator = \"ballscrew-servo\"\n[parameters]\nactuator.stiction_n = { fixed = 1.0 }\n");
    assert!(e.contains("c.toml: run 0") && e.contains("stiction_n"), "an unknown actuator field: {e}");
    let e = refused("actuator = \"ballscrew-servo\"\n[parameters]\nactuator.viscous_n_s_per_m = { normal = [1500.0, 2000.0] }\n");
    assert!(e.contains("viscous_n_s_per_m must be a finite number >= 0"), "a normal friction without min = 0: {e}");
    assert!(campaign("actuator = \"ballscrew-servo\"\n[parameters]\nactuator.viscous_n_s_per_m = { normal = [1500.0, 2000.0], min = 0.0 }\n").is_ok());
    let e = refused("actuator = \"ballscrew-servo\"\n[parameters]\nactuator.coulomb_n = { uniform = [100.0, 400.0] }\n");
    assert!(e.contains("breakaway_n 250 N is below coulomb_n"), "a draw that breaks a rule between fields: {e}");
    let e = refused("[parameters]\nactuator.coulomb_n = { fixed = 1.0 }\n");
    assert!(e.contains("c.toml: actuator: is missing"), "{e}");
    let short = Campaign::from_toml_str("laws = [\"pid\"]\nduration_s = 1.0\n", "c.toml").unwrap_err();
    assert!(short.contains("c.toml: duration_s: 1 s ends before the metrics' window (t ≥ 1 s)"), "{short}");
    let e = refused("[parameters]\nplant_mass_scale = { normal = [1.0, -0.1] }\n");
    assert!(e.contains("standard deviation -0.1"), "{e}");
    let e = refused("[parameters]\nplant_mass_scale = { gamma = [1.0, 2.0] }\n");
    assert!(e.contains("\"gamma\" is not a distribution"), "{e}");
    let e = Campaign::from_toml_str("laws = [\"ftsm\", \"lqr\"]\n", "l.toml").unwrap_err();
    assert!(e.contains("l.toml: laws[1]"), "{e}");
    let e = Campaign::from_toml_str("laws = [\"ftsm\"]\nrunz = 3\n", "u.toml").unwrap_err();
    assert!(e.contains("u.toml") && e.contains("runz"), "{e}");
}

#[test]
fn rows_print_the_same_text_for_the_same_run() {
    let c = campaign("[parameters]\nplant_mass_scale = { uniform = [0.9, 1.1] }\n").unwrap();
    let (rig, gains) = (Rig::paper(), Gains::paper());
    let a = run_one(&c, &rig, &gains, LawKind::Pid, 5).unwrap();
    let b = run_one(&c, &rig, &gains, LawKind::Pid, 5).unwrap();
    assert_eq!(csv(&c, &[a.clone()]), csv(&c, &[b]));
    assert_eq!(csv_header(&c).len(), a.fields().len());
    assert_eq!(describe_draw(&c, 5), format!("plant_mass_scale = {}", c.draw(5)[0]));
}

#[test]
fn chunks_merge_to_the_one_process_file_and_gaps_and_conflicts_are_refused() {
    let c = Campaign { laws: vec![LawKind::Pid, LawKind::Asstc], runs: 5, ..campaign("[parameters]\nplant_mass_scale = { uniform = [0.9, 1.1] }\n").unwrap() };
    let c = Campaign { duration_s: 1.2, ..c };
    let (rig, gains) = (Rig::paper(), Gains::paper());
    let rows: Vec<CampaignRow> = (0..5).flat_map(|r| c.laws.clone().into_iter().map(move |l| (r, l))).map(|(r, l)| run_one(&c, &rig, &gains, l, r).unwrap()).collect();
    let whole = csv(&c, &rows);
    let chunk = |runs: std::ops::Range<u64>| csv(&c, &rows.iter().filter(|r| runs.contains(&r.run)).cloned().collect::<Vec<_>>());
    let named = |parts: &[(&str, String)]| parts.iter().map(|(n, t)| (n.to_string(), t.clone())).collect::<Vec<_>>();
    // Out of order, one chunk run twice (a rerun task): the same file.
    let parts = named(&[("rows/3.csv", chunk(3..5)), ("rows/0.csv", chunk(0..3)), ("rows/3-again.csv", chunk(3..5))]);
    assert_eq!(merge(&c, &parts).unwrap(), whole);
    let e = merge(&c, &named(&[("rows/0.csv", chunk(0..3))])).unwrap_err();
    assert!(e.contains("6 of 10 rows: run 3 of pid is missing"), "{e}");
    let mut other = rows[4].clone();
    other.max_force_n += 1.0;
    let e = merge(&c, &named(&[("a.csv", whole.clone()), ("b.csv", csv(&c, &[other]))])).unwrap_err();
    assert!(e.starts_with("b.csv:2: run 2 of pid again, with other results than a.csv:6's"), "{e}");
    let e = merge(&c, &named(&[("h.csv", "run,law\n0,pid\n".into())])).unwrap_err();
    assert!(e.contains("h.csv: the header is not this campaign's"), "{e}");
}
