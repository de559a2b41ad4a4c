//! The machine as the launcher sees it during a real-time run: stalls and steal time.
//!
//! A missed deadline of a valve process is the service's fault only if the machine gave the
//! process its time. A thread that asks to sleep 2 ms and wakes much later saw the whole
//! machine stop (every process of the run shares its two cores), and the hypervisor's steal
//! time says how much of the run the virtual CPUs spent waiting for the host. The launcher
//! reports both next to the valves' missed deadlines (docs/service.md).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// A wake-up this much later than asked is a stall [s]: above the scheduler's batch jitter,
/// below the valves' lead (60 ms; it was 15 ms when this was chosen). Shorter hiccups can still
/// cost deadlines (after one, all the valves due queue for the two cores; docs/service.md has
/// a run that missed 5 with no stall counted), so a run without stalls is not proof that the
/// machine kept up.
pub const STALL_S: f64 = 10e-3;
/// How long the watching thread asks to sleep.
const NAP: Duration = Duration::from_millis(2);
/// Real-time (SCHED_FIFO) priorities (Linux's 1-99): the valve processes of
/// a real-time run at the lowest, so the machine's other work cannot hold a batch back, and the
/// watch above them, so no process of the run can delay it either.
const VALVE_PRIORITY: u8 = 1;
const WATCH_PRIORITY: u8 = 10;

/// Puts the calling thread under SCHED_FIFO at `priority`; false where that is not permitted
/// (it then stays at the normal priority).
fn set_fifo(priority: u8) -> bool {
    let Ok(value) = thread_priority::ThreadPriorityValue::try_from(priority) else {
        return false;
    };
    thread_priority::set_thread_priority_and_policy(
        thread_priority::thread_native_id(),
        thread_priority::ThreadPriority::Crossplatform(value),
        thread_priority::ThreadSchedulePolicy::Realtime(
            thread_priority::RealtimeThreadSchedulePolicy::Fifo,
        ),
    )
    .is_ok()
}

/// A valve process of a real-time run: its thread at the lowest real-time priority, where
/// permitted (root or CAP_SYS_NICE; else it stays at the normal priority, as the launcher's
/// watch does, whose report line says which it got). Its batches block on the WaitSet between
/// transitions, so it never holds a core it does not use; a spinning process (`--wait spin`)
/// must not be given it.
pub fn run_at_realtime_priority() {
    // Not permitted: the launcher's report line says so once (its watch gets the same answer).
    let _ = set_fifo(VALVE_PRIORITY);
}

/// What the watching thread saw.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Stalls {
    /// The thread ran at a real-time priority (SCHED_FIFO, permitted to root or with
    /// CAP_SYS_NICE): no process of the run could delay it, so what it saw was the machine's.
    /// At the normal priority, the run's own load can delay it too.
    pub realtime: bool,
    /// Wake-ups more than [`STALL_S`] late.
    pub count: u32,
    /// The longest gap between two wake-ups [s].
    pub longest_s: f64,
    /// When the longest began, from the start of the watch [s].
    pub longest_at_s: f64,
    /// The time all stalls took together [s].
    pub total_s: f64,
}

impl Stalls {
    /// Notes one gap of `gap_s` between wake-ups that began `at_s` into the watch.
    fn note(&mut self, at_s: f64, gap_s: f64) {
        if gap_s <= STALL_S + NAP.as_secs_f64() {
            return;
        }
        self.count += 1;
        self.total_s += gap_s;
        if gap_s > self.longest_s {
            self.longest_s = gap_s;
            self.longest_at_s = at_s;
        }
    }
}

/// The watching thread.
pub struct StallWatch {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<Stalls>,
    steal_at_start_s: Option<f64>,
}

impl StallWatch {
    /// Starts watching now.
    pub fn start() -> std::io::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let steal_at_start_s = steal_s();
        let thread = std::thread::Builder::new()
            .name("stall-watch".into())
            .spawn(move || {
                let realtime = set_fifo(WATCH_PRIORITY);
                let t0 = Instant::now();
                let mut stalls = Stalls {
                    realtime,
                    ..Stalls::default()
                };
                let mut last = t0;
                while !flag.load(Ordering::Relaxed) {
                    std::thread::sleep(NAP);
                    let now = Instant::now();
                    stalls.note(
                        last.duration_since(t0).as_secs_f64(),
                        now.duration_since(last).as_secs_f64(),
                    );
                    last = now;
                }
                stalls
            })?;
        Ok(Self {
            stop,
            thread,
            steal_at_start_s,
        })
    }

    /// Stops watching: the stalls seen and the steal time of the machine meanwhile [s] (None
    /// where /proc/stat does not say).
    pub fn finish(self) -> (Stalls, Option<f64>) {
        self.stop.store(true, Ordering::Relaxed);
        let stalls = self.thread.join().unwrap_or_default();
        let steal = match (self.steal_at_start_s, steal_s()) {
            (Some(a), Some(b)) => Some((b - a).max(0.0)),
            _ => None,
        };
        (stalls, steal)
    }
}

/// The machine's steal time since boot [s], from the first line of /proc/stat.
fn steal_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let ticks = steal_ticks(stat.lines().next()?)?;
    let per_s = nix::unistd::sysconf(nix::unistd::SysconfVar::CLK_TCK)
        .ok()
        .flatten()
        .filter(|&t| t > 0)?;
    Some(ticks as f64 / per_s as f64)
}

/// The steal field of the `cpu` line of /proc/stat: `cpu user nice system idle iowait irq
/// softirq steal ...` [ticks].
fn steal_ticks(cpu_line: &str) -> Option<u64> {
    let mut fields = cpu_line.split_whitespace();
    (fields.next()? == "cpu").then_some(())?;
    fields.nth(7)?.parse().ok()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn steal_is_the_eighth_number_of_the_cpu_line() {
        assert_eq!(
            steal_ticks("cpu  2859378 0 208897 2756987 7981 0 2969 4082 0 0"),
            Some(4082)
        );
        assert_eq!(steal_ticks("cpu0 1 2 3 4 5 6 7 8"), None);
        assert_eq!(steal_ticks("cpu 1 2 3"), None);
    }

    #[test]
    fn only_gaps_past_the_threshold_are_stalls() {
        let mut s = Stalls::default();
        s.note(0.0, 0.0011);
        s.note(1.0, 0.005);
        assert_eq!(s.count, 0);
        s.note(2.0, 0.120);
        s.note(3.0, 0.030);
        assert_eq!(s.count, 2);
        assert!((s.longest_s - 0.120).abs() < 1e-12 && s.longest_at_s == 2.0);
        assert!((s.total_s - 0.150).abs() < 1e-12);
    }

    #[test]
    fn a_stopped_process_is_seen_to_stall() {
        // SIGSTOP to ourselves from a helper process for 60 ms: the watcher's thread cannot
        // run meanwhile, so it must see a stall of about that length.
        let watch = StallWatch::start().unwrap();
        std::thread::sleep(Duration::from_millis(20));
        let me = std::process::id();
        let status = std::process::Command::new("sh")
            .arg("-c")
            .arg(format!("kill -STOP {me}; sleep 0.06; kill -CONT {me}"))
            .status()
            .unwrap();
        assert!(status.success());
        std::thread::sleep(Duration::from_millis(20));
        let (stalls, _) = watch.finish();
        assert!(stalls.count >= 1, "{stalls:?}");
        assert!(stalls.longest_s >= 0.05, "{stalls:?}");
    }
}
