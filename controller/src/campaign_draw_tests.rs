use super::*;
use crate::campaign::Campaign;
use crate::port::{PlantPort, Readings};
use crate::sim::SimulatedPlant;
use bridge::Rig;
use hexapod_plant::dynamics::PlantState;

fn campaign(parameters: &str) -> Result<Campaign, String> {
    Campaign::from_toml_str(&format!("laws = [\"pid\"]\nduration_s = 1.5\nruns = 20\nseed = 4\nactuator = \"ballscrew-servo\"\n[parameters]\n{parameters}"), "c.toml")
}

/// Each kind of parameter reaches what it names, and only that.
#[test]
fn each_parameter_reaches_what_it_names() {
    let c = campaign("actuator.leg.3.coulomb_n = { uniform = [100.0, 200.0] }\ngain_factor.pid.kp = { uniform = [0.9, 1.1] }\nstart_offset.z_m = { fixed = 0.02 }\nsensor.position_noise_m = { fixed = 1e-5 }\nsensor.lost_feedback_rate = { fixed = 0.01 }\n").unwrap();
    let names: Vec<&str> = c.parameters.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["actuator.leg.3.coulomb_n", "gain_factor.pid.kp", "sensor.lost_feedback_rate", "sensor.position_noise_m", "start_offset.z_m"]);
    let paper = Gains::paper();
    let s = c.setup(5, &paper).unwrap();
    let [coulomb, kp_factor, ..] = c.draw(5)[..] else { panic!() };
    let legs = s.options.actuator.unwrap();
    assert!(legs.leg(2).coulomb_n == coulomb && (100.0..200.0).contains(&coulomb), "leg 3 drawn");
    assert!((0..6).filter(|&i| i != 2).all(|i| legs.leg(i).coulomb_n == 150.0), "the other legs keep the preset's");
    assert_eq!(s.gains.pid.kp, paper.pid.kp * kp_factor);
    assert_eq!((s.gains.pid.kd, s.gains.ftsm), (paper.pid.kd, paper.ftsm), "the other gains stay");
    assert_eq!(s.start_offset, Vector6::new(0.0, 0.0, 0.02, 0.0, 0.0, 0.0));
    assert_eq!((s.options.sensor.position_sd_m, s.options.sensor.lost_rate), (1e-5, 0.01));
    assert_ne!(c.setup(5, &paper).unwrap().options.sensor.seed, c.setup(6, &paper).unwrap().options.sensor.seed, "each run its own noise");
    let row = crate::campaign::run_one(&c, &Rig::paper(), &paper, crate::laws::LawKind::Pid, 5).unwrap();
    assert!(row.max_joint_error_m > 1e-3, "{row:?}");
}

#[test]
fn a_parameter_that_names_nothing_is_refused_naming_it() {
    for (text, says) in [
        ("actuator.leg.7.coulomb_n = { fixed = 1.0 }\n", "parameters.actuator.leg.7.coulomb_n: is not a parameter"),
        ("gain_factor.lqr.k = { fixed = 1.0 }\n", "parameters.gain_factor.lqr.k: is not a parameter"),
        ("gain_factor.pid.kq = { fixed = 1.0 }\n", "gain_factor.pid.kq: the pid gains have no kq"),
        ("gain_factor.pid.kp = { fixed = -1.0 }\n", "gain_factor.pid.kp = -1: the gains it gives: "),
        ("plant_mass_scale = { fixed = 6.0 }\n", "plant_mass_scale 6 is outside 0.2..=5"),
        ("start_offset.z_m = { fixed = 5.0 }\n", "run 0: start_offset: "),
        ("sensor.lost_feedback_rate = { fixed = 1.5 }\n", "sensor.lost_feedback_rate 1.5 is a share: at most 1"),
        ("sensor.position_noise_m = { normal = [0.0, 1e-5] }\n", "sensor.position_noise_m -"),
        ("sensor.colour = { fixed = 1.0 }\n", "parameters.sensor.colour: is not a parameter"),
        ("start_offset.q_m = { fixed = 1.0 }\n", "parameters.start_offset.q_m: is not a parameter"),
        ("actuator.leg.2 = { fixed = 1.0 }\n", "parameters.actuator.leg.2: is not a parameter"),
    ] {
        let e = campaign(text).unwrap_err();
        assert!(e.contains("c.toml") && e.contains(says), "{text}: {e}");
    }
}

/// The sensors' noise against its definition: the reports of a platform held still scatter
/// about the truth with the standard deviations asked (then quantised as the PDO carries them),
/// the share asked is lost, and the same seed gives the same reports.
#[test]
fn the_sensors_noise_and_losses_are_what_they_say() {
    let rig = Rig::paper();
    let start = PlantState::at_rest(crate::trajectory::PaperTrajectory::new(None).pose(0.0).pose);
    let sensor = SensorNoise { position_sd_m: 2e-5, velocity_sd_m_s: 1e-3, lost_rate: 0.2, resolution_m: 0.0, seed: 9 };
    let reports = |sensor: SensorNoise| {
        let mut plant = SimulatedPlant::new(&rig, start, 1e-3, SimOptions { sensor, ..SimOptions::default() }).unwrap();
        let truth = plant.plant.measure().unwrap();
        let mut r = Readings::empty(0);
        let mut out = Vec::new();
        for k in 0..4000 {
            plant.read(k, &mut r).unwrap();
            out.extend(r.feedback.iter().enumerate().map(|(leg, s)| s.map(|s| (s.q - truth.q[leg], s.qd - truth.qd[leg]))));
        }
        out
    };
    let all = reports(sensor);
    let lost = all.iter().filter(|x| x.is_none()).count() as f64 / all.len() as f64;
    assert!((lost - 0.2).abs() < 0.01, "lost share {lost}");
    let kept: Vec<(f64, f64)> = all.iter().flatten().copied().collect();
    let stats = |f: fn(&(f64, f64)) -> f64| {
        let mean = kept.iter().map(f).sum::<f64>() / kept.len() as f64;
        (mean, (kept.iter().map(|x| (f(x) - mean).powi(2)).sum::<f64>() / kept.len() as f64).sqrt())
    };
    let ((mq, sq), (mv, sv)) = (stats(|x| x.0), stats(|x| x.1));
    assert!(mq.abs() < 1e-6 && (sq / 2e-5 - 1.0).abs() < 0.05, "position noise mean {mq:e}, sd {sq:e}");
    assert!(mv.abs() < 5e-5 && (sv / 1e-3 - 1.0).abs() < 0.05, "velocity noise mean {mv:e}, sd {sv:e}");
    assert_eq!(reports(sensor), all, "the same seed, the same reports");
    assert_ne!(reports(SensorNoise { seed: 10, ..sensor }), all);
    let quiet = reports(SensorNoise::default());
    assert!(quiet.iter().all(|x| *x == Some((0.0, 0.0))), "no noise: the truth as measured");
}

/// A payload reaches the plant and not the laws' model: PID, whose error grows with the plant's
/// mass (the sweep's), follows a heavier plant the worse.
#[test]
fn a_payload_weighs_on_the_plant_alone() {
    let c = Campaign::from_toml_str("laws = [\"pid\"]\nduration_s = 2.0\nruns = 2\n[parameters]\npayload.mass_kg = { discrete = [0.0, 300.0] }\npayload.inertia_kg_m2 = { fixed = 20.0 }\npayload.com_x_m = { fixed = 0.2 }\n", "p.toml").unwrap();
    let paper = Gains::paper();
    let runs: Vec<(f64, f64)> = (0..8)
        .map(|k| {
            let s = c.setup(k, &paper).unwrap();
            assert_eq!((s.options.payload.inertia_kg_m2, s.options.payload.com_m), (nalgebra::Vector3::from_element(20.0), nalgebra::Vector3::new(0.2, 0.0, 0.0)));
            let row = crate::campaign::run_one(&c, &Rig::paper(), &paper, crate::laws::LawKind::Pid, k).unwrap();
            (s.options.payload.mass_kg, row.max_joint_error_m)
        })
        .collect();
    let error_with = |mass: f64| runs.iter().filter(|r| r.0 == mass).map(|r| r.1).next().expect("both draws among 8 runs");
    assert!(error_with(300.0) > 1.05 * error_with(0.0), "{runs:?}");
    let e = Campaign::from_toml_str("laws = [\"pid\"]\nduration_s = 2.0\n[parameters]\npayload.mass_kg = { fixed = -1.0 }\n", "p.toml").unwrap_err();
    assert!(e.contains("p.toml: run 0: payload.mass_kg -1 must be >= 0"), "{e}");
}

/// A coarser encoder reports whole steps of its resolution, within half a step of the truth.
#[test]
fn a_coarse_resolution_reports_whole_steps() {
    let rig = Rig::paper();
    let start = PlantState::at_rest(crate::trajectory::PaperTrajectory::new(None).pose(0.0).pose);
    let sensor = SensorNoise { resolution_m: 1e-3, ..SensorNoise::default() };
    let mut plant = SimulatedPlant::new(&rig, start, 1e-3, SimOptions { sensor, ..SimOptions::default() }).unwrap();
    let truth = plant.plant.legs().unwrap();
    let count = plant.plant.scaling.position_m_per_increment;
    let mut r = Readings::empty(0);
    plant.read(0, &mut r).unwrap();
    for (leg, s) in r.feedback.iter().enumerate() {
        let q = s.unwrap().q;
        // A whole millimetre, as the PDO's count carries it (within half a count of it).
        assert!(((q * 1e3).round() - q * 1e3).abs() * 1e-3 <= count / 2.0 + 1e-15 && (q - truth.q[leg]).abs() <= 0.5e-3 + count, "leg {}: {q} (true {})", leg + 1, truth.q[leg]);
        assert!((q - truth.q[leg]).abs() > 10.0 * count, "leg {}: {q} is the PDO's count of the truth, not a millimetre step", leg + 1);
    }
}

/// A jittered delay: each sample's latch lies within half the jitter of the delay's, spread
/// evenly over it, and the law is told each sample's own lead; without jitter, the delay's.
#[test]
fn a_jittered_delay_latches_each_sample_where_it_says() {
    let rig = Rig::paper();
    let start = PlantState::at_rest(crate::trajectory::PaperTrajectory::new(None).pose(0.0).pose);
    let leads = |jitter: f64| {
        let options = SimOptions { feedback_delay_cycles: 1.5, feedback_jitter_cycles: jitter, sensor: SensorNoise { seed: 3, ..SensorNoise::default() }, ..SimOptions::default() };
        let mut plant = SimulatedPlant::new(&rig, start, 1e-3, options).unwrap();
        let mut r = Readings::empty(0);
        let mut out = Vec::new();
        for k in 0..2000 {
            plant.read(k, &mut r).unwrap();
            if k >= 3 {
                assert_eq!(r.latched_cycle, k - 1, "one whole period old, then the fraction");
                out.push(r.latched_lead_s / 1e-3);
            }
            plant.write(k, &Vector6::from_element(3000.0)).unwrap();
        }
        out
    };
    let jittered = leads(0.4);
    assert!(jittered.iter().all(|f| (0.3 - 1e-12..=0.7 + 1e-12).contains(f)), "within 0.5 ± 0.2");
    let mean = jittered.iter().sum::<f64>() / jittered.len() as f64;
    let below = jittered.iter().filter(|f| **f < 0.5).count() as f64 / jittered.len() as f64;
    assert!((mean - 0.5).abs() < 0.01 && (below - 0.5).abs() < 0.05, "mean {mean}, share below 0.5 {below}");
    assert!(leads(0.0).iter().all(|f| (f - 0.5).abs() < 1e-12));
    // At a whole-period delay the window cannot reach before the period: it lies after, [0, 0.4].
    let mut plant = SimulatedPlant::new(&rig, start, 1e-3, SimOptions { feedback_delay_cycles: 1.0, feedback_jitter_cycles: 0.4, ..SimOptions::default() }).unwrap();
    let fs: Vec<f64> = (1..2000).map(|k| plant.latch_fraction(k)).collect();
    let mean = fs.iter().sum::<f64>() / fs.len() as f64;
    assert!(fs.iter().all(|f| (0.0..=0.4).contains(f)) && (mean - 0.2).abs() < 0.01, "mean {mean}");
    let _ = plant.read(0, &mut Readings::empty(0));
    assert!(SimulatedPlant::new(&rig, start, 1e-3, SimOptions { feedback_jitter_cycles: 1.5, ..SimOptions::default() }).is_err());
}

/// Each jittered sample is the plant where it was at its own instant, t_k − (1 + f)·T: a plant
/// walked there on its own under the same held forces reads the same (to the PDO's count), and
/// one that assumed the delay's f instead does not.
#[test]
fn a_jittered_sample_is_the_plant_at_its_own_instant() {
    let rig = Rig::paper();
    let start = PlantState::at_rest(crate::trajectory::PaperTrajectory::new(None).pose(0.0).pose);
    let options = SimOptions { feedback_delay_cycles: 1.5, feedback_jitter_cycles: 0.4, sensor: SensorNoise { seed: 3, ..SensorNoise::default() }, ..SimOptions::default() };
    let mut plant = SimulatedPlant::new(&rig, start, 1e-3, options).unwrap();
    let forces = Vector6::from_element(3000.0);
    let mut reference = hexapod_plant::Plant::new(&rig, start, hexapod_plant::DEFAULT_STEP_S, true);
    let applied = reference.applied_forces(&forces);
    let (mut at_s, mut r) = (0.0, Readings::empty(0));
    let (mut worst, mut worst_if_fixed) = (0.0f64, 0.0f64);
    for k in 0..300 {
        plant.read(k, &mut r).unwrap();
        if k >= 3 {
            let instant = r.latched_cycle as f64 * 1e-3 - r.latched_lead_s;
            reference.advance(&applied, instant - at_s).unwrap();
            at_s = instant;
            let truth = reference.measure().unwrap();
            let seen = r.feedback[0].unwrap().q;
            worst = worst.max((seen - truth.q[0]).abs());
            let fixed = r.latched_cycle as f64 * 1e-3 - 0.5e-3;
            worst_if_fixed = worst_if_fixed.max((seen - truth.q[0] - truth.qd[0] * (fixed - instant)).abs());
        }
        plant.write(k, &forces).unwrap();
    }
    let count = reference.scaling.position_m_per_increment;
    assert!(worst <= 2.0 * count, "a sample {worst:e} m off the plant at its instant");
    assert!(worst_if_fixed > 50.0 * count, "the delay's own f would read {worst_if_fixed:e} m off: the jitter must show");
}
