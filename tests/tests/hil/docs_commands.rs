//! Every command the README and docs/ show works as shown. Each fenced code line that starts with
//! `controller`, `plant-emulator` or `hil-bridge` (after an optional `$ `; a trailing `\` or an
//! indented next line continues it) is expanded — `[--flag ...]` both ways, `a|b` and
//! `<a|b>` each way, `[x | y]` each way, nested brackets too — its placeholders replaced by real
//! files, directories and values (the table in `substitute`; an unknown placeholder fails the
//! test), and parsed by the binary's own parser (`HIL_CLI_PARSE_ONLY`: the binary checks its
//! definition, parses with every field read, prints what it parsed and exits). The ones that can
//! run here then run for real, shortened (`--duration`), on a private UDP bus against the
//! emulator (socketcan:can0 cannot run on this kernel: it becomes a private UDP bus, and the
//! output says so); the rest say why not. The test prints every command it checked.
//!
//! The binaries are the workspace build's (`cargo test --workspace` builds them beside this
//! test), or `HIL_BIN_DIR`'s.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
const BINARIES: [&str; 3] = ["controller", "plant-emulator", "hil-bridge"];

fn bin(name: &str) -> PathBuf {
    let dir = match std::env::var_os("HIL_BIN_DIR") {
        Some(d) => PathBuf::from(d),
        // target/debug/deps/hil-… → target/debug
        None => std::env::current_exe().unwrap().parent().unwrap().parent().unwrap().to_path_buf(),
    };
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} is missing: the docs' commands run the workspace's binaries (`cargo test --workspace` builds them, or set HIL_BIN_DIR)",
        path.display()
    );
    path
}

/// A command line of the docs, as written (continuations joined, comment kept apart).
#[derive(Debug, Clone)]
struct DocCommand {
    at: String,
    text: String,
    comment: String,
}

fn doc_files() -> Vec<PathBuf> {
    let mut files = vec![Path::new(ROOT).join("README.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(Path::new(ROOT).join("docs")).unwrap().map(|e| e.unwrap().path()).filter(|p| p.extension().is_some_and(|e| e == "md")).collect();
    docs.sort();
    files.extend(docs);
    files
}

/// Splits a line's comment (a word starting with `#`) from its command.
fn split_comment(line: &str) -> (&str, &str) {
    let mut prev_space = true;
    for (i, c) in line.char_indices() {
        if c == '#' && prev_space {
            return (line[..i].trim_end(), line[i + 1..].trim());
        }
        prev_space = c.is_whitespace();
    }
    (line.trim_end(), "")
}

fn starts_with_binary(text: &str) -> bool {
    let first = text.split_whitespace().next().unwrap_or("");
    BINARIES.contains(&first)
}

fn doc_commands() -> Vec<DocCommand> {
    let mut out = Vec::new();
    for file in doc_files() {
        let text = std::fs::read_to_string(&file).unwrap();
        let name = file.strip_prefix(ROOT).unwrap_or(&file).display().to_string().trim_start_matches('/').to_string();
        let mut fenced = false;
        let mut open: Option<(DocCommand, bool)> = None; // the command, and whether it ended in `\`
        for (i, line) in text.lines().enumerate() {
            if line.trim_start().starts_with("```") {
                fenced = !fenced;
                out.extend(open.take().map(|(c, _)| c));
                continue;
            }
            if !fenced {
                continue;
            }
            let (cmd, comment) = split_comment(line);
            if let Some((c, backslash)) = &mut open {
                let continues = *backslash || (line.starts_with(char::is_whitespace) && !cmd.trim().is_empty() && !starts_with_binary(cmd.trim()));
                if continues {
                    let part = cmd.trim();
                    *backslash = part.ends_with('\\');
                    c.text.push(' ');
                    c.text.push_str(part.trim_end_matches('\\').trim());
                    if !comment.is_empty() {
                        c.comment.push(' ');
                        c.comment.push_str(comment);
                    }
                    continue;
                }
                out.extend(open.take().map(|(c, _)| c));
            }
            let cmd = cmd.trim().strip_prefix("$ ").unwrap_or(cmd.trim());
            if starts_with_binary(cmd) {
                let backslash = cmd.ends_with('\\');
                open = Some((DocCommand { at: format!("{name}:{}", i + 1), text: cmd.trim_end_matches('\\').trim().to_string(), comment: comment.to_string() }, backslash));
            }
        }
        out.extend(open.take().map(|(c, _)| c));
    }
    out
}

/// Shell words, with `[`, `]` and a lone `|` as tokens of their own; quotes removed.
fn tokens(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut word = String::new();
    let mut quote: Option<char> = None;
    let mut quoted = false;
    let flush = |word: &mut String, quoted: &mut bool, out: &mut Vec<String>| {
        if !word.is_empty() || *quoted {
            out.push(std::mem::take(word));
        }
        *quoted = false;
    };
    for c in text.chars() {
        match (quote, c) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), c) => word.push(c),
            (None, '\'' | '"') => {
                quote = Some(c);
                quoted = true;
            }
            (None, c) if c.is_whitespace() => flush(&mut word, &mut quoted, &mut out),
            (None, '[') if word.is_empty() => out.push("[".into()),
            (None, ']') => {
                flush(&mut word, &mut quoted, &mut out);
                out.push("]".into());
            }
            (None, c) => word.push(c),
        }
    }
    assert!(quote.is_none(), "an unclosed quote in {text:?}");
    flush(&mut word, &mut quoted, &mut out);
    out
}

/// The docs' grammar: words (`a|b`: alternatives), `[ ... ]` optional groups whose lone `|`
/// separates alternatives.
#[derive(Debug)]
enum Node {
    Word(Vec<String>),
    Optional(Vec<Vec<Node>>),
}

fn parse_seq(tokens: &[String], at: &mut usize, nested: bool) -> Vec<Vec<Node>> {
    let mut alternatives = vec![Vec::new()];
    while *at < tokens.len() {
        let t = &tokens[*at];
        *at += 1;
        match t.as_str() {
            "[" => {
                let group = parse_seq(tokens, at, true);
                alternatives.last_mut().unwrap().push(Node::Optional(group));
            }
            "]" => {
                assert!(nested, "an unopened ] in {tokens:?}");
                return alternatives;
            }
            "|" => alternatives.push(Vec::new()),
            word => {
                let inner = word.strip_prefix('<').and_then(|w| w.strip_suffix('>')).unwrap_or(word);
                // `|` inside a word is an alternative; a value that is itself a shell pipe has
                // no place in these commands.
                alternatives.last_mut().unwrap().push(Node::Word(inner.split('|').map(str::to_string).collect()));
            }
        }
    }
    assert!(!nested, "an unclosed [ in {tokens:?}");
    alternatives
}

/// Variants that cover every choice: variant i takes each part's i-th choice (its last when it has
/// fewer): the first has every optional group off and every first alternative, the second every
/// group on, and so on until every alternative was taken once.
fn variants_of_seq(seq: &[Node]) -> Vec<Vec<String>> {
    let parts: Vec<Vec<Vec<String>>> = seq.iter().map(variants_of_node).collect();
    let n = parts.iter().map(Vec::len).max().unwrap_or(1);
    (0..n).map(|i| parts.iter().flat_map(|p| p[i.min(p.len() - 1)].clone()).collect()).collect()
}

fn variants_of_node(node: &Node) -> Vec<Vec<String>> {
    match node {
        Node::Word(alts) => alts.iter().map(|a| vec![a.clone()]).collect(),
        Node::Optional(alts) => std::iter::once(Vec::new()).chain(alts.iter().flat_map(|a| variants_of_seq(a))).collect(),
    }
}

fn expand(text: &str) -> Vec<Vec<String>> {
    let toks = tokens(text);
    let alternatives = parse_seq(&toks, &mut 0, false);
    let mut out: Vec<Vec<String>> = Vec::new();
    for alt in &alternatives {
        for v in variants_of_seq(alt) {
            if !out.contains(&v) {
                out.push(v);
            }
        }
    }
    out
}

/// What the test runs instead of the docs' placeholders, and what it notes about it.
struct Context {
    dir: tempfile::TempDir,
    bus: String,
    files: usize,
}

impl Context {
    fn new() -> Context {
        Context { dir: tempfile::tempdir().unwrap(), bus: hil_tests::private_udp_bus(90), files: 0 }
    }

    fn fresh(&mut self, name: &str) -> String {
        self.files += 1;
        let p = self.dir.path().join(format!("{}-{name}", self.files));
        p.display().to_string()
    }

    /// The same path for every command of the file that names `name` (one writes, the next reads).
    fn named(&self, name: &str) -> String {
        self.dir.path().join(name).display().to_string()
    }

    /// A fresh bus for one command's run (its own emulator).
    fn next_bus(&mut self) {
        self.bus = hil_tests::private_udp_bus(91);
    }
}

fn repo(path: &str) -> String {
    Path::new(ROOT).join(path).display().to_string()
}

/// Replaces the docs' placeholders in one expanded command; returns the argument list and notes
/// on what was replaced. Panics naming a placeholder it does not know.
fn substitute(words: &[String], cx: &mut Context, notes: &mut Vec<String>) -> Vec<String> {
    let mut note = |n: String| {
        if !notes.contains(&n) {
            notes.push(n);
        }
    };
    let binary = words[0].as_str();
    let sub = words.iter().skip(1).find(|w| !w.starts_with('-')).cloned().unwrap_or_default();
    let mut out: Vec<String> = Vec::new();
    for (i, w) in words.iter().enumerate() {
        let flag = if i > 0 { words[i - 1].as_str() } else { "" };
        let v = match (flag, w.as_str()) {
            (_, "...") if i == 1 || (i == 2 && binary == "controller") => {
                note("`...` (the other arguments): --bus SPEC".into());
                out.push("--bus".into());
                cx.bus.clone()
            }
            ("--bus", "socketcan:can0") => {
                note("socketcan:can0 → a private UDP bus (this kernel has no CAN: scripts/vcan-tests.sh runs SocketCAN in a guest kernel)".into());
                cx.bus.clone()
            }
            ("--bus", "udp" | "SPEC") => {
                note(format!("--bus {w} → a private UDP bus (no other test's frames on it)"));
                cx.bus.clone()
            }
            ("--bus-config", "my-rig.toml") if sub == "commission" => {
                note("my-rig.toml → protocol/bus-commission.toml (the emulator's unconfigured drives, by serial)".into());
                repo("protocol/bus-commission.toml")
            }
            ("--bus-config", "my-rig.toml" | "FILE") => {
                note(format!("{w} → protocol/bus-default.toml (the emulator's six drives)"));
                repo("protocol/bus-default.toml")
            }
            ("--rig", "FILE") => {
                note("--rig FILE → rigs/paper.toml".into());
                repo("rigs/paper.toml")
            }
            ("--replay-timing", p) if p.starts_with("DIR/") => {
                note("--replay-timing DIR/timing.csv → assets/replay/ftsm-dc-controller-timing.csv (a recorded run)".into());
                repo("assets/replay/ftsm-dc-controller-timing.csv")
            }
            ("--drive-timing", p) if p.starts_with("DIR/") => {
                note("--drive-timing DIR/drives.csv → assets/replay/ftsm-dc-drive-timing.csv".into());
                repo("assets/replay/ftsm-dc-drive-timing.csv")
            }
            ("--replay-remove", "SOURCES") => {
                note("SOURCES → told-age".into());
                "told-age".into()
            }
            ("--law", "LAW") => {
                note("LAW → ftsm-dc (the recorded run's law)".into());
                "ftsm-dc".into()
            }
            ("--cpu", "N") => {
                note("--cpu N → 0".into());
                "0".into()
            }
            ("--count", "N") => "10".into(),
            ("--jobs", "N") => "2".into(),
            ("--feedback-delay-cycles", "N") => {
                note("--feedback-delay-cycles N → 1".into());
                "1".into()
            }
            ("--plant-mass-scale", "S") => {
                note("--plant-mass-scale S → 1.2".into());
                "1.2".into()
            }
            ("--smooth-corners", "W") => {
                note("--smooth-corners W → 0.05".into());
                "0.05".into()
            }
            ("--gains", "F") => {
                note("--gains F → gains/paper.toml".into());
                repo("gains/paper.toml")
            }
            ("--rig", "F") => {
                note("--rig F → rigs/paper.toml".into());
                repo("rigs/paper.toml")
            }
            (_, "S") => {
                note("S (seconds) → 0.5".into());
                "0.5".into()
            }
            ("--initial-pose", "X,Y,Z,α,β,γ") => {
                note("X,Y,Z,α,β,γ → 0.1,0.1,2.5,0,0,0 (the paper trajectory's first pose)".into());
                "0.1,0.1,2.5,0,0,0".into()
            }
            ("--nodes", "1,...,6") => "1,2,3,4,5,6".into(),
            (_, "target/campaign") => {
                note("target/campaign → a temporary directory (the same for this file's commands)".into());
                cx.named("campaign")
            }
            (_, "out/run") => {
                note("out/run → a temporary directory".into());
                cx.fresh("run")
            }
            (_, "DIR") => {
                note("DIR → a temporary directory".into());
                cx.fresh("dir")
            }
            (_, p) if p.starts_with("DIR/") => {
                note("DIR/… → a file in a temporary directory".into());
                let d = cx.fresh("dir");
                std::fs::create_dir_all(&d).unwrap();
                format!("{d}/{}", &p[4..])
            }
            (_, "FILE" | "FILE.csv" | "FILE.log") => {
                note(format!("{w} → a file in a temporary directory"));
                cx.fresh(&w.to_lowercase())
            }
            ("--zenoh-connect", p) if p.starts_with("tcp/ROUTER:") => p.replace("ROUTER", "127.0.0.1"),
            (_, w) => w.to_string(),
        };
        out.push(v);
    }
    for w in &out {
        let bare = w.split(['.', '/', ':']).next().unwrap_or("");
        let placeholder = !bare.is_empty() && bare.chars().all(|c| c.is_ascii_uppercase() || c == '_') && !w.contains('#');
        assert!(!placeholder, "{w:?} in {words:?} looks like a placeholder this test does not know: add it to `substitute`");
    }
    out
}

struct Ran {
    ok: bool,
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

fn run(binary: &str, args: &[String], parse_only: bool) -> Ran {
    let mut c = Command::new(bin(binary));
    c.args(args).current_dir(ROOT).stdin(Stdio::null());
    if parse_only {
        c.env(bridge::cli::PARSE_ONLY_ENV, "1");
    } else {
        c.env_remove(bridge::cli::PARSE_ONLY_ENV);
    }
    let out = c.output().unwrap();
    Ran { ok: out.status.success(), code: out.status.code(), stdout: String::from_utf8_lossy(&out.stdout).into(), stderr: String::from_utf8_lossy(&out.stderr).into() }
}

/// An emulator process on a bus, and its stderr lines as they come.
struct Emulator {
    child: Child,
    lines: mpsc::Receiver<String>,
    seen: Vec<String>,
}

impl Emulator {
    /// Starts `plant-emulator ARGS` and waits for its readiness line (the drives on the bus).
    fn start(args: &[String]) -> Emulator {
        let mut child = Command::new(bin("plant-emulator")).args(args).current_dir(ROOT).env_remove(bridge::cli::PARSE_ONLY_ENV).stdin(Stdio::null()).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
        let (tx, lines) = mpsc::channel();
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut e = Emulator { child, lines, seen: Vec::new() };
        // The deadline is for a broken start, not a timing claim: the line comes before the
        // drives' first frame.
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            match e.lines.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
                Ok(line) => {
                    let ready = line.contains(plant_emulator::READY_LINE);
                    e.seen.push(line);
                    if ready {
                        return e;
                    }
                }
                Err(_) => {
                    let status = e.child.try_wait().unwrap();
                    let _ = e.child.kill();
                    panic!("plant-emulator {args:?} never said it was ready ({status:?}): {}", e.seen.join("\n"));
                }
            }
        }
    }

    /// Waits for the emulator to end by itself (an NMT stop of all drives); its status.
    fn wait(mut self) -> (std::process::ExitStatus, String) {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                self.seen.extend(self.lines.try_iter());
                return (s, self.seen.join("\n"));
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                panic!("the emulator did not end after the controller's NMT stop: {}", self.seen.join("\n"));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Stops the emulator as a user would (SIGINT: it stops its drives and removes its telemetry
    /// node; a SIGKILL would leave the node behind for the next start to clean).
    fn stop(mut self) -> String {
        let _ = Command::new("kill").args(["-INT", &self.child.id().to_string()]).status();
        let deadline = Instant::now() + Duration::from_secs(10);
        while self.child.try_wait().unwrap().is_none() {
            if Instant::now() > deadline {
                let _ = self.child.kill();
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.wait();
        self.seen.extend(self.lines.try_iter());
        self.seen.join("\n")
    }
}

/// A test that fails with its emulator still running takes it down (no process left behind).
impl Drop for Emulator {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// `--flag value` replaced (or appended when absent).
fn set_flag(args: &mut Vec<String>, flag: &str, value: &str) {
    match args.iter().position(|a| a == flag) {
        Some(i) => args[i + 1] = value.to_string(),
        None => args.extend([flag.to_string(), value.to_string()]),
    }
}

/// `--live [ADDR]` moved to a free port of loopback (the default 8765 may be another's).
fn private_live(args: &mut Vec<String>) {
    if let Some(i) = args.iter().position(|a| a == "--live") {
        let addr = format!("127.0.0.1:{}", hil_tests::viewer::free_port());
        match args.get(i + 1) {
            Some(v) if !v.starts_with('-') => args[i + 1] = addr,
            _ => args.insert(i + 1, addr),
        }
    }
}

fn has(args: &[String], flag: &str) -> bool {
    args.iter().any(|a| a == flag)
}

fn value<'a>(args: &'a [String], flag: &str) -> Option<&'a str> {
    args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1)).map(String::as_str)
}

/// The emulator's drives for a controller command's bus: real time unless `lockstep`, the host
/// check off (a second per start), a private telemetry prefix.
fn emulator_for(bus: &str, lockstep: bool, more: &[&str]) -> Emulator {
    let mut args: Vec<String> = ["--bus", bus, "--preflight-s", "0", "--telemetry", &format!("hexapod/{}", hil_tests::unique_name("docs-emulator"))].iter().map(|s| s.to_string()).collect();
    if lockstep {
        args.push("--lockstep".into());
    }
    args.extend(more.iter().map(|s| s.to_string()));
    Emulator::start(&args)
}

fn private_telemetry(args: &mut Vec<String>) {
    if !has(args, "--telemetry") && !has(args, "--no-telemetry") {
        args.extend(["--telemetry".into(), format!("hexapod/{}", hil_tests::unique_name("docs"))]);
    }
}

fn summary(stdout: &str) -> Option<serde_json::Value> {
    stdout.lines().rev().find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok().filter(|v| v.get("completed").is_some()))
}

fn fail(at: &str, args: &[String], what: &str, r: &Ran) -> ! {
    panic!("{at} ({args:?}): {what}: exit {:?}\nstdout: {}\nstderr: {}", r.code, r.stdout, r.stderr)
}

/// Runs one substituted command for real where it can run here; what happened, or why not.
fn run_for_real(args: &[String], doc: &DocCommand) -> String {
    let binary = args[0].as_str();
    let mut rest: Vec<String> = args[1..].to_vec();
    let sub = rest.iter().find(|w| !w.starts_with('-')).cloned().unwrap_or_default();
    private_live(&mut rest);
    match (binary, sub.as_str()) {
        ("plant-emulator", "statics" | "ik" | "fk" | "eds") if value(&rest, "--bus").is_none() => {
            let r = run(binary, &rest, false);
            if !r.ok || r.stdout.trim().is_empty() {
                fail(&doc.at, args, "the calculation failed", &r);
            }
            if has(&rest, "--json") {
                serde_json::from_str::<serde_json::Value>(r.stdout.trim()).unwrap_or_else(|e| panic!("{}: --json printed no JSON ({e}): {}", doc.at, r.stdout));
            }
            "ran: exit 0".into()
        }
        ("plant-emulator", _) => {
            // The drives: lockstep ones under a 200-cycle lockstep run, real-time ones under
            // `controller check` (reads only: the drives as the controller finds them).
            let lockstep = has(&rest, "--lockstep");
            if !lockstep {
                set_flag(&mut rest, "--preflight-s", "0");
            }
            private_telemetry(&mut rest);
            let bus = value(&rest, "--bus").expect("the drives' command names a bus").to_string();
            let e = Emulator::start(&rest);
            let mut check: Vec<String> = vec!["--bus".into(), bus];
            if let Some(n) = value(&rest, "--nodes") {
                check.extend(["--nodes".into(), n.into()]);
            }
            if lockstep {
                let mut run_args: Vec<String> = ["run", "--lockstep", "--duration", "0.2", "--json", "--preflight-s", "0"].iter().map(|s| s.to_string()).collect();
                run_args.extend(check);
                private_telemetry(&mut run_args);
                let r = run("controller", &run_args, false);
                let (status, log) = e.wait();
                let s = summary(&r.stdout).unwrap_or_else(|| fail(&doc.at, args, "controller run --lockstep printed no summary", &r));
                assert!(r.ok && s["completed"] == true, "{}: controller run --lockstep over these drives: {:?}\n{}\nemulator: {log}", doc.at, s.get("stop_reason"), r.stderr);
                assert_eq!(s["cycles"].as_u64(), Some(200), "{}: {s}", doc.at);
                assert!(status.success(), "{}: the emulator's exit {status:?}: {log}", doc.at);
                "ran: the drives booted and ran 200 cycles under `controller run --lockstep --duration 0.2`".into()
            } else {
                let mut check_args = vec!["check".to_string()];
                check_args.extend(check);
                let r = run("controller", &check_args, false);
                let log = e.stop();
                if !r.ok {
                    fail(&doc.at, args, &format!("controller check of these drives failed (emulator: {log})"), &r);
                }
                let found = r.stdout.lines().filter(|l| l.starts_with("node ")).count();
                assert_eq!(found, 6, "{}: controller check found {found} drives: {}", doc.at, r.stdout);
                "ran: `controller check` found the six drives".into()
            }
        }
        ("controller", "sim") if has(&rest, "--timing-hlog") => {
            "parsed only: --timing-hlog reads a real-time run's latency.hlog (a report folder's; none is recorded in the repository)".into()
        }
        ("controller", "sim") if value(&rest, "--bus-model") == Some("classic:1000000") => {
            // docs/bus.md's table: one classic 1 Mbit/s bus does not carry the cycle; the rig goes
            // to its safe state within 19 cycles (the controller's transmit queue overflows).
            let r = run(binary, &rest, false);
            let safe_stop = r.code == Some(1) && r.stderr.contains("ended early in the safe state") && r.stdout.contains("does not carry the traffic");
            if !safe_stop {
                fail(&doc.at, args, "one classic bus should end in the safe state (docs/bus.md: it does not carry the cycle)", &r);
            }
            "ran: ended in the safe state, the bus not carrying the cycle, as docs/bus.md says".into()
        }
        ("controller", "campaign") if has(&rest, "--report-only") => {
            // The report of the campaign above again, with the bounds given.
            let r = run(binary, &rest, false);
            if !r.ok || !r.stdout.contains("inside the tolerance") {
                fail(&doc.at, args, "the campaign's report again failed", &r);
            }
            "ran: the report of the campaign above (shortened) again".into()
        }
        ("controller", "campaign") => {
            // 20 runs (a replay of run 17 follows in the docs), each shortened to just past the
            // metrics' window (t ≥ 1 s).
            set_flag(&mut rest, "--runs", "20");
            set_flag(&mut rest, "--duration", "1.2");
            let r = run(binary, &rest, false);
            if !r.ok {
                fail(&doc.at, args, "the campaign failed", &r);
            }
            "ran (--runs 20 --duration 1.2, shortened)".into()
        }
        ("controller", "sim") if has(&rest, "--campaign") => {
            let r = run(binary, &rest, false);
            if !r.ok || r.stdout.lines().count() < 2 {
                fail(&doc.at, args, "the replay of a campaign's run failed", &r);
            }
            "ran: the campaign's run replayed (the campaign above, shortened)".into()
        }
        ("controller", "sim" | "sweep") => {
            // A replay runs the recorded run's length (assets/replay: 2000 cycles).
            let duration = if has(&rest, "--replay-timing") { "2" } else if sub == "sweep" { "1.5" } else { "0.5" };
            set_flag(&mut rest, "--duration", duration);
            let r = run(binary, &rest, false);
            if !r.ok {
                fail(&doc.at, args, "the offline run failed", &r);
            }
            format!("ran (--duration {duration}{})", if has(&rest, "--replay-timing") { ": the recorded run's length" } else { ", shortened" })
        }
        ("controller", "run") => {
            if value(&rest, "--bus-config").is_some_and(|f| f.ends_with("bus-rotary.toml")) {
                return "parsed only: bus-rotary.toml describes rotary drives; the emulated drives are linear (protocol/bus-default.toml)".into();
            }
            let lockstep = has(&rest, "--lockstep");
            set_flag(&mut rest, "--duration", "0.2");
            set_flag(&mut rest, "--preflight-s", "0");
            private_telemetry(&mut rest);
            let bus = value(&rest, "--bus").unwrap().to_string();
            let e = emulator_for(&bus, lockstep, &[]);
            let r = run(binary, &rest, false);
            let (_, log) = e.wait();
            // In real time the host may stop a run safely (a stall); that is the product behaving,
            // judged with evidence in hil_loop:: and faults::. Anything else fails.
            let safe_stop = !r.ok && r.code == Some(1) && r.stderr.contains("run ended early in the safe state");
            if !(r.ok || (!lockstep && safe_stop)) {
                fail(&doc.at, args, &format!("the run failed (emulator: {log})"), &r);
            }
            if let Some(d) = value(&rest, "--report") {
                assert!(Path::new(d).join("report.md").is_file(), "{}: --report {d} wrote no report.md", doc.at);
            }
            match (lockstep, r.ok) {
                (true, _) => "ran: lockstep, 200 cycles (shortened: --duration 0.2)".into(),
                (false, true) => "ran: real time, 200 cycles completed (shortened: --duration 0.2)".into(),
                (false, false) => "ran: real time, ended early in the safe state on this host (the run's own verdict; judged with stall evidence elsewhere)".into(),
            }
        }
        ("controller", "check") => {
            let bus = value(&rest, "--bus").unwrap().to_string();
            let e = emulator_for(&bus, false, &[]);
            let r = run(binary, &rest, false);
            let log = e.stop();
            if !r.ok {
                fail(&doc.at, args, &format!("check failed (emulator: {log})"), &r);
            }
            if !has(&rest, "--json") {
                let found = r.stdout.lines().filter(|l| l.starts_with("node ")).count();
                assert_eq!(found, 6, "{}: check found {found} drives: {}", doc.at, r.stdout);
            }
            "ran: against the emulator's six drives".into()
        }
        ("controller", "commission") => {
            let bus = value(&rest, "--bus").unwrap().to_string();
            let file = value(&rest, "--bus-config").unwrap().to_string();
            commission_and_run(&bus, &file, &rest, &doc.at);
            "ran: six unconfigured drives given their node ids, a second run changed nothing, a lockstep run over them".into()
        }
        ("hil-bridge", "send") => {
            let r = run(binary, &rest, false);
            if !r.ok {
                fail(&doc.at, args, "send failed", &r);
            }
            "ran".into()
        }
        ("hil-bridge", "dump") => {
            // A bus with nothing on it ends the dump by time alone.
            set_flag(&mut rest, "--duration", "0.5");
            let r = run(binary, &rest, false);
            if !r.ok {
                fail(&doc.at, args, "dump failed", &r);
            }
            "ran (shortened: --duration 0.5)".into()
        }
        ("hil-bridge", "sdo") => {
            let bus = value(&rest, "--bus").unwrap().to_string();
            let e = emulator_for(&bus, false, &[]);
            let r = run(binary, &rest, false);
            let log = e.stop();
            if !r.ok {
                fail(&doc.at, args, &format!("the SDO transfer failed (emulator: {log})"), &r);
            }
            // What the docs say it answers, where they quote it.
            if let Some(quoted) = doc.comment.split('"').nth(1) {
                assert!(r.stdout.contains(quoted), "{}: the docs say it answers {quoted:?}; it printed {}", doc.at, r.stdout);
                format!("ran: answered {quoted:?}, as the docs say")
            } else {
                "ran: against the emulator's drives".into()
            }
        }
        ("hil-bridge", "monitor") if !has(&rest, "--zenoh-connect") => {
            set_flag(&mut rest, "--duration", "0.5");
            let r = run(binary, &rest, false);
            if !r.ok {
                fail(&doc.at, args, "the monitor failed", &r);
            }
            "ran: no run to watch (shortened: --duration 0.5)".into()
        }
        ("hil-bridge", "monitor" | "relay") => {
            "parsed only: Zenoh between hosts (scripts/remote-tests.sh runs the relay and the remote monitor between two network namespaces)".into()
        }
        ("hil-bridge", "csv") => "parsed only: needs a monitor's --record file (tests/tests/hil/telemetry.rs records and exports one)".into(),
        _ => panic!("{}: {args:?}: no rule says whether this command runs here: add one to run_for_real", doc.at),
    }
}

/// `plant-emulator --unconfigured --serials ...` with the bus file's serials, commissioned by
/// `commission_args` (a `controller commission` command); then a second commission changes
/// nothing, `controller check` finds the six at their ids and a 200-cycle lockstep run completes.
fn commission_and_run(bus: &str, bus_file: &str, commission_args: &[String], at: &str) {
    let setup = bridge::bus_file::BusSetup::load(Path::new(bus_file)).unwrap_or_else(|e| panic!("{at}: {bus_file}: {e}"));
    let serials: Vec<String> = setup.drives.iter().filter_map(|d| d.serial).map(|s| format!("{s:#x}")).collect();
    assert_eq!(serials.len(), 6, "{at}: {bus_file} names {} serials", serials.len());
    let e = emulator_for(bus, true, &["--unconfigured", "--serials", &serials.join(","), "--watchdog-periods", "100000"]);
    let r = run("controller", commission_args, false);
    assert!(r.ok, "{at}: commission {commission_args:?}: exit {:?}\n{}\n{}", r.code, r.stdout, r.stderr);
    let given = r.stdout.lines().filter(|l| l.contains("given its node id by LSS")).count();
    assert_eq!(given, 6, "{at}: the first commission gave {given} node ids: {}", r.stdout);
    let again: Vec<String> = ["commission", "--bus", bus, "--bus-config", bus_file].iter().map(|s| s.to_string()).collect();
    let r = run("controller", &again, false);
    let already = r.stdout.lines().filter(|l| l.contains("already at its node id")).count();
    assert!(r.ok && already == 6, "{at}: a second commission: {already} already at their ids: {}\n{}", r.stdout, r.stderr);
    let check: Vec<String> = ["check", "--bus", bus, "--bus-config", bus_file].iter().map(|s| s.to_string()).collect();
    let r = run("controller", &check, false);
    let found = r.stdout.lines().filter(|l| l.starts_with("node ") && l.contains("(leg ")).count();
    assert!(r.ok && found == 6, "{at}: check after commissioning found {found}: {}\n{}", r.stdout, r.stderr);
    let mut lockstep: Vec<String> = ["run", "--bus", bus, "--bus-config", bus_file, "--lockstep", "--duration", "0.2", "--json", "--preflight-s", "0"].iter().map(|s| s.to_string()).collect();
    private_telemetry(&mut lockstep);
    let r = run("controller", &lockstep, false);
    let (status, log) = e.wait();
    let s = summary(&r.stdout).unwrap_or_else(|| panic!("{at}: the lockstep run printed no summary: {}\n{}", r.stdout, r.stderr));
    assert!(r.ok && s["completed"] == true && s["cycles"].as_u64() == Some(200), "{at}: the lockstep run over the commissioned drives: {s}\n{}", r.stderr);
    assert!(status.success(), "{at}: the emulator: {status:?}: {log}");
}

#[test]
fn the_docs_grammar_expands_options_and_alternatives_both_ways() {
    let _beside = hil_tests::beside_other_tests();
    let v = expand("controller sim --law ftsm|asstc [--json] [--bus-gantt DIR [--gantt-cycle 1000]] [--zenoh-listen A | --zenoh-connect B]");
    let lines: Vec<String> = v.iter().map(|w| w.join(" ")).collect();
    assert_eq!(
        lines,
        [
            "controller sim --law ftsm",
            // The nested option both ways: off in the second variant, on in the third.
            "controller sim --law asstc --json --bus-gantt DIR --zenoh-listen A",
            "controller sim --law asstc --json --bus-gantt DIR --gantt-cycle 1000 --zenoh-connect B",
        ]
    );
    assert_eq!(expand("hil-bridge monitor --telemetry 'hexapod/*'")[0], ["hil-bridge", "monitor", "--telemetry", "hexapod/*"]);
    assert_eq!(split_comment("hil-bridge send --bus udp 123#DEADBEEF   # also 123#R"), ("hil-bridge send --bus udp 123#DEADBEEF", "also 123#R"));
}

/// What one file's commands came to: a report line per command, and the failures.
#[derive(Default)]
struct FileOutcome {
    report: Vec<String>,
    failures: Vec<String>,
}

/// One file's commands in their order (a later one may read what an earlier one wrote: a
/// campaign, then its report), in a context of their own.
fn check_file(commands: &[&DocCommand]) -> FileOutcome {
    let mut cx = Context::new();
    let mut out = FileOutcome::default();
    for doc in commands {
        for words in expand(&doc.text) {
            cx.next_bus();
            let mut notes = Vec::new();
            let args = substitute(&words, &mut cx, &mut notes);
            // A controller run in real time runs alone (hil_tests::one_real_time_test_at_a_time),
            // and so does commissioning (LSS answers count within their window, 50 ms: seen
            // missed beside three lockstep pairs polling on two cores); the rest beside the
            // other tests and the other files' commands.
            let real_time = args[0] == "controller" && args.get(1).is_some_and(|s| (s == "run" && !has(&args, "--lockstep")) || s == "commission");
            let _cores: Box<dyn std::any::Any> = if real_time { Box::new(hil_tests::one_real_time_test_at_a_time()) } else { Box::new(hil_tests::beside_other_tests()) };
            let started = Instant::now();
            let parsed = run(&args[0], &args[1..], true);
            if !(parsed.ok && parsed.stdout.starts_with("parsed: ")) {
                out.failures.push(format!("{}: `{}` does not parse with {}'s parser (as substituted: {:?}): exit {:?}\n{}{}", doc.at, words.join(" "), args[0], args, parsed.code, parsed.stdout, parsed.stderr));
                continue;
            }
            let outcome = match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run_for_real(&args, doc))) {
                Ok(o) => o,
                Err(e) => {
                    let why = e.downcast_ref::<String>().cloned().or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default();
                    out.failures.push(format!("{}: {}\n{why}", doc.at, words.join(" ")));
                    format!("FAILED: {}", why.lines().next().unwrap_or(""))
                }
            };
            let took = started.elapsed().as_secs_f64();
            out.report.push(format!("{}: {}\n    {}\n    {outcome} ({took:.1} s){}", doc.at, words.join(" "), parsed.stdout.trim(), notes.iter().map(|n| format!("\n    substituted: {n}")).collect::<String>()));
        }
    }
    out
}

#[test]
fn every_command_the_docs_show_parses_and_the_runnable_ones_run() {
    let commands = doc_commands();
    // The docs show commands of all three binaries; a change that loses them all loses this test.
    for b in BINARIES {
        assert!(commands.iter().any(|c| c.text.starts_with(b)), "no command of {b} found in README.md and docs/*.md");
    }
    // The files side by side (most of a command's time is its processes starting and waiting on
    // each other), each file's commands in order; the report in the files' order.
    let mut files: Vec<Vec<&DocCommand>> = Vec::new();
    for doc in &commands {
        let file = doc.at.rsplit_once(':').map_or(doc.at.as_str(), |(f, _)| f);
        match files.last_mut() {
            Some(group) if group[0].at.starts_with(&format!("{file}:")) => group.push(doc),
            _ => files.push(vec![doc]),
        }
    }
    // The files with the most commands first, so that no long one starts last.
    let mut order: Vec<usize> = (0..files.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(files[i].iter().map(|d| expand(&d.text).len()).sum::<usize>()));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let outcomes: Vec<std::sync::Mutex<Option<FileOutcome>>> = files.iter().map(|_| std::sync::Mutex::new(None)).collect();
    let workers = std::thread::available_parallelism().map_or(2, |n| n.get()) + 1;
    std::thread::scope(|s| {
        for _ in 0..workers.min(files.len()) {
            s.spawn(|| loop {
                let Some(&i) = order.get(next.fetch_add(1, std::sync::atomic::Ordering::Relaxed)) else { break };
                *outcomes[i].lock().unwrap() = Some(check_file(&files[i]));
            });
        }
    });
    let (mut report, mut failures) = (Vec::new(), Vec::new());
    for o in outcomes {
        let o = o.into_inner().unwrap().expect("every file was checked");
        report.extend(o.report);
        failures.extend(o.failures);
    }
    println!("the docs' commands, {} checked ({} lines of README.md and docs/*.md, {} files side by side on {workers} threads):\n{}", report.len() + failures.iter().filter(|f| f.contains("does not parse")).count(), commands.len(), files.len(), report.join("\n"));
    assert!(failures.is_empty(), "{} of the docs' commands failed:\n\n{}", failures.len(), failures.join("\n\n"));
}

/// The documented vendor behaviours together on every drive: the boot copes with each and the
/// platform runs 200 lockstep cycles (README, Drives as they are in the field).
#[test]
fn the_emulators_quirks_boot_and_run_200_lockstep_cycles() {
    let _beside = hil_tests::beside_other_tests();
    let bus = hil_tests::private_udp_bus(92);
    let quirks = "fault-at-boot,slow-mode-switch:300,slow-sdo:15,quick-stop-option:2";
    let e = emulator_for(&bus, true, &["--quirks", quirks]);
    assert!(e.seen.iter().any(|l| l.contains("drive behaviours") && l.contains("fault-at-boot") && l.contains("quick-stop-option:2")), "the emulator did not name its behaviours: {:?}", e.seen);
    let mut args: Vec<String> = ["run", "--bus", &bus, "--lockstep", "--duration", "0.2", "--json"].iter().map(|s| s.to_string()).collect();
    private_telemetry(&mut args);
    let r = run("controller", &args, false);
    let (status, log) = e.wait();
    let s = summary(&r.stdout).unwrap_or_else(|| panic!("no summary: {}\n{}", r.stdout, r.stderr));
    assert!(r.ok && s["completed"] == true, "controller run --lockstep over drives with {quirks}: {:?}\n{}\nemulator: {log}", s.get("stop_reason"), r.stderr);
    assert_eq!(s["cycles"].as_u64(), Some(200));
    // The boot's wall time, in the summary and on stderr: no shorter than the drives' 300 ms
    // mode switch, which it waits for.
    let boot_s = s["boot_wall_s"].as_f64().unwrap_or_else(|| panic!("no boot_wall_s in the summary: {s}"));
    assert!(boot_s >= 0.3, "the boot took {boot_s} s, less than the drives' 300 ms mode switch");
    assert!(r.stderr.contains("6 drives booted in"), "{}", r.stderr);
    assert!(status.success(), "the emulator: {status:?}: {log}");
    println!("plant-emulator --quirks {quirks} --lockstep: booted in {boot_s:.2} s, 200 cycles, safe stop");
}

/// README, Commissioning a new rig: six drives out of the box (`--unconfigured`, the serials of
/// protocol/bus-commission.toml) get their node ids from `controller commission`.
#[test]
fn unconfigured_drives_are_commissioned_by_their_serials_then_checked_and_run() {
    // LSS windows on a real bus's timing: alone, as the docs' commission command.
    let _alone = hil_tests::one_real_time_test_at_a_time();
    let bus = hil_tests::private_udp_bus(93);
    let file = repo("protocol/bus-commission.toml");
    let args: Vec<String> = ["commission", "--bus", &bus, "--bus-config", &file, "--store"].iter().map(|s| s.to_string()).collect();
    commission_and_run(&bus, &file, &args, "protocol/bus-commission.toml");
    println!("plant-emulator --unconfigured --serials (bus-commission.toml's): commissioned, again (nothing to do), checked, 200 lockstep cycles");
}
