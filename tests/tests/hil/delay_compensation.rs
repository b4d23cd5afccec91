//! Issue 4/6's claims for `ftsm-dc`, measured on the paper's 6 s scenario against the simulated
//! plant (the same runs as `controller sim --json` and `controller sweep`): behaviour, not timing.

use bridge::Rig;
use controller::gains::Gains;
use controller::laws::LawKind;
use controller::report::ROW_NAMES;
use controller::sweep::{self, GridPoint, PointResult, Scenario};

/// The 18 Table 3 rows of a run: pose (6), joints (6), synchronisation errors (6).
fn rows(r: &PointResult) -> [f64; 18] {
    let m = &r.metrics;
    let mut out = [0.0; 18];
    for i in 0..6 {
        out[i] = m.max_abs_pose_error[i];
        out[6 + i] = m.max_abs_joint_error_m[i];
        out[12 + i] = m.max_abs_sync_error[i];
    }
    out
}

/// The sweep's runs keep no law; this one does, to look inside it: over the paper's scenario
/// with two periods of delay every implicit step converged within its bound of sweeps, and no
/// prediction failed.
#[test]
fn every_implicit_step_of_a_delayed_run_converged_and_every_prediction_succeeded() {
    let _beside = hil_tests::beside_other_tests();
    use controller::cycle::ControlCycle;
    use controller::laws::Law;
    use controller::sim::{self, SimOptions};
    let rig = Rig::paper();
    let mut cycle = ControlCycle::new(rig.clone(), Law::new(LawKind::FtsmDc, &Gains::paper(), &rig), controller::trajectory::PaperTrajectory::new(None), 1e-3, 1.0);
    sim::run(&mut cycle, SimOptions { feedback_delay_cycles: 2.0, plant_mass_scale: 0.8, ..SimOptions::default() }, 6000).unwrap();
    let Law::FtsmDc(law) = &cycle.law else { unreachable!() };
    println!("{} bounded cycles, at most {} Gauss–Seidel sweeps", law.bounded_cycles, law.max_sweeps);
    assert!(law.bounded_cycles > 0);
    assert!(law.max_sweeps > 0 && law.max_sweeps < controller::implicit_step::MAX_SWEEPS, "{}", law.max_sweeps);
    assert_eq!(law.prediction_failures, 0);
}

fn runs(points: &[GridPoint]) -> Vec<PointResult> {
    let results = sweep::run_grid(&Rig::paper(), &Gains::paper(), &Scenario::default(), points, None).unwrap();
    for r in &results {
        assert!(r.stopped.is_none(), "{:?}: {:?}", r.point, r.stopped);
        assert_eq!(r.metrics.fk_failures, 0);
    }
    results
}

fn point(law: LawKind, delay_cycles: f64, plant_mass_scale: f64) -> GridPoint {
    GridPoint { law, delay_cycles, plant_mass_scale }
}

#[test]
fn without_delay_ftsm_dc_stays_within_five_percent_of_law_20_on_every_table_3_row() {
    let _beside = hil_tests::beside_other_tests();
    let r = runs(&[point(LawKind::Ftsm, 0.0, 1.0), point(LawKind::FtsmDc, 0.0, 1.0)]);
    let (law20, dc) = (rows(&r[0]), rows(&r[1]));
    for i in 0..18 {
        let ratio = dc[i] / law20[i];
        assert!((ratio - 1.0).abs() <= 0.05, "{}: ftsm-dc {:.4e} vs ftsm {:.4e} ({ratio:.3})", ROW_NAMES[i], dc[i], law20[i]);
    }
    // And it does not chatter more than the law it refines.
    assert!(r[1].metrics.mean_abs_force_step_n <= 1.05 * r[0].metrics.mean_abs_force_step_n);
}

/// One and two periods of delay, the plant's masses at 0.8×, 1× and 1.2× the model's: the mean
/// force step ≤ 300 N (1 period) and ≤ 600 N (2), every Table 3 row ≤ 1.1× the undelayed law
/// (20)'s on the same plant (1 period) and the joints ≤ 1.2× (2). Law (20) itself, delayed one
/// period, is far outside the first bound (the test can tell them apart).
#[test]
fn with_one_and_two_periods_of_delay_ftsm_dc_keeps_law_20s_accuracy_without_its_chatter() {
    let _beside = hil_tests::beside_other_tests();
    let scales = [0.8, 1.0, 1.2];
    let mut points = Vec::new();
    for &m in &scales {
        points.extend([point(LawKind::Ftsm, 0.0, m), point(LawKind::FtsmDc, 1.0, m), point(LawKind::FtsmDc, 2.0, m)]);
    }
    points.push(point(LawKind::Ftsm, 1.0, 1.0));
    let r = runs(&points);
    for (k, &m) in scales.iter().enumerate() {
        let (undelayed, one, two) = (&r[3 * k], &r[3 * k + 1], &r[3 * k + 2]);
        let (base, one_rows, two_rows) = (rows(undelayed), rows(one), rows(two));
        println!("plant mass x{m}: force step {:.0} N undelayed law (20), ftsm-dc {:.0} N (1 period), {:.0} N (2)", undelayed.metrics.mean_abs_force_step_n, one.metrics.mean_abs_force_step_n, two.metrics.mean_abs_force_step_n);
        assert!(one.metrics.mean_abs_force_step_n <= 300.0, "x{m}, 1 period: {} N", one.metrics.mean_abs_force_step_n);
        assert!(two.metrics.mean_abs_force_step_n <= 600.0, "x{m}, 2 periods: {} N", two.metrics.mean_abs_force_step_n);
        for i in 0..18 {
            assert!(one_rows[i] <= 1.1 * base[i], "x{m}, 1 period, {}: {:.4e} vs {:.4e}", ROW_NAMES[i], one_rows[i], base[i]);
        }
        for i in 6..12 {
            assert!(two_rows[i] <= 1.2 * base[i], "x{m}, 2 periods, {}: {:.4e} vs {:.4e}", ROW_NAMES[i], two_rows[i], base[i]);
        }
    }
    let law20_delayed = &r[9];
    assert!(law20_delayed.metrics.mean_abs_force_step_n > 10.0 * 300.0, "law (20) delayed: {} N", law20_delayed.metrics.mean_abs_force_step_n);
}

/// Issue 3b/4: a real-time run's recorded timing (`assets/replay/`, the first 2000 cycles of a
/// `scripts/demo.sh --law ftsm-dc` run over UDP) replayed offline, as it was and with each jitter
/// source taken out: deterministic, no host in it.
mod replay_of_a_recorded_run {
    use super::*;
    use controller::cycle::ControlCycle;
    use controller::laws::Law;
    use controller::replay::{self, JitterSource, ReplayTiming};
    use controller::sim::SimOptions;

    fn asset(name: &str) -> String {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/replay").join(name);
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    }

    struct Recording {
        timing: ReplayTiming,
        cycles: u64,
        after_s: f64,
        real_time_step_n: f64,
    }

    fn recording() -> Recording {
        let run: serde_json::Value = serde_json::from_str(&asset("run.json")).unwrap();
        let controller = bridge::loop_timing::ControllerTimingRecord::parse(&asset("ftsm-dc-controller-timing.csv")).unwrap();
        let drives = bridge::loop_timing::parse_drive_timing(&asset("ftsm-dc-drive-timing.csv")).unwrap();
        Recording {
            timing: ReplayTiming::join(&controller, Some(&drives)).unwrap(),
            cycles: run["cycles"].as_u64().unwrap(),
            after_s: run["after_s"].as_f64().unwrap(),
            real_time_step_n: run["real_time_mean_force_step_n"].as_f64().unwrap(),
        }
    }

    /// The mean force step of `kind` replaying the recording with `removed` taken out.
    fn step(r: &Recording, kind: LawKind, removed: &[JitterSource]) -> f64 {
        let rig = Rig::paper();
        let mut cycle = ControlCycle::new(rig.clone(), Law::new(kind, &Gains::paper(), &rig), controller::trajectory::PaperTrajectory::new(None), 1e-3, r.after_s);
        let options = SimOptions { quantise_forces: !removed.contains(&JitterSource::Resolution), ..SimOptions::default() };
        replay::run(&mut cycle, options, r.timing.without(removed), r.cycles).unwrap();
        cycle.metrics.mean_abs_force_step_n
    }

    fn change(with: f64, without: f64) -> f64 {
        (without / with - 1.0).abs()
    }

    #[test]
    fn the_replay_reproduces_the_runs_force_step_every_time() {
        let _beside = hil_tests::beside_other_tests();
        let r = recording();
        let (a, b) = (step(&r, LawKind::FtsmDc, &[]), step(&r, LawKind::FtsmDc, &[]));
        println!("replayed {a:.1} N/cycle, in real time {:.1}", r.real_time_step_n);
        assert_eq!(a, b, "deterministic");
        assert!(change(r.real_time_step_n, a) < 0.10, "replayed {a:.1} N/cycle, in real time {:.1}", r.real_time_step_n);
    }

    /// Law (20) does not use the age it is told: taking the told age's jitter, or its error, out
    /// leaves its forces exactly as they were. ftsm-dc uses it, and since it compares its
    /// prediction with the reference of the same instant, neither moves its chatter by 5 %.
    #[test]
    fn the_told_age_moves_only_the_law_that_uses_it_and_that_one_little() {
        let _beside = hil_tests::beside_other_tests();
        let r = recording();
        let law20 = step(&r, LawKind::Ftsm, &[]);
        assert_eq!(step(&r, LawKind::Ftsm, &[JitterSource::ToldAge]), law20);
        assert_eq!(step(&r, LawKind::Ftsm, &[JitterSource::AgeError]), law20);
        let dc = step(&r, LawKind::FtsmDc, &[]);
        for source in [JitterSource::ToldAge, JitterSource::AgeError] {
            let without = step(&r, LawKind::FtsmDc, &[source]);
            assert!(without != dc && change(dc, without) < 0.05, "{}: {dc:.1} → {without:.1} N/cycle", source.name());
        }
    }

    /// The latch's jitter (the SYNC's lateness after t_k) is law (20)'s chatter: it compares the
    /// feedback latched late with the reference of t_k. ftsm-dc is told the latch, and moves less.
    #[test]
    fn the_latchs_jitter_makes_law_20_chatter_and_ftsm_dc_less() {
        let _beside = hil_tests::beside_other_tests();
        let r = recording();
        let (law20, law20_exact) = (step(&r, LawKind::Ftsm, &[]), step(&r, LawKind::Ftsm, &[JitterSource::Latch]));
        let (dc, dc_exact) = (step(&r, LawKind::FtsmDc, &[]), step(&r, LawKind::FtsmDc, &[JitterSource::Latch]));
        println!("latch jitter taken out: law (20) {law20:.1} → {law20_exact:.1}, ftsm-dc {dc:.1} → {dc_exact:.1} N/cycle");
        assert!(law20_exact < 0.85 * law20, "law (20): {law20:.1} → {law20_exact:.1}");
        assert!(dc_exact < dc && change(dc, dc_exact) < change(law20, law20_exact));
    }

    /// The commands' actuation instants, the force resolution and the run's misses each make
    /// less than a tenth of ftsm-dc's real-time force step.
    #[test]
    fn actuation_resolution_and_misses_make_little_of_the_chatter() {
        let _beside = hil_tests::beside_other_tests();
        let r = recording();
        let dc = step(&r, LawKind::FtsmDc, &[]);
        for source in [JitterSource::Actuation, JitterSource::Resolution, JitterSource::Misses] {
            let without = step(&r, LawKind::FtsmDc, &[source]);
            println!("{}: {dc:.1} → {without:.1} N/cycle", source.name());
            assert!(without != dc && change(dc, without) < 0.10, "{}: {dc:.1} → {without:.1} N/cycle", source.name());
        }
    }
}
