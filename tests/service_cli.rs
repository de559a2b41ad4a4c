//! The multi-process service as a user runs it: `camless up` spawning the scheduler and one
//! iceoryx2 process per valve. Real processes, real shared memory, a unique bus prefix per test
//! so tests in parallel never meet.
#![allow(clippy::unwrap_used)]

mod common;
use common::*;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// A bus prefix no other test or run uses.
fn prefix(tag: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("cmlt{}{tag}{nanos}_", std::process::id())
}

/// Files of `prefix` left in /dev/shm or /tmp/iceoryx2 (recursively).
fn leftovers(prefix: &str) -> Vec<String> {
    fn walk(dir: &Path, prefix: &str, out: &mut Vec<String>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            if e.file_name().to_string_lossy().contains(prefix) {
                out.push(p.display().to_string());
            }
            if p.is_dir() {
                walk(&p, prefix, out);
            }
        }
    }
    let mut out = Vec::new();
    walk(Path::new("/dev/shm"), prefix, &mut out);
    walk(Path::new("/tmp/iceoryx2"), prefix, &mut out);
    out
}

/// `camless up ARGS`, its stderr lines delivered on a channel (read on a thread, so the child
/// never blocks on a full pipe).
fn spawn_up(args: &[&str]) -> (std::process::Child, std::sync::mpsc::Receiver<String>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_camless"))
        .arg("up")
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    (child, rx)
}

/// The stderr lines still to come, until the child's stderr closes (the reader thread ends).
fn rest(rx: &std::sync::mpsc::Receiver<String>) -> Vec<String> {
    let mut out = Vec::new();
    while let Ok(line) = rx.recv_timeout(Duration::from_secs(10)) {
        out.push(line);
    }
    out
}

/// The stderr lines up to the scheduler's "valves ready" (every valve has designed its
/// controller and announced itself: the run is under way).
fn until_ready(rx: &std::sync::mpsc::Receiver<String>) -> Vec<String> {
    let mut log = Vec::new();
    let since = Instant::now();
    while !log.iter().any(|l: &String| l.contains("valves ready")) {
        assert!(since.elapsed() < Duration::from_secs(90), "{log:?}");
        if let Ok(line) = rx.recv_timeout(Duration::from_millis(100)) {
            log.push(line);
        }
    }
    log
}

/// The flags of a virtual-time run of `cycles` with seed 9 on bus `prefix`, JSON report and
/// transitions to `csv`.
fn virtual_run(cycles: u64, prefix: &str, csv: &Path) -> Vec<String> {
    [
        "--clock",
        "virtual",
        "--cycles",
        &cycles.to_string(),
        "--seed",
        "9",
        "--prefix",
        prefix,
        "--json",
        "--events",
        csv.to_str().unwrap(),
    ]
    .map(String::from)
    .to_vec()
}

/// The arguments as the `&str`s the helpers take.
fn strs(args: &[String]) -> Vec<&str> {
    args.iter().map(String::as_str).collect()
}

/// A temporary directory (removed when dropped) and in it the paths of the service's and the
/// simulation's `--events` CSV files.
fn event_files() -> (tempfile::TempDir, PathBuf, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let (up, sim) = (dir.path().join("up.csv"), dir.path().join("sim.csv"));
    (dir, up, sim)
}

/// `camless sim` of the service's default operating point (1500 rpm, load 0.6) with seed 9:
/// its `--events` CSV, written to `path`.
fn sim_events(cycles: u64, path: &Path) -> String {
    ok(&[
        "sim",
        "--rpm",
        "1500",
        "--load",
        "0.6",
        "--cycles",
        &cycles.to_string(),
        "--seed",
        "9",
        "--events",
        path.to_str().unwrap(),
    ]);
    std::fs::read_to_string(path).unwrap()
}

#[test]
fn virtual_time_processes_give_the_simulation_s_transitions_and_leave_nothing() {
    let (_dir, up_csv, sim_csv) = event_files();
    let p = prefix("eq");
    let mut args = vec!["up".to_string()];
    args.extend(virtual_run(4, &p, &up_csv));
    let out = ok(&strs(&args));
    let report = json(&out);
    has_keys(
        &report,
        &[
            "valves",
            "total",
            "missing",
            "lost_messages",
            "real_time_factor",
        ],
    );
    assert_eq!(report["missing"], 0, "{out}");
    assert_eq!(report["lost_messages"], 0, "{out}");
    assert_eq!(report["valves"].as_array().unwrap().len(), 16);
    let b = sim_events(4, &sim_csv);
    let a = std::fs::read_to_string(&up_csv).unwrap();
    assert_eq!(a.lines().count(), 1 + 16 * 4 * 2);
    assert!(
        a == b,
        "the service's transitions differ from the simulation's"
    );
    assert!(leftovers(&p).is_empty(), "{:?}", leftovers(&p));
}

/// The child processes of `launcher`: pid and command-line arguments.
fn children(launcher: u32) -> Vec<(i32, Vec<String>)> {
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for e in dir.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
        // Field 4 is the parent pid; the command name in field 2 may contain spaces.
        let ppid = stat
            .rsplit(')')
            .next()
            .and_then(|rest| rest.split_whitespace().nth(1))
            .and_then(|s| s.parse::<u32>().ok());
        if ppid != Some(launcher) {
            continue;
        }
        let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        let args = cmdline
            .split(|b| *b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        out.push((pid, args));
    }
    out
}

/// The pid of the valve process of `valve` in a run.
fn valve_pid(launcher: u32, valve: &str) -> Option<i32> {
    children(launcher)
        .into_iter()
        .find(|(_, args)| {
            args.iter().any(|a| a == "valve-controller") && args.iter().any(|a| a == valve)
        })
        .map(|(pid, _)| pid)
}

/// Linux's SCHED_FIFO.
const SCHED_FIFO: u32 = 1;

/// The scheduling policy of process `pid` (field 41 of /proc/PID/stat).
fn scheduling_policy(pid: i32) -> u32 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    // Fields after the command name (which may hold spaces) start at field 3.
    let after = &stat[stat.rfind(')').unwrap() + 2..];
    after.split(' ').nth(41 - 3).unwrap().parse().unwrap()
}

/// The effective user id of this test process.
fn effective_uid() -> u32 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let line = status.lines().find(|l| l.starts_with("Uid:")).unwrap();
    line.split_whitespace().nth(2).unwrap().parse().unwrap()
}

/// The pid of the scheduler process of a run.
fn scheduler_pid(launcher: u32) -> Option<i32> {
    children(launcher)
        .into_iter()
        .find(|(_, args)| args.iter().any(|a| a == "scheduler"))
        .map(|(pid, _)| pid)
}

#[test]
fn a_killed_valve_process_is_restarted_and_its_missing_events_are_reported() {
    let p = prefix("kill");
    let (output, log) = kill_valve_under_way(&p, "c2.ex1", &[]);
    assert!(output.status.success(), "{log}");
    assert!(log.contains("c2.ex1") && log.contains("died"), "{log}");
    assert!(log.contains("restarted"), "{log}");
    let report = json(&String::from_utf8_lossy(&output.stdout));
    assert_eq!(report["restarts"], 1, "{report}");
    let valves = report["valves"].as_array().unwrap();
    for v in valves {
        if v["valve"] == "c2.ex1" {
            assert_eq!(v["processes"], 2, "{v}");
            let missing = v["missing"].as_u64().unwrap();
            assert!(missing > 0, "the outage left no missing events: {v}");
            // The restarted valve flew again after its start-up.
            assert!(v["reported"].as_u64().unwrap() > 0, "{v}");
        } else {
            assert_eq!(v["missing"], 0, "{v}");
        }
    }
    assert_eq!(report["lost_messages"], 0, "{report}");
    assert!(leftovers(&p).is_empty(), "{:?}", leftovers(&p));
}

/// The learned flights (both directions) in a valve memory file.
fn learned_flights(path: &Path) -> u64 {
    let text = std::fs::read_to_string(path).unwrap();
    let memory: toml::Value = toml::from_str(&text).unwrap();
    ["towards_upper", "towards_lower"]
        .iter()
        .map(|d| memory["learned"][d]["cycles"].as_integer().unwrap() as u64)
        .sum()
}

#[test]
fn a_restarted_valve_process_goes_on_from_its_memory() {
    // Issue 3: the learned table survives a process restart. The learning controller's valve
    // c2.in1 is killed under way; the process started in its place loads the memory its
    // predecessor wrote (every 10 events) and learns on from it.
    let p = prefix("memory");
    let state = tempfile::tempdir().unwrap();
    let dir = state.path().to_str().unwrap();
    let (output, log) = kill_valve_under_way(
        &p,
        "c2.in1",
        &["--controller", "lq-learn", "--state-dir", dir],
    );
    assert!(output.status.success(), "{log}");
    let loaded = log
        .lines()
        .find(|l| l.starts_with("valve c2.in1: goes on from its memory"))
        .unwrap_or_else(|| panic!("the restarted valve did not load its memory: {log}"));
    let before: u64 = loaded
        .split('(')
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{loaded}"));
    assert!(before >= 20, "{loaded}");
    // Only the killed valve was restarted, so only it loaded a memory; every valve wrote one
    // at the end, the restarted one learned on from what it loaded.
    assert_eq!(log.matches("goes on from its memory").count(), 1, "{log}");
    for v in ["c1.in1", "c2.in1", "c4.ex2"] {
        let flights = learned_flights(&state.path().join(format!("{v}.toml")));
        assert!(flights > 2 * 300, "{v}: {flights} learned flights");
    }
    assert!(learned_flights(&state.path().join("c2.in1.toml")) > before);
    assert!(leftovers(&p).is_empty(), "{:?}", leftovers(&p));
}

#[test]
fn a_memory_of_another_controller_is_refused_before_anything_starts() {
    let p = prefix("memref");
    let state = tempfile::tempdir().unwrap();
    let dir = state.path().to_str().unwrap();
    let run = |controller: &str| {
        camless(&[
            "up",
            "--clock",
            "virtual",
            "--cycles",
            "2",
            "--controller",
            controller,
            "--state-dir",
            dir,
            "--prefix",
            &p,
        ])
    };
    let first = run("lq-learn");
    assert!(first.status.success(), "{}", stderr(&first));
    assert!(state.path().join("c3.ex1.toml").exists());
    let second = run("lq");
    assert_eq!(second.status.code(), Some(1), "{}", stderr(&second));
    let err = stderr(&second);
    assert!(
        err.contains("c1.in1.toml") && err.contains("learned by controller lq-learn"),
        "{err}"
    );
    assert!(!err.contains("pid"), "processes were started: {err}");
    // A file that is not a memory names its path and what is wrong with it.
    let bad = state.path().join("c1.in1.toml");
    std::fs::write(&bad, "version = 1\nvalve = 3\n").unwrap();
    let third = run("lq-learn");
    assert_eq!(third.status.code(), Some(1));
    let err = stderr(&third);
    assert!(
        err.contains("c1.in1.toml") && err.contains("valve"),
        "{err}"
    );
    assert!(leftovers(&p).is_empty(), "{:?}", leftovers(&p));
}

#[test]
fn a_run_without_a_state_dir_removes_its_own() {
    let p = prefix("memtmp");
    let out = camless(&["up", "--clock", "virtual", "--cycles", "2", "--prefix", &p]);
    let err = stderr(&out);
    assert!(out.status.success(), "{err}");
    let dir = err
        .lines()
        .find_map(|l| l.strip_prefix("camless up: valve memories in "))
        .and_then(|l| l.strip_suffix(" (the run's own, removed at its end)"))
        .unwrap_or_else(|| panic!("no state directory announced: {err}"));
    assert!(dir.contains(&p), "{dir}");
    assert!(!Path::new(dir).exists(), "{dir} was left behind");
}

/// A virtual-time run of 600 cycles on bus `prefix` (JSON report, `extra` flags) whose valve
/// process of `valve` is killed outright once the run is under way: its output and stderr.
fn kill_valve_under_way(prefix: &str, valve: &str, extra: &[&str]) -> (Output, String) {
    let mut args = vec![
        "--clock",
        "virtual",
        "--cycles",
        "600",
        "--prefix",
        prefix,
        "--ack-timeout-ms",
        "1000",
        "--json",
    ];
    args.extend_from_slice(extra);
    let (mut child, rx) = spawn_up(&args);
    let launcher = child.id();
    let mut log = until_ready(&rx);
    std::thread::sleep(Duration::from_secs(1));
    let victim = valve_pid(launcher, valve).unwrap_or_else(|| panic!("the process of {valve}"));
    assert!(
        child.try_wait().unwrap().is_none(),
        "the run ended before the kill"
    );
    kill_hard(victim);
    let output = child.wait_with_output().unwrap();
    log.extend(rest(&rx));
    (output, log.join("\n"))
}

fn kill_hard(pid: i32) {
    let status = Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}

#[test]
fn sigterm_stops_a_real_time_run_in_order_and_cleans_up() {
    let p = prefix("term");
    let (mut child, rx) = spawn_up(&["--prefix", &p, "--json"]);
    // Under way, then two seconds of engine.
    let mut log = until_ready(&rx);
    std::thread::sleep(Duration::from_secs(2));
    assert!(child.try_wait().unwrap().is_none(), "up ended by itself");
    // A flying valve process runs at the lowest real-time priority where that is permitted.
    let valve = valve_pid(child.id(), "c1.in1").expect("the valve process of c1.in1");
    let policy = scheduling_policy(valve);
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let since = Instant::now();
    let output = child.wait_with_output().unwrap();
    assert!(since.elapsed() < Duration::from_secs(20));
    log.extend(rest(&rx));
    let log = log.join("\n");
    assert!(output.status.success(), "{log}");
    assert!(log.contains("stopping"), "{log}");
    if effective_uid() == 0 {
        assert_eq!(policy, SCHED_FIFO, "{log}");
    } else {
        // Not permitted here: the launcher's watch says it ran at the normal priority.
        assert!(log.contains("at normal priority"), "{log}");
    }
    // The machine's stalls and steal time are reported beside the valves' missed deadlines.
    assert!(
        log.lines()
            .any(|l| l.starts_with("camless up: machine: ") && l.contains("steal time")),
        "{log}"
    );
    let report = json(&String::from_utf8_lossy(&output.stdout));
    assert_eq!(report["clock"], "real");
    assert!(
        report["total"]["transitions"].as_u64().unwrap() > 0,
        "{report}"
    );
    assert_eq!(report["lost_messages"], 0, "{report}");
    assert!(leftovers(&p).is_empty(), "{:?}", leftovers(&p));
}

#[test]
fn bad_flags_are_refused_before_anything_starts() {
    let err = fails(&["up", "--rpm", "99999"], 2);
    assert!(err.contains("--rpm") && err.contains("99999"), "{err}");
    let err = fails(&["up", "--prefix", "no/slash"], 2);
    assert!(err.contains("prefix") && err.contains("no/slash"), "{err}");
    let err = fails(&["up", "--clock", "virtual", "--duration", "3"], 2);
    assert!(err.contains("--duration"), "{err}");
    let err = fails(&["valve-controller", "--valve", "c9.in9"], 2);
    assert!(err.contains("--valve") && err.contains("c9.in9"), "{err}");
}

/// `camless up ARGS` (with `--json`), the scheduler killed with SIGKILL `after` the valves are
/// ready: the launcher must report it, resume the run with a new one and end well. The report.
fn up_with_the_scheduler_killed_after(args: &[&str], after: Duration) -> serde_json::Value {
    let (child, rx) = spawn_up(args);
    let mut log = until_ready(&rx);
    std::thread::sleep(after);
    let victim = scheduler_pid(child.id()).expect("the scheduler process");
    kill_hard(victim);
    let output = child.wait_with_output().unwrap();
    log.extend(rest(&rx));
    let log = log.join("\n");
    assert!(output.status.success(), "{log}");
    assert!(log.contains("the scheduler died"), "{log}");
    assert!(log.contains("scheduler resumed"), "{log}");
    json(&String::from_utf8_lossy(&output.stdout))
}

#[test]
fn a_killed_scheduler_is_replaced_and_the_run_goes_on_with_the_simulation_s_transitions() {
    let (_dir, up_csv, sim_csv) = event_files();
    let p = prefix("resume");
    let args = virtual_run(300, &p, &up_csv);
    // Under way (about 7 times real time: cycle 100 or so), then the scheduler killed outright.
    let report = up_with_the_scheduler_killed_after(&strs(&args), Duration::from_millis(1000));
    let resumed = report["resumed_at_cycle"]
        .as_u64()
        .expect("resumed_at_cycle");
    assert!(resumed > 0 && resumed < 300, "{report}");
    assert_eq!(report["missing"], 0, "{report}");
    assert_eq!(report["lost_messages"], 0, "{report}");
    assert!(leftovers(&p).is_empty(), "{:?}", leftovers(&p));
    // The valves went on as if nothing happened: every transition the new scheduler received
    // is the simulation's, and from the resume on it received all of them.
    let sim = sim_events(300, &sim_csv);
    let up = std::fs::read_to_string(&up_csv).unwrap();
    let (up_head, sim_head) = (up.lines().next(), sim.lines().next());
    assert_eq!(up_head, sim_head);
    let cycle_col = sim_head
        .unwrap()
        .split(',')
        .position(|c| c == "cycle")
        .unwrap();
    let cycle = |line: &str| {
        line.split(',')
            .nth(cycle_col)
            .unwrap()
            .parse::<u64>()
            .unwrap()
    };
    let sim_rows: std::collections::HashSet<&str> = sim.lines().skip(1).collect();
    let up_rows: std::collections::HashSet<&str> = up.lines().skip(1).collect();
    assert!(up_rows.iter().all(|r| sim_rows.contains(r)));
    let after: Vec<&&str> = sim_rows.iter().filter(|r| cycle(r) >= resumed).collect();
    assert_eq!(after.len() as u64, 16 * 2 * (300 - resumed));
    assert!(after.iter().all(|r| up_rows.contains(**r)));
}

#[test]
fn a_scheduler_that_keeps_dying_ends_the_run_with_an_error_and_leaves_nothing() {
    let p = prefix("sched");
    let (mut child, rx) = spawn_up(&[
        "--clock", "virtual", "--cycles", "5000", "--prefix", &p, "--json",
    ]);
    let mut log = until_ready(&rx);
    let launcher = child.id();
    // Every scheduler killed as soon as it shows up: the launcher replaces three, then gives up.
    let since = Instant::now();
    let mut killed = Vec::new();
    while child.try_wait().unwrap().is_none() {
        assert!(since.elapsed() < Duration::from_secs(30), "{log:?}");
        if let Some(pid) = scheduler_pid(launcher).filter(|p| !killed.contains(p)) {
            kill_hard(pid);
            killed.push(pid);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let output = child.wait_with_output().unwrap();
    log.extend(rest(&rx));
    let log = log.join("\n");
    assert_eq!(output.status.code(), Some(1), "{log}");
    assert_eq!(killed.len(), 4, "{log}");
    assert!(log.contains("giving up"), "{log}");
    assert!(log.contains("error: the scheduler failed"), "{log}");
    assert!(leftovers(&p).is_empty(), "{:?}", leftovers(&p));
}

#[test]
fn a_killed_scheduler_is_replaced_in_real_time_on_the_valves_clock() {
    let p = prefix("rtresume");
    let report = up_with_the_scheduler_killed_after(
        &["--duration", "6", "--prefix", &p, "--json"],
        Duration::from_millis(2000),
    );
    // The new scheduler took the engine's time from the valves: it resumed at a cycle of the
    // run under way (1500 rpm: 12.5 cycles a second, killed after about 2 s) and ended the
    // run at the first one's 6 s of engine time.
    let resumed = report["resumed_at_cycle"]
        .as_u64()
        .expect("resumed_at_cycle");
    assert!((15..60).contains(&resumed), "{report}");
    let planned = report["cycles"].as_u64().unwrap();
    assert!((70..=80).contains(&planned), "{report}");
    // What it commanded all arrived; the cycles that began while no scheduler ran are said.
    assert_eq!(report["missing"], 0, "{report}");
    assert_eq!(report["lost_messages"], 0, "{report}");
    // (About 8 alone on the machine; under load, with other tests' processes, 20-30.)
    let not_commanded = report["cycles_not_commanded"].as_u64().unwrap();
    assert!(resumed + not_commanded < planned, "{report}");
    assert!(leftovers(&p).is_empty(), "{:?}", leftovers(&p));
}

/// `cargo run` replaces itself with the launcher, so the compiler it ran and reaped is already
/// among the process's reaped children when the run starts: the CPU the launcher reports must
/// be the run's alone. A shell burns CPU in a child, reaps it, prints its `times`, and execs
/// into `camless up` (open loop, virtual time: a run of well under a second of CPU).
#[test]
fn the_reported_cpu_is_the_run_s_not_what_the_process_reaped_before() {
    let p = prefix("cpu");
    let script = format!(
        "sh -c 'i=0; while [ $i -lt 3000000 ]; do i=$((i+1)); done'; times; \
         exec \"$0\" up --clock virtual --cycles 2 --controller open-loop --prefix {p}"
    );
    let out = Command::new("sh")
        .args(["-c", &script, env!("CARGO_BIN_EXE_camless")])
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stderr}");
    // `times`: the shell's user and system time, then its children's: "0m2.910000s 0m0.000000s".
    let seconds = |field: &str| -> f64 {
        let (m, s) = field.trim_end_matches('s').split_once('m').unwrap();
        m.parse::<f64>().unwrap() * 60.0 + s.parse::<f64>().unwrap()
    };
    let children = stdout
        .lines()
        .nth(1)
        .unwrap_or_else(|| panic!("no `times` line in {stdout}"));
    let burnt: f64 = children.split_whitespace().map(seconds).sum();
    assert!(
        burnt > 1.0,
        "the burner took only {burnt} s of CPU: too little to tell"
    );
    let line = stderr
        .lines()
        .find(|l| l.contains(" processes, "))
        .unwrap_or_else(|| panic!("no summary line in {stderr}"));
    let cpu: f64 = line
        .split("CPU ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no CPU figure in {line}"));
    assert!(
        cpu < burnt,
        "reported {cpu} s of CPU for the run, the burner before it took {burnt} s: {line}"
    );
    assert!(leftovers(&p).is_empty(), "{:?}", leftovers(&p));
}
