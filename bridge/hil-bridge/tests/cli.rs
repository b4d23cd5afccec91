//! `hil-bridge` on the command line: send → dump over the UDP bus, candump log format, busload.

use std::process::{Command, Stdio};
use std::time::Duration;

fn exe() -> &'static str {
    env!("CARGO_BIN_EXE_hil-bridge")
}

#[test]
fn sent_frames_are_dumped_and_logged_in_candump_format() {
    let port = bridge::transport::private_port(std::process::id());
    let bus = format!("udp:239.74.163.78:{port}");
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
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

/// Each of these once panicked; each is now an error that names the argument: a bad frame exit
/// status 1, a bad flag value clap's usage error (status 2).
#[test]
fn bad_input_on_the_command_line_is_an_error_naming_the_argument() {
    let cases: &[(&[&str], &str, i32)] = &[
        (&["send", "--bus", "udp:239.74.163.79:20999", "123#aé0"], "whole bytes", 1),
        (&["dump", "--bus", "udp:239.74.163.79:20999", "--duration", "inf"], "--duration", 2),
        (&["monitor", "--duration", "inf"], "--duration", 2),
        (&["monitor", "--idle-timeout", "1e300"], "--idle-timeout", 2),
        (&["dump", "--bus", "udp:1.2.3.4:5"], "--bus", 2),
    ];
    for (args, what, status) in cases {
        let out = Command::new(exe()).args(*args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(*status), "{args:?}: {err}");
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

/// `hil-bridge sdo` against an SDO server on the UDP bus (the bridge's own server over a small
/// dictionary, in a thread): a segmented read of a name, an expedited write read back, a signed
/// read, a refused write named with its abort code, and bad arguments named before anything is sent.
#[test]
fn sdo_reads_and_writes_one_object_expedited_or_segmented() {
    use bridge::canopen::{BusConfig, Message};
    use bridge::sdo::{Access, DataType, Entry, ObjectDictionary, SdoServer};
    let port = bridge::transport::private_port(std::process::id() + 7);
    let bus = format!("udp:239.74.163.79:{port}");
    let mut server_end = bridge::transport::BusSpec::parse(&bus).unwrap().open().unwrap();
    let server = std::thread::spawn(move || {
        let config = BusConfig::default_six();
        let mut od = ObjectDictionary::new(vec![
            Entry::string(0x1008, 0, "Manufacturer device name", Access::Const, "leg drive 3 of the test bench"),
            Entry::number(0x1017, 0, "Producer heartbeat time", DataType::U16, Access::ReadWrite, 100, None),
            Entry::number(0x6064, 0, "Position actual value", DataType::I32, Access::ReadOnly, (-1234i32) as u32, None),
        ]);
        let mut sdo = SdoServer::new();
        while let Some(rx) = server_end.recv(Duration::from_secs(3)).unwrap() {
            if let Ok(Message::SdoRequest { node, payload }) = config.decode(&rx.frame) {
                if node.get() == 3 {
                    if let Some(answer) = sdo.serve(&mut od, &payload) {
                        server_end.send(&config.encode(&Message::SdoResponse { node, payload: answer })).unwrap();
                    }
                }
            }
        }
    });
    std::thread::sleep(Duration::from_millis(200));
    let sdo = |args: &[&str]| {
        let out = Command::new(exe()).args(["sdo", "--bus", &bus]).args(args).output().unwrap();
        (out.status.code(), String::from_utf8_lossy(&out.stdout).into_owned(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let (code, out, err) = sdo(&["read", "--node", "3", "0x1008:0"]);
    assert_eq!(code, Some(0), "{err}");
    assert!(out.contains("node 3 0x1008:0 = \"leg drive 3 of the test bench\" (29 bytes)"), "{out}");
    let (code, out, err) = sdo(&["write", "--node", "3", "0x1017:0", "250", "--type", "u16"]);
    assert_eq!(code, Some(0), "{err}");
    assert!(out.contains("written (2 bytes)"), "{out}");
    let (_, out, _) = sdo(&["read", "--node", "3", "0x1017:0"]);
    assert!(out.contains("= 0x00FA (250, 2 bytes)"), "{out}");
    let (_, out, _) = sdo(&["read", "--node", "3", "0x6064:0", "--type", "i32"]);
    assert!(out.contains("= -1234 (0xFFFFFB2E, 4 bytes)"), "{out}");
    let (code, _, err) = sdo(&["write", "--node", "3", "0x1008:0", "bench 3", "--type", "string"]);
    assert_eq!(code, Some(1));
    assert!(err.contains("0x1008") && err.contains("0x06010002") && err.contains("read-only"), "{err}");
    // A flag's bad value is clap's usage error (status 2); the rest fail the command (status 1).
    for (args, expect, status) in [
        (vec!["read", "--node", "3", "0x6041"], "INDEX:SUBINDEX", 1),
        (vec!["write", "--node", "3", "0x1017:0", "70000", "--type", "u16"], "outside", 1),
        (vec!["write", "--node", "3", "0x1017:0", "7"], "--type", 1),
        (vec!["read", "--node", "0", "0x1000:0"], "--node", 2),
        (vec!["read", "--node", "3", "0x1000:0", "--timeout-ms", "0"], "--timeout-ms", 2),
        (vec!["erase", "--node", "3", "0x1000:0"], "read or write", 1),
        (vec!["read", "--node", "9", "0x1000:0", "--timeout-ms", "100"], "no answer within 100 ms", 1),
    ] {
        let (code, _, err) = sdo(&args);
        assert_eq!(code, Some(status), "{args:?}: {err}");
        assert!(err.contains(expect), "{args:?}: {err}");
    }
    server.join().unwrap();
}

/// The binary's definition (clap's `debug_assert`) and its parser with every field read
/// (`HIL_CLI_PARSE_ONLY`; the docs' commands: tests/tests/hil/docs_commands.rs).
#[test]
fn every_subcommand_parses_with_the_definition_checked() {
    for args in [
        &["dump", "--bus", "udp", "--decode", "--count", "3"][..],
        &["send", "--bus", "udp", "123#DEADBEEF"],
        &["sdo", "--bus", "udp", "read", "--node", "3", "0x1018:1"],
        &["monitor", "--zenoh-connect", "tcp/127.0.0.1:7447", "--zenoh-connect", "tcp/127.0.0.1:7448"],
        &["relay", "--zenoh-listen", "tcp/0.0.0.0:7447"],
        &["csv", "record.bin"],
        &["busload", "--json"],
    ] {
        let out = Command::new(exe()).args(args).env(bridge::cli::PARSE_ONLY_ENV, "1").output().unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success() && stdout.starts_with(&format!("parsed: hil-bridge {}", args[0])), "{args:?}: {:?}\n{stdout}{}", out.status, String::from_utf8_lossy(&out.stderr));
    }
}
