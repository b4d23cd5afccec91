//! The rig engineer's commands: statics, ik, fk, with JSON output and errors for bad poses.

use std::process::Command;

use bridge::{kinematics, Rig};
use nalgebra::Vector6;
use serde_json::Value;

fn run(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_plant-emulator")).args(args).output().unwrap();
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

fn six(v: &Value) -> Vector6<f64> {
    Vector6::from_iterator(v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
}

#[test]
fn statics_json_balances_the_weight() {
    let (ok, out, err) = run(&["statics", "--pose", "0.1,0.1,2.5,0,0,0", "--json"]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    let forces = six(&v["forces_n"]);
    // Virtual work: τ·δq = δV for any small motion; check vertically with a finite difference of IK.
    let rig = Rig::paper();
    let pose = Vector6::new(0.1, 0.1, 2.5, 0.0, 0.0, 0.0);
    let mut up = pose;
    up[2] += 1e-6;
    let dq = kinematics::inverse_kinematics(&rig, &up).unwrap().strokes - kinematics::inverse_kinematics(&rig, &pose).unwrap().strokes;
    let work = forces.dot(&dq);
    let plat_only = rig.platform_mass_kg * rig.gravity_m_s2 * 1e-6;
    let all = (rig.platform_mass_kg + 6.0 * (rig.lower.mass_kg + rig.upper.mass_kg)) * rig.gravity_m_s2 * 1e-6;
    assert!(work > plat_only && work < all, "work {work} J for 1 µm up");
    assert!(v["jacobian_condition"].as_f64().unwrap() > 1.0);
}

#[test]
fn ik_and_fk_round_trip_through_the_command_line() {
    let (ok, out, err) = run(&["ik", "--pose", "0.2,-0.1,2.8,0.05,-0.03,0.02", "--json"]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    let q = six(&v["q_m"]);
    let l = six(&v["leg_lengths_m"]);
    let rig = Rig::paper();
    assert!((l - q).iter().all(|d| (d - rig.home_leg_length_m).abs() < 1e-12));
    let q_arg = q.iter().map(|x| format!("{x:.15}")).collect::<Vec<_>>().join(",");
    let (ok, out, err) = run(&["fk", "--q", &q_arg, "--json"]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    let pose = six(&v["pose"]);
    assert!((pose - Vector6::new(0.2, -0.1, 2.8, 0.05, -0.03, 0.02)).amax() < 1e-9, "{pose}");
}

#[test]
fn unreachable_and_malformed_inputs_fail_with_a_reason() {
    let (ok, _, err) = run(&["ik", "--pose", "0,0,6,0,0,0"]);
    assert!(!ok && err.contains("out of reach") && err.contains("leg 1"), "{err}");
    let (ok, _, err) = run(&["statics", "--pose", "0,0,2.5,0,0"]);
    assert!(!ok && err.contains("--pose") && err.contains("expected 6"), "{err}");
    let (ok, _, err) = run(&["fk", "--q", "1.1,-0.45,1.1,-0.45,1.1,-0.45"]);
    assert!(!ok && err.contains("converge"), "{err}");
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, bridge::rig::PAPER_RIG_TOML.replace("mass_kg = 1216.9", "mass_kg = -5")).unwrap();
    let (ok, _, err) = run(&["--rig", bad.to_str().unwrap(), "ik", "--pose", "0,0,2.5,0,0,0"]);
    assert!(!ok && err.contains("platform.mass_kg") && err.contains("bad.toml"), "{err}");
    // A flag of running the drives beside a calculation is refused (it was silently ignored).
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_plant-emulator")).args(["--bus", "udp", "statics", "--pose", "0.1,0.1,2.5,0,0,0"]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--bus runs the drives") && err.contains("statics"), "{err}");
}

/// The binary's own parser (`HIL_CLI_PARSE_ONLY`: its definition checked by clap's
/// `debug_assert`, every field read as a run reads them, then exit): (exit code, stdout, stderr).
fn parse_only(args: &[&str]) -> (Option<i32>, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_plant-emulator")).args(args).env(bridge::cli::PARSE_ONLY_ENV, "1").output().unwrap();
    (out.status.code(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

/// `--quirks` and `--serials` are lists in one value: they once aborted every start with clap's
/// "Mismatch between definition and access" (an `Option<Vec<T>>` whose parser returned the Vec).
#[test]
fn quirks_and_serials_parse_as_lists_of_one_value() {
    let (code, out, err) = parse_only(&["--bus", "udp", "--quirks", "fault-at-boot,slow-mode-switch:300,slow-sdo:15,quick-stop-option:2", "--lockstep"]);
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(out.trim(), "parsed: plant-emulator --bus=udp --lockstep --quirks=fault-at-boot,slow-mode-switch:300,slow-sdo:15,quick-stop-option:2");
    let (code, out, err) = parse_only(&["--bus", "udp", "--unconfigured", "--serials", "0x1001,0x1002,4099,0x1004,0x1005,0x1006"]);
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(out.trim(), "parsed: plant-emulator --bus=udp --serials=0x1001,0x1002,4099,0x1004,0x1005,0x1006 --unconfigured");
    // A calculation parses too (and refuses the drives' flags beside it, as a run does).
    assert_eq!(parse_only(&["statics", "--pose", "0.1,0.1,2.5,0,0,0", "--json"]).0, Some(0));
    let (code, _, err) = parse_only(&["--quirks", "fault-at-boot", "statics", "--pose", "0.1,0.1,2.5,0,0,0"]);
    assert!(code == Some(2) && err.contains("--quirks runs the drives"), "{code:?} {err}");
}

#[test]
fn a_bad_quirk_serial_or_plant_step_is_a_usage_error_naming_the_flag() {
    for (args, flag, what) in [
        (&["--bus", "udp", "--quirks", "fault-at-boot,no-such-quirk"][..], "--quirks", "no-such-quirk"),
        (&["--bus", "udp", "--serials", "0x1001,0xZZ"][..], "--serials", "0xZZ"),
        (&["--bus", "udp", "--plant-step", "0.002"][..], "--plant-step", "longer than 1 ms"),
        (&["--bus", "udp", "--plant-step=0"][..], "--plant-step", "0"),
    ] {
        let (code, _, err) = parse_only(args);
        assert_eq!(code, Some(2), "{args:?}: {err}");
        assert!(err.contains(flag) && err.contains(what), "{args:?}: {err}");
    }
    // The run itself names a list of the wrong length.
    let (ok, _, err) = run(&["--bus", "udp:239.74.163.250:20999", "--unconfigured", "--serials", "0x1001,0x1002", "--preflight-s", "0"]);
    assert!(!ok && err.contains("--serials: 2 serial numbers for 6 drives"), "{err}");
}
