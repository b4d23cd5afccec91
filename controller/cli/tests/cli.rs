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
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
    let (ok, out, err) = run(&["sim", "--law", "all", "--duration", "1.2", "--plot", dir.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(out.contains("ftsm | paper") && out.contains("pid | paper"), "{out}");
    for stem in ["joint_errors", "sync_errors", "pose_errors", "forces"] {
        let svg = std::fs::read_to_string(dir.join(format!("{stem}.svg"))).unwrap();
        // One line per law in every panel.
        assert!(svg.contains("asstc") && svg.matches("<polyline").count() >= 18, "{stem}");
        assert!(dir.join(format!("{stem}.png")).exists());
    }
}

#[test]
fn bad_gains_and_flags_are_rejected_before_anything_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
    let bad = dir.join("g.toml");
    std::fs::write(&bad, controller::gains::PAPER_GAINS_TOML.replace("alpha = 0.6 ", "alpha = 1.2 ")).unwrap();
    let (ok, out, err) = run(&["sim", "--gains", bad.to_str().unwrap(), "--json"]);
    assert!(!ok && out.is_empty() && err.contains("ftsm.alpha") && err.contains("g.toml"), "{err}");
    let (ok, _, err) = run(&["sim", "--law", "lqr"]);
    assert!(!ok && err.contains("unknown law"), "{err}");
    let (ok, _, err) = run(&["sim", "--duration=-1"]);
    assert!(!ok && err.contains("--duration"), "{err}");
}

/// Each of these once panicked or aborted; each is now clap's usage error that names the
/// argument, with exit status 2 (a panic is 101, an abort a signal; a failed run is 1).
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
        (&["run", "--bus", "udp", "--law", "lqr"], "--law"),
        (&["run", "--bus", "nonsense"], "--bus"),
        // The bus file names the nodes: --nodes beside it is refused, never ignored.
        (&["run", "--bus", "udp", "--bus-config", "protocol/bus-default.toml", "--nodes", "1,2,3,4,5,6"], "--nodes"),
        (&["sweep", "--delays", "0,x"], "--delays"),
        (&["sim", "--drive-tx-order", "lifo"], "--drive-tx-order"),
    ];
    for (args, flag) in cases {
        let out = Command::new(env!("CARGO_BIN_EXE_controller")).args(*args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(flag), "{args:?}: the error must name {flag}: {err}");
        assert!(err.starts_with("error: "), "{args:?}: clap's error: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn sim_on_a_modelled_bus_rejects_bad_profiles_naming_the_argument() {
    for (spec, says) in [
        ("classic", "unknown profile"),
        ("token-ring:4000000", "unknown profile"),
        ("classic:0", "bitrate"),
        ("classic:abc", "not a number"),
        ("fd:1000000:9000000", "8 Mbit/s"),
        ("fd:1000000:500000", "between the nominal rate"),
        ("two-bus:fd:1000000", "unknown profile"),
    ] {
        let (ok, _, err) = run(&["sim", "--bus-model", spec, "--duration", "0.1"]);
        assert!(!ok, "{spec} accepted");
        assert!(err.contains("--bus-model") && err.contains(says), "{spec}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    let (ok, _, err) = run(&["sim", "--bus-log", "/tmp/x.log", "--duration", "0.1"]);
    assert!(!ok && err.contains("required arguments were not provided") && err.contains("--bus-model"), "{err}");
    let (ok, _, err) = run(&["sim", "--bus-model", "classic:1000000", "--feedback-delay-cycles", "1"]);
    assert!(!ok && err.contains("cannot be used with") && err.contains("--feedback-delay-cycles") && err.contains("--bus-model"), "{err}");
    let (ok, _, err) = run(&["sim", "--bus-model", "classic:1000000", "--drive-latency-us=-3"]);
    assert!(!ok && err.contains("--drive-latency-us"), "{err}");
}

/// Two runs with the same arguments write byte-identical JSON, trace and bus files.
#[test]
fn sim_on_a_modelled_bus_is_deterministic_to_the_byte() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
    let mut outputs = Vec::new();
    for k in 0..2 {
        let p = |name: &str| dir.join(format!("{k}-{name}")).to_str().unwrap().to_string();
        let (ok, json, err) = run(&[
            "sim", "--law", "ftsm", "--bus-model", "two-bus:classic:1000000", "--duration", "0.3", "--json",
            "--trace", &p("trace.csv"), "--bus-log", &p("bus.log"), "--bus-csv", &p("bus.csv"),
        ]);
        assert!(ok, "{err}");
        let files: Vec<Vec<u8>> = ["trace.csv", "bus.log", "bus.csv"].iter().map(|f| std::fs::read(p(f)).unwrap()).collect();
        outputs.push((json, files));
    }
    assert_eq!(outputs[0], outputs[1]);
    let v: Value = serde_json::from_str(&outputs[0].0).unwrap();
    assert_eq!(v["bus_model"], "two-bus:classic:1000000");
    assert_eq!(v["missed_feedback"], 0);
    assert!(v["bus_load"].as_f64().unwrap() > 0.5, "{}", v["bus_load"]);
    assert!(v["latency_us"]["bus_rtt"]["p99"].as_f64().unwrap() > 100.0);
    let log = String::from_utf8(outputs[0].1[1].clone()).unwrap();
    assert!(log.lines().next().unwrap().starts_with('(') && log.contains(" can1 ") && log.contains("080#"), "{}", &log[..200]);
    let csv = String::from_utf8(outputs[0].1[2].clone()).unwrap();
    assert!(csv.starts_with("bus,queued_s,start_s,end_s,id,dlc,data,bits,node,fd,brs,bit_error_at\n"));
}

#[test]
fn sim_on_a_modelled_bus_rejects_bad_node_timing_and_bit_error_rates() {
    let (ok, _, err) = run(&["sim", "--bus-model", "fd:1000000:5000000", "--bit-error-rate", "0.5"]);
    assert!(!ok && err.contains("--bit-error-rate"), "{err}");
    let (ok, _, err) = run(&["sim", "--bus-model", "fd:1000000:5000000", "--timing-hlog", "/nonexistent/latency.hlog"]);
    assert!(!ok && err.contains("--timing-hlog /nonexistent/latency.hlog"), "{err}");
    let junk = tempfile::Builder::new().suffix(".hlog").tempfile().unwrap();
    std::fs::write(junk.path(), "Tag=period,0.0,1.0,1.0,AAAA\n").unwrap();
    let (ok, _, err) = run(&["sim", "--bus-model", "fd:1000000:5000000", "--timing-hlog", junk.path().to_str().unwrap()]);
    assert!(!ok && err.contains("--timing-hlog") && !err.contains("panicked"), "{err}");
}

#[test]
fn sim_takes_a_fractional_feedback_delay_and_rejects_a_bad_one() {
    let (ok, out, err) = run(&["sim", "--law", "asstc", "--duration", "0.2", "--feedback-delay-cycles", "0.3", "--json"]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["feedback_delay_cycles"], 0.3);
    for bad in ["-1", "65", "NaN", "x"] {
        let (ok, _, err) = run(&["sim", "--duration", "0.1", &format!("--feedback-delay-cycles={bad}")]);
        assert!(!ok && (err.contains("--feedback-delay-cycles") || err.contains("invalid value")), "{bad}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

/// A sweep spread over machines: `--list` numbers the grid, `--point K` runs one point (one
/// task), `--merge` joins the tasks' rows; the result is the one-process sweep's CSV to the byte.
#[test]
fn a_sweep_run_point_by_point_and_merged_equals_the_sweep_run_at_once() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
    let grid = ["--laws", "ftsm,pid", "--delays", "0,1", "--mass-scales", "1", "--duration", "0.4"];
    let whole = dir.join("whole.csv");
    let (ok, _, err) = run(&[&["sweep"][..], &grid, &["--csv", whole.to_str().unwrap()]].concat());
    assert!(ok, "{err}");
    let (ok, list, err) = run(&[&["sweep"][..], &grid, &["--list"]].concat());
    assert!(ok, "{err}");
    assert_eq!(list.lines().collect::<Vec<_>>(), ["0 ftsm 0 1", "1 ftsm 1 1", "2 pid 0 1", "3 pid 1 1"]);
    let mut parts = Vec::new();
    for k in 0..4 {
        let part = dir.join(format!("{k}.csv"));
        let (ok, _, err) = run(&[&["sweep"][..], &grid, &["--point", &k.to_string(), "--csv", part.to_str().unwrap()]].concat());
        assert!(ok, "{err}");
        parts.push(part.to_str().unwrap().to_string());
    }
    let merged = dir.join("merged.csv");
    let mut args = vec!["sweep", "--csv", merged.to_str().unwrap(), "--merge"];
    args.extend(parts.iter().map(String::as_str));
    let (ok, table, err) = run(&args);
    assert!(ok, "{err}");
    assert_eq!(table.lines().filter(|l| l.contains("completed")).count(), 4, "{table}");
    assert_eq!(std::fs::read_to_string(&merged).unwrap(), std::fs::read_to_string(&whole).unwrap());
    let (ok, _, err) = run(&[&["sweep"][..], &grid, &["--point", "4"]].concat());
    assert!(!ok && err.contains("--point 4: the grid has 4 points"), "{err}");
    std::fs::write(dir.join("bad.csv"), "ftsm,0,1,x\n").unwrap();
    let (ok, _, err) = run(&["sweep", "--merge", dir.join("bad.csv").to_str().unwrap()]);
    assert!(!ok && err.contains("bad.csv:1"), "{err}");
}

/// `controller sweep`: every grid point a row of the table and the CSV (the same run as `sim`
/// with those flags), the plot written, and bad lists rejected naming the flag.
#[test]
fn sweep_runs_the_grid_and_writes_its_csv_and_plot() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
    let csv = dir.join("grid.csv");
    let (ok, out, err) = run(&["sweep", "--laws", "ftsm,ftsm-dc", "--delays", "0,1", "--mass-scales", "1,1.2", "--duration", "1.2", "--csv", csv.to_str().unwrap(), "--plot", dir.to_str().unwrap(), "--jobs", "2"]);
    assert!(ok, "{err}");
    let text = std::fs::read_to_string(&csv).unwrap();
    let rows: Vec<&str> = text.lines().collect();
    assert_eq!(rows[0], controller::sweep::CSV_HEADER);
    assert_eq!(rows.len(), 1 + 2 * 2 * 2, "{text}");
    assert!(out.lines().filter(|l| l.contains("completed")).count() == 8, "{out}");
    // A grid point is the sim run with the same flags.
    let (ok, sim_out, err) = run(&["sim", "--law", "ftsm-dc", "--feedback-delay-cycles", "1", "--plant-mass-scale", "1.2", "--duration", "1.2", "--json"]);
    assert!(ok, "{err}");
    let sim: Value = serde_json::from_str(&sim_out).unwrap();
    let row = rows.iter().find(|r| r.starts_with("ftsm-dc,1,1.2,")).unwrap();
    let step: f64 = row.split(',').nth(3).unwrap().parse().unwrap();
    assert!((step - sim["mean_abs_force_step_n"].as_f64().unwrap()).abs() < 1e-5, "{row} vs {sim_out}");
    assert!(std::fs::read_to_string(dir.join("sweep.svg")).unwrap().contains("ftsm-dc"));
    for (args, flag) in [
        (vec!["sweep", "--delays", "0,x"], "--delays"),
        (vec!["sweep", "--delays", "99"], "--delays"),
        (vec!["sweep", "--mass-scales", "0"], "--mass-scales"),
        (vec!["sweep", "--laws", "ftsm,lqr"], "--laws"),
        (vec!["sweep", "--jobs", "0"], "--jobs"),
        (vec!["sim", "--plant-mass-scale", "nan"], "--plant-mass-scale"),
        (vec!["sim", "--plant-mass-scale", "1.2", "--bus-model", "fd:1000000:5000000"], "--plant-mass-scale"),
    ] {
        let (ok, _, err) = run(&args);
        assert!(!ok && err.contains(flag), "{args:?}: {err}");
    }
}

/// A bad bus configuration file is rejected before any bus is opened, naming the file and field.
#[test]
fn run_rejects_a_bad_bus_config_before_anything_moves() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
    let bad = dir.join("bus.toml");
    std::fs::write(&bad, bridge::bus_file::DEFAULT_BUS_TOML.replacen("polarity = 1", "polarity = 0", 1)).unwrap();
    let (ok, _, err) = run(&["run", "--bus", "udp:239.74.163.91:21001", "--bus-config", bad.to_str().unwrap(), "--duration", "0.1"]);
    assert!(!ok && err.contains("--bus-config") && err.contains("bus.toml") && err.contains("drive.polarity (node 1)"), "{err}");
    let (ok, _, err) = run(&["run", "--bus", "udp:239.74.163.91:21001", "--bus-config", "protocol/none.toml"]);
    assert!(!ok && err.contains("none.toml") && err.contains("cannot read"), "{err}");
    let (ok, _, err) = run(&["run", "--bus", "udp:239.74.163.91:21001", "--bus-config", bad.to_str().unwrap(), "--nodes", "1,2,3,4,5,7"]);
    assert!(!ok && err.contains("'--bus-config <BUS_CONFIG>' cannot be used with '--nodes <NODES>'"), "{err}");
}

/// `controller report` reads back what `--json` printed (one run, or the array of `--law all`),
/// and refuses a file that is no run summary, naming it.
#[test]
fn report_reads_back_the_summaries_sim_prints() {
    let tmp = tempfile::tempdir().unwrap();
    let one = tmp.path().join("pid.json");
    let all = tmp.path().join("all.json");
    let (ok, out, err) = run(&["sim", "--law", "pid", "--duration", "1.2", "--json"]);
    assert!(ok, "{err}");
    std::fs::write(&one, &out).unwrap();
    let (ok, out, err) = run(&["sim", "--law", "all", "--duration", "1.1", "--json"]);
    assert!(ok, "{err}");
    std::fs::write(&all, &out).unwrap();
    let (ok, table, err) = run(&["report", one.to_str().unwrap(), all.to_str().unwrap()]);
    assert!(ok, "{err}");
    // Five runs side by side: pid, then ftsm, ftsm-dc, asstc, pid.
    assert_eq!(table.lines().next().unwrap(), "Max |error| for t >= 1 s (Table 3 analogue: this run | paper)");
    let columns: Vec<&str> = table.lines().nth(1).unwrap().split_whitespace().filter(|w| !["quantity", "|", "paper"].contains(w)).collect();
    assert_eq!(columns, ["pid", "ftsm", "ftsm-dc", "asstc", "pid"], "{table}");
    let bad = tmp.path().join("bad.json");
    std::fs::write(&bad, r#"{"law": "ftsm"}"#).unwrap();
    let (ok, _, err) = run(&["report", bad.to_str().unwrap()]);
    assert!(!ok && err.contains("bad.json") && err.contains("not a run summary"), "{err}");
}

/// `--replay-timing` on the recorded run in `assets/replay/`: the summary names what was replayed
/// and taken out, and bad timing input is an error naming the file, the line and the column.
#[test]
fn sim_replays_a_recorded_timing_and_rejects_bad_timing_files() {
    let assets = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/replay");
    let controller = assets.join("ftsm-dc-controller-timing.csv");
    let drives = assets.join("ftsm-dc-drive-timing.csv");
    let (c, d) = (controller.to_str().unwrap(), drives.to_str().unwrap());
    let (ok, out, err) = run(&["sim", "--law", "ftsm", "--duration", "1.2", "--json", "--replay-timing", c, "--drive-timing", d, "--replay-remove", "latch,resolution"]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    let replay = &v["replay"];
    assert_eq!(replay["removed"], serde_json::json!(["latch", "resolution"]));
    let (told, true_age) = (replay["mean_told_age_s"].as_f64().unwrap(), replay["mean_true_age_s"].as_f64().unwrap());
    assert!(told > 0.0 && told < 1e-3 && true_age > 0.0 && true_age < 1e-3, "{replay}");

    let (ok, _, err) = run(&["sim", "--duration", "3", "--replay-timing", c]);
    assert!(!ok && err.contains("2000 cycles; the run needs 3000"), "{err}");
    let (ok, _, err) = run(&["sim", "--replay-timing", c, "--replay-remove", "wobble"]);
    assert!(!ok && err.contains("--replay-remove") && err.contains("told-age, age-error"), "{err}");
    let (ok, _, err) = run(&["sim", "--replay-timing", c, "--feedback-delay-cycles", "1"]);
    assert!(!ok && err.contains("cannot be used with"), "{err}");

    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("bad.csv");
    let text = std::fs::read_to_string(&controller).unwrap().replacen("\n1,", "\n1,x", 1);
    std::fs::write(&bad, text).unwrap();
    let (ok, _, err) = run(&["sim", "--duration", "1", "--replay-timing", bad.to_str().unwrap()]);
    assert!(!ok && err.contains("bad.csv") && err.contains("line 5") && err.contains("sync_sent_us"), "{err}");
    // The drives' file of another run: no SYNC near the controller's.
    let shifted = tmp.path().join("other-run.csv");
    let other: String = std::fs::read_to_string(&drives)
        .unwrap()
        .lines()
        .map(|l| match l.split_once(',') {
            Some((ns, rest)) if ns.bytes().all(|b| b.is_ascii_digit()) => format!("{},{rest}\n", ns.parse::<u64>().unwrap() + 7_000_000_000),
            _ => format!("{l}\n"),
        })
        .collect();
    std::fs::write(&shifted, other).unwrap();
    let (ok, _, err) = run(&["sim", "--duration", "1", "--replay-timing", c, "--drive-timing", shifted.to_str().unwrap()]);
    assert!(!ok && err.contains("are the two files from one run?"), "{err}");
}

/// `--mcap` writes a finished recording (its summary section's magic at the end) of one law;
/// with `--law all` it is refused, naming the flag. Its content is checked against the trace by
/// an independent reader in scripts/test.sh (scripts/check_mcap.py).
#[test]
fn sim_writes_an_mcap_recording_of_one_law() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("run.mcap");
    let (ok, _, err) = run(&["sim", "--law", "pid", "--duration", "1.2", "--mcap", path.to_str().unwrap()]);
    assert!(ok, "{err}");
    let bytes = std::fs::read(&path).unwrap();
    let magic = b"\x89MCAP0\r\n";
    assert!(bytes.starts_with(magic) && bytes.ends_with(magic), "{} bytes, not a finished MCAP file", bytes.len());
    let (ok, _, err) = run(&["sim", "--law", "all", "--duration", "1.2", "--mcap", path.to_str().unwrap()]);
    assert!(!ok && err.contains("--mcap") && err.contains("one law"), "{err}");
    let (ok, _, err) = run(&["sim", "--law", "pid", "--duration", "1.2", "--mcap", "/nonexistent-dir/run.mcap"]);
    assert!(!ok && err.contains("--mcap /nonexistent-dir/run.mcap"), "{err}");
}

/// A start-up that fails (no drive answers) still leaves its capture: what the controller sent
/// while it waited, readable as pcap.
#[test]
fn a_failed_start_up_leaves_its_bus_capture() {
    let tmp = tempfile::tempdir().unwrap();
    let pcap = tmp.path().join("start-up.pcap");
    let bus = format!("udp:239.74.163.92:{}", bridge::transport::private_port(std::process::id()));
    let (ok, _, err) = run(&["run", "--bus", &bus, "--boot-timeout", "0.3", "--preflight-s", "0", "--no-probe", "--no-telemetry", "--bus-pcap", pcap.to_str().unwrap()]);
    assert!(!ok && err.contains("start-up:") && err.contains("the start-up's frames"), "{err}");
    let frames = bridge::pcap::parse(&std::fs::read(&pcap).unwrap()).unwrap();
    assert!(!frames.is_empty() && frames.windows(2).all(|w| w[0].0 <= w[1].0), "{} frames", frames.len());
    // Stamped in wall time (this century), not on the monotonic clock.
    assert!(frames[0].0 > 1_600_000_000_000_000_000, "{}", frames[0].0);
}

/// The binary's definition (clap's `debug_assert`) and its parser with every field read, for each
/// subcommand (`HIL_CLI_PARSE_ONLY`; the docs' commands: tests/tests/hil/docs_commands.rs).
#[test]
fn every_subcommand_parses_with_the_definition_checked() {
    for args in [
        &["sim", "--law", "all", "--duration", "1"][..],
        &["sweep", "--laws", "ftsm,pid", "--delays", "0,1", "--mass-scales", "0.8,1"],
        &["run", "--bus", "udp", "--law", "ftsm-dc", "--lockstep"],
        &["check", "--bus", "udp"],
        &["commission", "--bus", "udp", "--bus-config", "protocol/bus-commission.toml", "--store"],
        &["report", "a.json", "b.json"],
        &["attribute", "run.json", "--drives", "emulator.json"],
        &["judge-run", "--law", "ftsm", "--summary", "s.json", "--status", "1", "--strict"],
        &["judge-run", "--conclude", "steps.jsonl"],
        &["loop-bench"],
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_controller")).args(args).env(bridge::cli::PARSE_ONLY_ENV, "1").output().unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success() && stdout.starts_with(&format!("parsed: controller {}", args[0])), "{args:?}: {:?}\n{stdout}{}", out.status, String::from_utf8_lossy(&out.stderr));
    }
}

/// `judge-run` answers the demo by its exit status (scripts/demo.sh acts on it): 4 when there is
/// no summary to judge, 1 for an early end that is not the host's, 0 for a completed run; its
/// `--conclude` gives the demo's exit status from the steps recorded; a bad file is a usage
/// error naming the flag.
#[test]
fn judge_run_answers_the_demo_by_its_exit_status() {
    let dir = tempfile::tempdir().unwrap();
    let path = |name: &str| dir.path().join(name).display().to_string();
    let judge = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_controller")).arg("judge-run").args(args).output().unwrap();
        (out.status.code(), String::from_utf8_lossy(&out.stdout).into_owned(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let steps = path("steps.jsonl");
    std::fs::write(path("controller.log"), "controller: error: --bus: no such interface\n").unwrap();
    let (code, out, _) = judge(&["--law", "pid", "--summary", &path("missing.json"), "--status", "1", "--controller-log", &path("controller.log"), "--record", &steps]);
    assert_eq!(code, Some(4), "{out}");
    assert!(out.contains("controller run (pid) failed:") && out.contains("no such interface"), "{out}");
    // A real summary (an offline run's: no real-time part, so no stall probes to blame the host).
    let (ok, summary, err) = run(&["sim", "--law", "ftsm", "--duration", "0.2", "--json"]);
    assert!(ok, "{err}");
    std::fs::write(path("run.json"), &summary).unwrap();
    let (code, out, _) = judge(&["--law", "ftsm", "--summary", &path("run.json"), "--status", "0", "--record", &steps]);
    assert_eq!(code, Some(0), "{out}");
    assert!(out.contains("ftsm: the run completed"), "{out}");
    let (code, out, _) = judge(&["--law", "ftsm", "--summary", &path("run.json"), "--status", "1", "--record", &steps]);
    assert_eq!(code, Some(1), "{out}");
    assert!(out.contains("who held the loop: no stall probes ran") && out.contains("it is ours"), "{out}");
    let (code, out, _) = judge(&["--conclude", &steps]);
    assert_eq!(code, Some(1), "{out}");
    assert!(out.starts_with("demo: ") && out.contains("NOT as designed"), "{out}");
    std::fs::write(&steps, "{\"law\":\"ftsm\",\"fallback\":false,\"next\":\"fallback\"}\n{\"law\":\"ftsm\",\"fallback\":true,\"next\":\"stands\"}\n").unwrap();
    let (code, out, _) = judge(&["--conclude", &steps]);
    assert_eq!(code, Some(0), "a host-attributed stop whose lockstep run completed: {out}");
    std::fs::write(&steps, "not json\n").unwrap();
    let (code, _, err) = judge(&["--conclude", &steps]);
    assert!(code == Some(2) && err.contains("--conclude") && err.contains("line 1"), "{code:?} {err}");
    std::fs::write(path("bad.json"), "{}").unwrap();
    let (code, _, err) = judge(&["--law", "ftsm", "--summary", &path("bad.json"), "--status", "1"]);
    assert!(code == Some(2) && err.contains("--summary") && err.contains("not a run summary"), "{code:?} {err}");
}

/// The columns of a trace CSV by name.
fn trace_columns(path: &std::path::Path, names: &[&str]) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let index: Vec<usize> = names.iter().map(|n| header.iter().position(|h| h == n).unwrap_or_else(|| panic!("no column {n} in {header:?}"))).collect();
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    index.iter().map(|&i| rows.iter().map(|r| r[i]).collect()).collect()
}

/// `--actuator ideal` is the plant without actuators to the byte (table and trace); the
/// ball-screw preset's trace adds the force each drive delivered into its screw, which follows
/// the command (quantised as the RPDO carries it, cut at the drive's peak) as a second-order
/// loop of the preset's bandwidth and damping does: integrated here on its own, from the trace's
/// commands alone.
#[test]
fn the_ideal_actuator_changes_nothing_and_the_ballscrew_one_delivers_its_forces_late() {
    let tmp = tempfile::tempdir().unwrap();
    let path = |n: &str| tmp.path().join(n);
    let (ok, plain, err) = run(&["sim", "--law", "all", "--duration", "1.2"]);
    assert!(ok, "{err}");
    let (ok, ideal, err) = run(&["sim", "--law", "all", "--duration", "1.2", "--actuator", "ideal"]);
    assert!(ok, "{err}");
    assert_eq!(plain, ideal);
    for (name, extra) in [("plain.csv", None), ("ideal.csv", Some("ideal")), ("screw.csv", Some("ballscrew-servo"))] {
        let file = path(name);
        let mut args = vec!["sim", "--law", "asstc", "--duration", "1.2", "--trace", file.to_str().unwrap()];
        args.extend(extra.iter().flat_map(|a| ["--actuator", a]));
        let (ok, _, err) = run(&args);
        assert!(ok, "{name}: {err}");
    }
    assert_eq!(std::fs::read(path("plain.csv")).unwrap(), std::fs::read(path("ideal.csv")).unwrap());
    // With a fractional feedback delay each period is stepped in two parts, the latch between:
    // the delivered force is still the whole period's mean.
    let (ok, _, err) = run(&["sim", "--law", "asstc", "--duration", "1.2", "--feedback-delay-cycles", "0.3", "--actuator", "ballscrew-servo", "--trace", path("screw-late.csv").to_str().unwrap()]);
    assert!(ok, "{err}");
    // The preset: 1 kHz, damping 0.7, peak 13 460 N, efficiency 0.9; the RPDO's force unit 10 N.
    let (w, z, peak, eta, period) = (std::f64::consts::TAU * 1000.0, 0.7, 13_460.0, 0.9, 1e-3);
    // The time at the force limit the summary gives: the cycles in which some leg's command (as
    // the RPDO carries it) reached the peak, counted here from the trace.
    let commands = trace_columns(&path("screw.csv"), &["force1", "force2", "force3", "force4", "force5", "force6"]);
    let at_limit = (0..commands[0].len()).filter(|&k| commands.iter().any(|c| ((c[k] / 10.0).round() * 10.0).abs() >= peak)).count();
    let (ok, out, err) = run(&["sim", "--law", "asstc", "--duration", "1.2", "--actuator", "ballscrew-servo", "--json"]);
    assert!(ok, "{err}");
    let summary: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(summary["actuator"], "ballscrew-servo");
    let reported = summary["time_at_force_limit_s"].as_f64().unwrap();
    assert!(at_limit > 0 && (reported - at_limit as f64 * period).abs() < 1e-9, "summary {reported} s, trace {at_limit} cycles");
    let (_, plain_json, _) = run(&["sim", "--law", "asstc", "--duration", "1.2", "--json"]);
    assert!(!plain_json.contains("time_at_force_limit_s") && !plain_json.contains("\"actuator\""), "{plain_json}");
    for (trace, leg) in ["screw.csv", "screw-late.csv"].into_iter().flat_map(|t| (1..=6).map(move |leg| (t, leg))) {
        let cols = trace_columns(&path(trace), &[&format!("force{leg}"), &format!("delivered{leg}")]);
        let (u, d) = (&cols[0], &cols[1]);
        let steps = 20_000;
        let h = period / steps as f64;
        let (mut f, mut rate) = (0.0f64, 0.0f64);
        let mut worst = (0.0f64, 0);
        let mut saturated = 0;
        for k in 0..u.len() {
            let command = ((u[k] / 10.0).round() * 10.0).clamp(-peak, peak);
            saturated += usize::from(command.abs() == peak);
            let mut mean = 0.0;
            for _ in 0..steps {
                // Semi-implicit Euler at 50 ns.
                rate += (w * w * (command - f) - 2.0 * z * w * rate) * h;
                f += rate * h;
                mean += f / steps as f64;
            }
            // From 20 ms on the start (the loop held the platform before) has died out.
            if k >= 20 && (d[k] - eta * mean).abs() > worst.0 {
                worst = ((d[k] - eta * mean).abs(), k);
            }
        }
        println!("{trace} leg {leg}: delivered against the loop integrated here: worst {:.1} N at cycle {}; {saturated} cycles at the peak", worst.0, worst.1);
        assert!(worst.0 < 3.0, "{trace} leg {leg}: {} N off at cycle {}", worst.0, worst.1);
    }
    let (ok, _, err) = run(&["sim", "--actuator", "no-such-actuator.toml"]);
    assert!(!ok && err.contains("--actuator: no-such-actuator.toml: cannot read") && err.contains("ballscrew-servo"), "{err}");
}

/// The limit: an actuator with a fast, well-damped force loop, a light rotor on a stiff, damped
/// screw, no friction, no loss and a fine encoder is nearly a force source with exact sensors:
/// each law's Table 3 joint errors within 15 % of the ideal plant's, and its force steps too.
/// (Stiff enough: the encoder reads the motor side, so a force F shows as F / k of position,
/// and a law whose stiffness near zero error is above k chatters; law (20)'s is, at the preset's
/// 1.34e8 N/m and still at 1e8.)
#[test]
fn an_actuator_near_the_ideal_gives_the_ideal_plants_results() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("near-ideal.toml");
    let preset = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../rigs/actuators/ballscrew-servo.toml")).unwrap();
    let mut text = String::new();
    for line in preset.lines() {
        let key = line.split(" = ").next().unwrap_or_default();
        let value = match key {
            "force_bandwidth_hz" => "10000.0",
            "peak_force_n" | "continuous_force_n" => "1e6",
            "rotor_inertia_kg_m2" => "1e-6",
            "screw_efficiency" => "1.0",
            "coulomb_n" | "breakaway_n" | "viscous_n_s_per_m" => "0.0",
            "screw_stiffness_n_per_m" => "1e9",
            "screw_damping_n_s_per_m" => "14000.0",
            "encoder_increments_per_m" => "1e9",
            "velocity_filter_hz" => "10000.0",
            _ => {
                text.push_str(line);
                text.push('\n');
                continue;
            }
        };
        text.push_str(&format!("{key} = {value}\n"));
    }
    std::fs::write(&file, text).unwrap();
    let json = |extra: &[&str]| {
        let mut args = vec!["sim", "--law", "all", "--duration", "2", "--json"];
        args.extend(extra);
        let (ok, out, err) = run(&args);
        assert!(ok, "{err}");
        serde_json::from_str::<Value>(&out).unwrap()
    };
    let (ideal, near) = (json(&[]), json(&["--actuator", file.to_str().unwrap()]));
    for (i, n) in ideal.as_array().unwrap().iter().zip(near.as_array().unwrap()) {
        let law = i["law"].as_str().unwrap();
        let worst = |v: &Value| v["max_abs_joint_error_m"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).fold(0.0, f64::max);
        let step = |v: &Value| v["mean_abs_force_step_n"].as_f64().unwrap();
        println!("{law}: joint error {:.5} m ideal, {:.5} m near it; force step {:.0} N, {:.0} N", worst(i), worst(n), step(i), step(n));
        assert!((worst(n) / worst(i) - 1.0).abs() < 0.15, "{law}: {} m against {} m", worst(n), worst(i));
        assert!((step(n) / step(i) - 1.0).abs() < 0.15, "{law}: {} N against {} N", step(n), step(i));
    }
}

/// `controller campaign` on all cores: the same seed gives the same file, `controller sim
/// --campaign DIR --run K` gives run K's rows to the byte, and a bad campaign file is refused
/// before anything runs or is written.
#[test]
fn a_campaign_replays_any_run_exactly_and_refuses_a_bad_file_before_running() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = tmp.path().join("c.toml");
    std::fs::write(&spec, "laws = [\"pid\", \"asstc\"]\nduration_s = 1.2\nruns = 6\nseed = 5\n[parameters]\nplant_mass_scale = { uniform = [0.8, 1.2] }\nfeedback_delay_cycles = { discrete = [0.0, 0.5, 1.0] }\n").unwrap();
    let out = |name: &str| tmp.path().join(name);
    let (ok, said, err) = run(&["campaign", "--spec", spec.to_str().unwrap(), "--out", out("a").to_str().unwrap()]);
    assert!(ok && said.contains("6 runs of pid, asstc (12 rows)"), "{said}{err}");
    let (ok, _, err) = run(&["campaign", "--spec", spec.to_str().unwrap(), "--out", out("b").to_str().unwrap(), "--jobs", "1"]);
    assert!(ok, "{err}");
    let rows = std::fs::read_to_string(out("a").join("runs.csv")).unwrap();
    assert_eq!(rows, std::fs::read_to_string(out("b").join("runs.csv")).unwrap(), "the same seed on 2 threads and on 1: the same file");
    assert_eq!(rows.lines().count(), 13);
    let (ok, replayed, err) = run(&["sim", "--campaign", out("a").to_str().unwrap(), "--run", "4"]);
    assert!(ok, "{err}");
    let expected: Vec<&str> = rows.lines().filter(|l| l.starts_with("run,") || l.starts_with("4,")).collect();
    assert_eq!(replayed.lines().collect::<Vec<_>>(), expected);
    assert!(err.contains("run 4: feedback_delay_cycles = "), "{err}");
    let (ok, other_seed, _) = run(&["campaign", "--spec", spec.to_str().unwrap(), "--seed", "6", "--out", out("c").to_str().unwrap()]);
    assert!(ok && other_seed.contains("12 rows"));
    assert_ne!(rows, std::fs::read_to_string(out("c").join("runs.csv")).unwrap());
    let (ok, _, err) = run(&["sim", "--campaign", out("a").to_str().unwrap(), "--run", "6"]);
    assert!(!ok && err.contains("--run 6: the campaign has runs 0..5"), "{err}");
    std::fs::write(&spec, "laws = [\"pid\"]\nruns = 6\n[parameters]\nplant_mass_scale = { uniform = [1.2, 0.8] }\n").unwrap();
    let (ok, _, err) = run(&["campaign", "--spec", spec.to_str().unwrap(), "--out", out("d").to_str().unwrap()]);
    assert!(!ok && err.contains("parameters.plant_mass_scale: uniform's bounds cross") && !out("d").exists(), "{err}");
}

/// A campaign's report.html: written beside runs.csv, its shares inside the tolerance the rows'
/// (counted here from runs.csv on its own), again with another bound from `--report-only`
/// without running anything; a bad bound refused naming it.
#[test]
fn a_campaign_reports_the_share_inside_its_tolerance_and_reports_again_with_another() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = tmp.path().join("c.toml");
    std::fs::write(&spec, "laws = [\"pid\"]\nduration_s = 1.5\nruns = 8\nseed = 2\n[parameters]\nplant_mass_scale = { uniform = [0.8, 1.2] }\n[tolerance]\nmax_joint_error_m = 0.5\n").unwrap();
    let dir = tmp.path().join("c");
    let (ok, said, err) = run(&["campaign", "--spec", spec.to_str().unwrap(), "--out", dir.to_str().unwrap()]);
    assert!(ok && said.contains("pid: 8 runs, 8 ran to the end, 8 inside the tolerance (100.0 %"), "{said}{err}");
    let page = std::fs::read_to_string(dir.join("report.html")).unwrap();
    assert!(page.contains("inside the tolerance: pid 100.0 %") && page.contains("--campaign") && page.contains("<svg"), "{page}");
    // The median joint error as a bound: half the runs inside, by runs.csv's own numbers.
    let rows = std::fs::read_to_string(dir.join("runs.csv")).unwrap();
    let column = rows.lines().next().unwrap().split(',').position(|c| c == "max_joint_error_m").unwrap();
    let mut errors: Vec<f64> = rows.lines().skip(1).map(|l| l.split(',').nth(column).unwrap().parse().unwrap()).collect();
    errors.sort_by(f64::total_cmp);
    let bound = errors[3];
    let (ok, said, err) = run(&["campaign", "--out", dir.to_str().unwrap(), "--report-only", "--tolerance", &format!("max_joint_error_m={bound}")]);
    assert!(ok && said.contains("4 inside the tolerance (50.0 %") && !said.contains("rows/s"), "{said}{err}");
    assert_eq!(std::fs::read_to_string(dir.join("runs.csv")).unwrap(), rows, "nothing ran");
    assert!(std::fs::read_to_string(dir.join("report.html")).unwrap().contains("pid 50.0 %"));
    for (flag, says) in [("max_joint_error=1", "--tolerance.max_joint_error: is not a metric"), ("max_joint_error_m=-1", "must be a positive number, got -1")] {
        let (ok, _, err) = run(&["campaign", "--out", dir.to_str().unwrap(), "--report-only", &format!("--tolerance={flag}")]);
        assert!(!ok && err.contains("--tolerance") && err.contains(says), "{err}");
    }
}

/// `--engine hyperqueue` needs a Python with HyperQueue's API and says so; its flags beside the
/// local engine are refused (scripts/test.sh runs the engine on two workers against the local
/// campaign).
#[test]
fn the_hyperqueue_engine_says_what_it_needs_and_its_flags_need_it() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/../../protocol/campaigns/timing.toml");
    let out = tmp.path().join("c");
    let (ok, _, err) = run(&["campaign", "--spec", spec, "--out", out.to_str().unwrap(), "--engine", "hyperqueue", "--python", "/bin/false"]);
    assert!(!ok && err.contains("--engine hyperqueue: /bin/false cannot import hyperqueue (pip install hyperqueue"), "{err}");
    let (ok, _, err) = run(&["campaign", "--spec", spec, "--out", out.to_str().unwrap(), "--engine", "hyperqueue", "--python", "/no/such/python"]);
    assert!(!ok && err.contains("--python /no/such/python"), "{err}");
    for flag in [["--hq-workers", "3"], ["--hq-chunk", "10"], ["--python", "python3"]] {
        let (ok, _, err) = run(&["campaign", "--spec", spec, "--out", out.to_str().unwrap(), flag[0], flag[1]]);
        assert!(!ok && err.contains(&format!("{} is for --engine hyperqueue", flag[0])), "{err}");
    }
    let (ok, _, err) = run(&["campaign", "--spec", spec, "--out", out.to_str().unwrap(), "--engine", "hyperqueue", "--jobs", "2"]);
    assert!(!ok && err.contains("--jobs"), "{err}");
    assert!(!out.join("runs.csv").exists(), "nothing ran");
}

/// The campaign files shipped load, every draw of theirs checked.
#[test]
fn the_shipped_campaign_files_load() {
    for name in ["nominal-20", "timing", "actuator", "as-built"] {
        let path = format!("{}/../../protocol/campaigns/{name}.toml", env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(&path).unwrap();
        let c = controller::campaign::Campaign::from_toml_str(&text, &path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((c.runs, c.laws.len()), (200, 4), "{name}");
    }
}
