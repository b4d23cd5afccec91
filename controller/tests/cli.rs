//! `controller sim` on the command line: JSON metrics, plots, and bad input rejected up front.

use std::process::Command;

use serde_json::Value;

fn run(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_controller")).args(args).output().unwrap();
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

#[test]
fn sim_json_has_the_table_3_metrics() {
    let (ok, out, err) = run(&["sim", "--law", "pid", "--duration", "1.5", "--json"]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["law"], "pid");
    assert_eq!(v["cycles"], 1500);
    assert_eq!(v["after_s"], 1.0);
    for key in ["max_abs_joint_error_m", "max_abs_sync_error", "max_abs_pose_error", "max_abs_force_n"] {
        let a = v[key].as_array().unwrap_or_else(|| panic!("{key}"));
        assert_eq!(a.len(), 6, "{key}");
        assert!(a.iter().all(|x| x.as_f64().unwrap().is_finite() && x.as_f64().unwrap() > 0.0), "{key}: {a:?}");
    }
}

#[test]
fn sim_all_writes_plots() {
    let dir = std::env::temp_dir().join(format!("sim-plots-{}", std::process::id()));
    let (ok, out, err) = run(&["sim", "--law", "all", "--duration", "1.2", "--plot", dir.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(out.contains("ftsm | paper") && out.contains("pid | paper"), "{out}");
    for stem in ["joint_errors", "sync_errors", "pose_errors", "forces"] {
        let svg = std::fs::read_to_string(dir.join(format!("{stem}.svg"))).unwrap();
        // One line per law in every panel.
        assert!(svg.contains("asstc") && svg.matches("<polyline").count() >= 18, "{stem}");
        assert!(dir.join(format!("{stem}.png")).exists());
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_gains_and_flags_are_rejected_before_anything_runs() {
    let dir = std::env::temp_dir().join(format!("gains-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("g.toml");
    std::fs::write(&bad, controller::gains::PAPER_GAINS_TOML.replace("alpha = 0.6 ", "alpha = 1.2 ")).unwrap();
    let (ok, out, err) = run(&["sim", "--gains", bad.to_str().unwrap(), "--json"]);
    assert!(!ok && out.is_empty() && err.contains("ftsm.alpha") && err.contains("g.toml"), "{err}");
    let (ok, _, err) = run(&["sim", "--law", "lqr"]);
    assert!(!ok && err.contains("unknown law"), "{err}");
    let (ok, _, err) = run(&["sim", "--duration=-1"]);
    assert!(!ok && err.contains("--duration"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// Each of these once panicked or aborted; each is now an error that names the argument, with
/// exit status 1 (a panic is 101, an abort a signal).
#[test]
fn bad_numbers_on_the_command_line_are_errors_naming_the_argument() {
    let cases: &[(&[&str], &str)] = &[
        (&["sim", "--duration", "1e9"], "--duration"),
        (&["sim", "--duration", "inf"], "--duration"),
        (&["sim", "--rate", "1e-300"], "--rate"),
        (&["sim", "--plant-step", "0.5"], "--plant-step"),
        (&["sim", "--feedback-delay-cycles", "1000"], "--feedback-delay-cycles"),
        (&["loop-bench", "--interval-us", "7000000", "--cycles", "1"], "--interval-us"),
        (&["run", "--bus", "udp", "--boot-timeout", "1e300"], "--boot-timeout"),
        (&["run", "--bus", "udp", "--duration", "NaN"], "--duration"),
        (&["run", "--bus", "udp", "--faults", "delay=0.5:99999999999"], "--faults"),
        (&["run", "--bus", "udp", "--nodes", "1,2,3,4,5,200"], "--nodes"),
    ];
    for (args, flag) in cases {
        let out = Command::new(env!("CARGO_BIN_EXE_controller")).args(*args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.contains(flag), "{args:?}: the error must name {flag}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}
