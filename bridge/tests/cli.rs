//! `hil-bridge` on the command line: send → dump over the UDP bus, candump log format, busload.

use std::process::{Command, Stdio};
use std::time::Duration;

fn exe() -> &'static str {
    env!("CARGO_BIN_EXE_hil-bridge")
}

#[test]
fn sent_frames_are_dumped_and_logged_in_candump_format() {
    let port = 20000 + (std::process::id() % 20000) as u16;
    let bus = format!("udp:239.74.163.78:{port}");
    let dir = std::env::temp_dir().join(format!("dump-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join("bus.log");
    let dump = Command::new(exe())
        .args(["dump", "--bus", &bus, "--count", "2", "--duration", "10", "--decode", "--log", log.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    for frame in ["183#0102030405060708", "183#01"] {
        let st = Command::new(exe()).args(["send", "--bus", &bus, frame]).status().unwrap();
        assert!(st.success());
    }
    let out = dump.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 2, "{stdout}");
    // (seconds.micros) channel id#data, then the CANopen meaning.
    assert!(lines[0].starts_with('(') && lines[0].contains(") udp 183#0102030405060708"), "{}", lines[0]);
    assert!(lines[0].contains("Feedback") && lines[0].contains("position: 67305985"), "{}", lines[0]);
    assert!(lines[1].contains("wrong") || lines[1].contains("expected 8"), "{}", lines[1]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("1 not decoded"));
    let logged = std::fs::read_to_string(&log).unwrap();
    assert_eq!(logged.lines().count(), 2);
    assert!(!logged.contains("Feedback"), "the log is plain candump format");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn busload_warns_and_suggests_what_fits() {
    let out = Command::new(exe()).args(["busload", "--bitrate", "1000000", "--json"]).output().unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["fits"], false);
    assert_eq!(v["cycle_worst_us"], 1435.0);
    let text = String::from_utf8_lossy(&Command::new(exe()).args(["busload"]).output().unwrap().stdout).to_string();
    assert!(text.contains("WARNING") && text.contains("CAN FD"), "{text}");
    let bad = Command::new(exe()).args(["send", "--bus", "udp", "1234#00"]).output().unwrap();
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("3 (standard) or 8"));
}

/// Each of these once panicked; each is now an error that names the argument, exit status 1.
#[test]
fn bad_input_on_the_command_line_is_an_error_naming_the_argument() {
    let cases: &[(&[&str], &str)] = &[
        (&["send", "--bus", "udp:239.74.163.79:40999", "123#aé0"], "whole bytes"),
        (&["dump", "--bus", "udp:239.74.163.79:40999", "--duration", "inf"], "--duration"),
        (&["monitor", "--duration", "inf"], "--duration"),
        (&["monitor", "--idle-timeout", "1e300"], "--idle-timeout"),
    ];
    for (args, what) in cases {
        let out = Command::new(exe()).args(*args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.contains(what), "{args:?}: the error must say {what}: {err}");
    }
}

#[test]
fn bus_timeline_says_which_profiles_fit_and_names_bad_ones() {
    let run = |args: &[&str]| Command::new(exe()).args(args).output().unwrap();
    let fd = run(&["bus-timeline", "--bus-model", "fd:1000000:5000000", "--cycles", "50", "--json"]);
    assert!(fd.status.success(), "{}", String::from_utf8_lossy(&fd.stderr));
    let v: serde_json::Value = serde_json::from_slice(&fd.stdout).unwrap();
    assert_eq!(v["missed_feedback_per_leg"], serde_json::json!([0, 0, 0, 0, 0, 0]));
    let classic = run(&["bus-timeline", "--bus-model", "classic:1000000", "--cycles", "50", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&classic.stdout).unwrap();
    assert!(v["missed_feedback_per_leg"].as_array().unwrap().iter().all(|m| m.as_u64().unwrap() > 0), "{v}");
    for bad in ["fd:1000000:100", "classic:-1", "can:1"] {
        let out = run(&["bus-timeline", "--bus-model", bad]);
        assert_eq!(out.status.code(), Some(1));
        assert!(String::from_utf8_lossy(&out.stderr).contains("--bus-model"), "{bad}");
    }
}
