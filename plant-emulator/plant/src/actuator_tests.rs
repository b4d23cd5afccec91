//! The actuator against physics: each effect against its closed form, not its own output.

use super::*;
use crate::actuator_file::{load_actuator, parse_actuator, PRESETS};

fn preset() -> ActuatorParams {
    *load_actuator("ballscrew-servo").unwrap().expect("ballscrew-servo is a two-mass actuator").leg(0)
}

/// The preset without friction or screw damping: a lossless two-mass leg.
fn lossless() -> ActuatorParams {
    ActuatorParams { coulomb_n: 0.0, breakaway_n: 0.0, viscous_n_s_per_m: 0.0, screw_damping_n_s_per_m: 0.0, ..preset() }
}

#[test]
fn presets_parse_ideal_is_none_and_bad_fields_are_named() {
    assert_eq!(load_actuator("ideal").unwrap(), None);
    let p = preset();
    assert!((p.reflected_mass_kg() - 121.4).abs() < 0.1, "{}", p.reflected_mass_kg());
    let text = PRESETS[1].1;
    let bad = |from: &str, to: &str| parse_actuator(&text.replace(from, to), "x.toml").unwrap_err().to_string();
    assert!(bad("rotor_inertia_kg_m2 = 12.3e-4", "rotor_inertia_kg_m2 = -1.0").contains("x.toml: rotor_inertia_kg_m2 must be a finite number > 0"));
    assert!(bad("breakaway_n = 250.0", "breakaway_n = 100.0").contains("breakaway_n 100 N is below coulomb_n 150 N"));
    assert!(bad("screw_efficiency = 0.9", "screw_efficiency = 1.2").contains("screw_efficiency is a fraction of at most 1"));
    assert!(bad("continuous_force_n = 4470.0", "continuous_force_n = 20000.0").contains("continuous_force_n 20000 N is above peak_force_n"));
    assert!(bad("model = \"two-mass\"", "model = \"two-mass\"\nstiction = 3").contains("stiction"), "an unknown field is named");
    assert!(load_actuator("/no/such/actuator.toml").unwrap_err().to_string().contains("/no/such/actuator.toml: cannot read"));
}

/// The force loop's step response: the overshoot and the time of the peak of a second-order
/// system with the preset's bandwidth and damping.
#[test]
fn the_force_loop_steps_as_its_bandwidth_and_damping_say() {
    let p = preset();
    let mut a = LegActuator { motor_m_s: 0.0, ..LegActuator::default() };
    let (step, dt) = (1000.0, 1e-6);
    let (mut peak, mut peak_t, mut t) = (0.0f64, 0.0, 0.0);
    // The leg follows the rotor's deflection-free position: only the force loop is judged.
    while t < 3e-3 {
        a.advance(&p, step, a.motor_m, a.motor_m_s, dt);
        t += dt;
        if a.force_n > peak {
            (peak, peak_t) = (a.force_n, t);
        }
    }
    let (w, z) = (std::f64::consts::TAU * p.force_bandwidth_hz, p.force_damping);
    let overshoot = (-z * std::f64::consts::PI / (1.0 - z * z).sqrt()).exp();
    let t_peak = std::f64::consts::PI / (w * (1.0 - z * z).sqrt());
    assert!((peak / step - 1.0 - overshoot).abs() < 2e-3, "overshoot {:.4} against {overshoot:.4}", peak / step - 1.0);
    assert!((peak_t / t_peak - 1.0).abs() < 0.01, "peak at {peak_t:.6} s against {t_peak:.6} s");
    assert!((a.force_n - step).abs() < 1.0, "settles at the command: {}", a.force_n);
}

/// The leg clamped (q = 0): below the breakaway force the rotor does not move at all (no creep);
/// above it, it moves.
#[test]
fn below_breakaway_nothing_creeps_above_it_the_rotor_breaks_away() {
    let p = ActuatorParams { screw_stiffness_n_per_m: 1e6, ..preset() };
    let settle = |force: f64| {
        let mut a = LegActuator::default();
        for _ in 0..1000 {
            a.advance(&p, force / p.screw_efficiency, 0.0, 0.0, 1e-3);
        }
        a
    };
    // 0.9: the force loop's overshoot (4.6 %) stays below the breakaway force.
    let held = settle(0.9 * p.breakaway_n);
    assert_eq!((held.motor_m, held.motor_m_s), (0.0, 0.0), "under the breakaway force the rotor stays put exactly");
    let moved = settle(1.2 * p.breakaway_n);
    // It slides, and comes to rest where the screw's force and the drive's differ by no more than
    // friction can hold.
    let rest = p.screw_efficiency * moved.force_n - moved.motor_m * p.screw_stiffness_n_per_m;
    assert!(moved.motor_m > 0.0 && moved.motor_m_s == 0.0 && rest.abs() <= p.breakaway_n, "moved {} m at {} m/s, {rest} N left to friction", moved.motor_m, moved.motor_m_s);
}

/// With the force loop idle and the leg clamped, the rotor's energy on the screw (kinetic plus
/// elastic) never rises: friction and damping only take energy out.
#[test]
fn friction_only_ever_dissipates_energy() {
    let p = preset();
    let energy = |a: &LegActuator| 0.5 * p.reflected_mass_kg() * a.motor_m_s.powi(2) + 0.5 * p.screw_stiffness_n_per_m * a.motor_m.powi(2);
    let mut a = LegActuator { motor_m_s: 0.5, ..LegActuator::default() };
    let e0 = energy(&a);
    let mut last = e0;
    for _ in 0..20_000 {
        a.advance(&p, 0.0, 0.0, 0.0, 1e-5);
        let e = energy(&a);
        assert!(e <= last * (1.0 + 1e-9) + 1e-12, "energy rose from {last} to {e}");
        last = e;
    }
    assert!(last < 0.2 * e0, "0.2 s later {last} J of {e0} J remain");
}

/// A force step on a free load of mass M through the screw: the pair's centre of mass
/// accelerates at η F / (M + m_r).
#[test]
fn a_force_step_accelerates_load_and_rotor_together() {
    let p = lossless();
    let load_kg = 200.0;
    let mut a = LegActuator { force_n: 2000.0, ..LegActuator::default() };
    let (mut q, mut qd, h) = (0.0, 0.0, 1e-4);
    let steps = 1000;
    for _ in 0..steps {
        let f = a.advance(&p, 2000.0, q, qd, h);
        qd += f / load_kg * h;
        q += qd * h;
    }
    let t = steps as f64 * h;
    let m_r = p.reflected_mass_kg();
    let centre = (load_kg * q + m_r * a.motor_m) / (load_kg + m_r);
    let expected = p.screw_efficiency * 2000.0 / (load_kg + m_r);
    let measured = 2.0 * centre / (t * t);
    assert!((measured / expected - 1.0).abs() < 0.01, "{measured:.4} m/s² against {expected:.4}");
}

/// The rotor on the screw, leg clamped, let go from a deflection: the spectrum of its free
/// response peaks at sqrt(k / m_r) / 2π.
#[test]
fn the_screw_mode_rings_at_sqrt_k_over_m() {
    let p = lossless();
    let dt = 2e-5;
    let mut a = LegActuator { motor_m: 1e-5, ..LegActuator::default() };
    let x: Vec<f64> = (0..25_000).map(|_| {
        a.advance(&p, 0.0, 0.0, 0.0, dt);
        a.motor_m
    }).collect();
    let expected = (p.screw_stiffness_n_per_m / p.reflected_mass_kg()).sqrt() / std::f64::consts::TAU;
    // A DFT over 100-300 Hz in 0.1 Hz steps.
    let power = |f: f64| {
        let (re, im) = x.iter().enumerate().fold((0.0, 0.0), |(re, im), (i, v)| {
            let phase = std::f64::consts::TAU * f * i as f64 * dt;
            (re + v * phase.cos(), im + v * phase.sin())
        });
        re * re + im * im
    };
    let peak = (1000..3000).map(|k| k as f64 * 0.1).max_by(|a, b| power(*a).total_cmp(&power(*b))).unwrap();
    assert!((peak / expected - 1.0).abs() < 0.01, "peak at {peak:.1} Hz, sqrt(k/m)/2π = {expected:.1} Hz");
}

/// The encoder reports whole increments: every reading a multiple of 1 / increments, and a slow
/// motion seen in steps of exactly one.
#[test]
fn the_encoder_counts_in_steps_of_one_increment() {
    let p = preset();
    let mut a = LegActuator::default();
    let mut readings = Vec::new();
    for i in 0..2000 {
        a.motor_m = i as f64 * 1e-9;
        a.count(&p, ForceLoopStep::new(&p, 1e-4).filter_alpha, 1e-4);
        readings.push(a.encoder_m(&p));
    }
    let n = p.encoder_increments_per_m;
    assert!(readings.iter().all(|r| ((r * n) - (r * n).round()).abs() < 1e-6));
    let steps: Vec<f64> = readings.windows(2).map(|w| w[1] - w[0]).filter(|d| *d != 0.0).collect();
    assert!(!steps.is_empty() && steps.iter().all(|d| (d * n - 1.0).abs() < 1e-6), "steps {:?}", &steps[..steps.len().min(5)]);
}

/// The velocity estimate is first-order low-pass at `velocity_filter_hz`: a sine at the cut-off
/// comes through at 1/√2, a tenth of it at nearly 1.
#[test]
fn the_velocity_filter_cuts_off_where_it_says() {
    let p = ActuatorParams { encoder_increments_per_m: 1e12, ..preset() };
    let gain = |f: f64| {
        let (dt, amplitude) = (1e-6, 1e-3);
        let mut a = LegActuator::default();
        let mut peak = 0.0f64;
        let periods = 20.0;
        let n = (periods / f / dt) as usize;
        for i in 0..n {
            a.motor_m = amplitude * (std::f64::consts::TAU * f * i as f64 * dt).sin();
            a.count(&p, ForceLoopStep::new(&p, dt).filter_alpha, dt);
            if i > n / 2 {
                peak = peak.max(a.velocity_estimate.abs());
            }
        }
        peak / (amplitude * std::f64::consts::TAU * f)
    };
    let at_cutoff = gain(p.velocity_filter_hz);
    assert!((at_cutoff - std::f64::consts::FRAC_1_SQRT_2).abs() < 0.01, "gain at the cut-off {at_cutoff:.4}");
    assert!(gain(p.velocity_filter_hz / 10.0) > 0.99);
}

/// i²t: the peak force from cold trips the drive after `peak_time_s`; the continuous force
/// never does; a tripped drive delivers nothing.
#[test]
fn i2t_trips_at_the_peak_after_its_time_and_never_at_the_continuous_force() {
    let p = preset();
    let run = |force: f64, seconds: f64| {
        let mut a = LegActuator { force_n: force, ..LegActuator::default() };
        let mut tripped_at = None;
        for k in 0..(seconds / 1e-3) as usize {
            a.advance(&p, force, a.motor_m, a.motor_m_s, 1e-3);
            if a.tripped && tripped_at.is_none() {
                tripped_at = Some((k + 1) as f64 * 1e-3);
            }
        }
        (a, tripped_at)
    };
    let (tripped, at) = run(p.peak_force_n, 3.0);
    let at = at.expect("the peak force trips the drive");
    assert!((at / p.peak_time_s - 1.0).abs() < 0.01, "tripped after {at} s");
    assert!(tripped.force_n.abs() < 1.0, "a tripped drive's force decays to nothing: {}", tripped.force_n);
    let (cool, at) = run(p.continuous_force_n, 10.0);
    assert!(at.is_none() && cool.heat == 0.0, "heat {}", cool.heat);
}
