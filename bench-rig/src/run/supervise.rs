//! `bench run`'s supervision, from the roles' ready to their exit: it records every tapped
//! sample, pairs plant sample k with verdict k, and ends the run on the final verdict, a stop
//! signal, or a role that died, left early or hung.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use hdrhistogram::Histogram;
use hil_harness::Scenario;
use hil_harness::bus;
use hil_harness::wire::{PlantSample, Role, SafetyVerdict, verdict_reason};
use sim_plant::closed_loop::{Summariser, TracePoint, contact_of};
use sim_plant::plant::Contact;

use super::capture::{Capture, TAP_BUFFER};
use super::console::Console;
use super::spawn::{Onlooker, RoleProc, describe, is_stopped, reap, reap_exited, wait_all_exit};
use crate::roles::Clock;
use bench_record::record::WriteFailed;
use bench_record::summary::{Latency, latency_of};

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Ending {
    Completed,
    /// A stop signal (SIGINT, SIGTERM, SIGHUP, SIGQUIT) to the orchestrator: exit 130.
    Interrupted(String),
    /// A role died, hung or left early: exit 1.
    Failed(String),
}

/// The stop signal that interrupted the run, by name, for its ending.
pub(super) fn interrupt_cause() -> &'static str {
    bus::stop_signal().unwrap_or("stop requested")
}

impl Ending {
    pub(super) fn describe(&self) -> String {
        match self {
            Ending::Completed => "completed".into(),
            Ending::Interrupted(m) | Ending::Failed(m) => m.clone(),
        }
    }
}

/// What the run flew, for its summary.
pub(super) struct Outcome {
    pub(super) trace: Summariser,
    pub(super) contact: Contact,
    /// Verdicts whose reason was not OK.
    pub(super) invalid: u64,
    pub(super) latency: Latency,
    pub(super) wall_s: f64,
}

/// The supervisor's pause after a pass that took `drained` samples (the most of any tap)
/// `elapsed` after the pass before. It polls rather than block on a listener, so as not to
/// add wake-ups to the chain; each pass costs a dozen system calls, which a one-CPU UML
/// guest traps one by one (every 0.5 ms, that was 44 % of its CPU in a 250-Hz CAN run). So
/// it paces itself to take about a sixteenth of a tap per pass, within [0.5, 5] ms: 5 ms
/// holds 20 cycles at 4 kHz, and a tap holds 1,024.
fn poll_pause(drained: usize, elapsed: Duration, last: Duration) -> Duration {
    const MIN: Duration = Duration::from_micros(500);
    const MAX: Duration = Duration::from_millis(5);
    let target = (TAP_BUFFER / 16) as u32;
    let pause = if drained == 0 { last * 2 } else { elapsed * target / drained.min(1 << 20) as u32 };
    pause.clamp(MIN, MAX)
}

/// Plant sample k paired with verdict k, streamed: the orchestrator's memory does not grow
/// with the run.
struct Pairing {
    pending: VecDeque<PlantSample>,
    verdicts: VecDeque<SafetyVerdict>,
    trace: Summariser,
    contact: Contact,
    invalid: u64,
    hist: Histogram<u64>,
    /// The final verdict has been paired.
    done: bool,
}

impl Pairing {
    fn new(s: &Scenario) -> anyhow::Result<Self> {
        Ok(Pairing {
            pending: VecDeque::new(),
            verdicts: VecDeque::new(),
            trace: Summariser::new(s),
            contact: Contact::Airborne,
            invalid: 0,
            hist: Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?,
            done: false,
        })
    }

    /// Pairs what both queues hold; each stream is in cycle order.
    fn pair(&mut self) {
        while let (Some(p), Some(v)) = (self.pending.front(), self.verdicts.front()) {
            match p.header.cycle.cmp(&v.header.cycle) {
                std::cmp::Ordering::Less => {
                    self.pending.pop_front();
                }
                std::cmp::Ordering::Greater => {
                    self.verdicts.pop_front();
                }
                std::cmp::Ordering::Equal => {
                    self.trace.push(&TracePoint::of(p, v));
                    self.contact = contact_of(p);
                    self.invalid += u64::from(v.reason != verdict_reason::OK);
                    self.hist.saturating_record(v.header.t_pub_ns.saturating_sub(p.header.t_pub_ns).max(1));
                    self.done |= v.header.is_final();
                    self.pending.pop_front();
                    self.verdicts.pop_front();
                }
            }
        }
    }

    fn outcome(self, wall_s: f64) -> Outcome {
        let latency = latency_of(&self.hist);
        Outcome { trace: self.trace, contact: self.contact, invalid: self.invalid, latency, wall_s }
    }
}

/// What the chain has shown of its progress, to judge its roles by.
struct Progress {
    /// The last cycle seen from each role of the chain.
    plant_k: Option<u64>,
    estimate_k: Option<u64>,
    verdict_k: Option<u64>,
    /// When anything last moved, and when /proc was last read.
    last_progress: Instant,
    last_state_check: Instant,
    /// The plant's last sample (or command) has been published: a clean exit is no longer early.
    final_seen: bool,
    /// A clean exit seen before that: judged after one more drain of the taps, since the last
    /// samples may have arrived between the drain and the reap.
    early_exit: Option<String>,
}

impl Progress {
    fn new() -> Self {
        Progress {
            plant_k: None,
            estimate_k: None,
            verdict_k: None,
            last_progress: Instant::now(),
            last_state_check: Instant::now(),
            final_seen: false,
            early_exit: None,
        }
    }

    /// The cycle the plant is at, for messages.
    fn cycle(&self) -> u64 {
        self.plant_k.map_or(0, |k| k + 1)
    }
}

/// Records what every tap holds and queues plant samples and verdicts for pairing; returns
/// the most samples taken from any tap (faults are few, and not counted).
fn drain(cap: &mut Capture, pairing: &mut Pairing, p: &mut Progress) -> anyhow::Result<usize> {
    let mut drained = [0usize; 5];
    while let Some(s) = cap.taps.plant.try_recv()? {
        cap.plant(&s)?;
        p.plant_k = Some(s.header.cycle);
        p.final_seen |= s.header.is_final();
        pairing.pending.push_back(s);
        drained[0] += 1;
    }
    while let Some(e) = cap.taps.estimate.try_recv()? {
        cap.estimate(&e)?;
        p.estimate_k = Some(e.header.cycle);
        drained[1] += 1;
    }
    while let Some(f) = cap.taps.fault.try_recv()? {
        cap.fault(&f)?;
    }
    if let Some((cmd, tel)) = &cap.taps.esc {
        while let Some(c) = cmd.try_recv()? {
            cap.esc_command(&c)?;
            p.final_seen |= c.header.is_final();
            drained[2] += 1;
        }
        while let Some(t) = tel.try_recv()? {
            cap.esc_telemetry(&t)?;
            drained[3] += 1;
        }
    }
    while let Some(v) = cap.taps.verdict.try_recv()? {
        cap.verdict(&v)?;
        p.verdict_k = Some(v.header.cycle);
        pairing.verdicts.push_back(v);
        drained[4] += 1;
    }
    Ok(drained.iter().copied().max().unwrap_or(0))
}

/// The run's parts the loop works on. Each is orchestrate's, which tears them down in order
/// after it.
pub(super) struct Supervisor<'a> {
    pub(super) s: &'a Scenario,
    pub(super) clock: Clock,
    pub(super) roles: &'a [Role],
    pub(super) control: &'a bus::ControlChannel,
    pub(super) procs: &'a mut [RoleProc],
    pub(super) onlookers: &'a mut [Onlooker],
    pub(super) cap: Capture<'a>,
    pub(super) hang: Duration,
    pub(super) console: &'a mut Console,
    /// The run's segments in /dev/shm, given their pages before the start and as they come.
    pub(super) shm: &'a mut bus::ShmReservation,
}

/// How often segments made after the start (an onlooker that joins) get their pages.
const SHM_RESERVE_EVERY: Duration = Duration::from_secs(1);

impl Supervisor<'_> {
    /// Starts the run once every role is ready (`on_start` at cycle 0) and supervises it to
    /// its end.
    pub(super) fn run(mut self, on_start: &mut dyn FnMut()) -> anyhow::Result<(Outcome, Ending)> {
        let mut pairing = Pairing::new(self.s)?;
        let start = match self.start(on_start)? {
            Ok(t) => t,
            // Nothing flew; the summary says why.
            Err(ending) => return Ok((pairing.outcome(f64::MIN_POSITIVE), ending)),
        };
        let mut progress = Progress::new();
        let (mut last_pass, mut pause) = (Instant::now(), Duration::ZERO);
        let ending = loop {
            let most = match drain(&mut self.cap, &mut pairing, &mut progress) {
                Ok(most) => most,
                Err(e) => match e.downcast_ref::<WriteFailed>() {
                    Some(w) => break Ending::Failed(write_failed(&e, w, progress.cycle())),
                    None => return Err(e),
                },
            };
            pairing.pair();
            if let Err(e) = self.shm.poll(SHM_RESERVE_EVERY) {
                break Ending::Failed(format!("at cycle {}: {e}", progress.cycle()));
            }
            if let Some(e) = self.self_stopped(last_pass + pause, &progress) {
                break e;
            }
            if let Some(e) = self.ended(&pairing, &mut progress)? {
                break e;
            }
            for o in self.onlookers.iter_mut() {
                o.check();
            }
            let now = Instant::now();
            if let Some(e) = self.hung(&mut progress, most > 0, now) {
                break e;
            }
            pause = poll_pause(most, now - last_pass, pause);
            last_pass = now;
            std::thread::sleep(pause);
        };
        let outcome = pairing.outcome(start.elapsed().as_secs_f64());
        if ending != Ending::Completed {
            return Ok((outcome, ending));
        }
        // The roles that have no last sample to go by (esc-sim) leave on STOP.
        self.control.broadcast_stop(u64::MAX, 0)?;
        // Let the roles exit on their own, then reap them.
        if let Some(failed) = wait_all_exit(self.procs, Duration::from_secs(5))? {
            return Ok((outcome, Ending::Failed(format!("{failed} at the end of the run"))));
        }
        Ok((outcome, Ending::Completed))
    }

    /// Waits for every role's ready, then starts cycle 0; returns when it did, or the ending
    /// of a run that cannot start (its shared memory has no room).
    fn start(&mut self, on_start: &mut dyn FnMut()) -> anyhow::Result<Result<Instant, Ending>> {
        let check_children = |procs: &mut [RoleProc]| -> anyhow::Result<()> {
            match reap_exited(procs)? {
                Some(failed) => bail!("{failed}; stopping the run"),
                None => Ok(()),
            }
        };
        let procs = &mut *self.procs;
        self.control
            .wait_for_ready(self.roles, Duration::from_secs(30), || {
                check_children(procs).map_err(|e| bus::HandshakeError::Peer(format!("{e:#}")))
            })
            .context("starting the roles")?;
        // Every role's publishers exist now. Attached before the start, a full tap blocks its
        // publisher even if this process is held up before its first pass; unattached, lockstep
        // samples past the tap's 1,024 were dropped (a CI run lost 18,501 cycles so).
        self.cap.taps.attach()?;
        // Every segment of the run exists now: given its pages, a full /dev/shm fails here,
        // not with a SIGBUS in flight.
        if let Err(e) = self.shm.reserve_new() {
            return Ok(Err(Ending::Failed(format!(
                "before the start: {e}; nothing flew, and the run's shared memory is removed"
            ))));
        }
        self.console.start();
        // The wall clock starts before START goes out: no role can fly before it, so a
        // real-time flight's wall time is never shorter than its cycles.
        let t0 = Instant::now();
        self.control.broadcast_start(self.s.cycles())?;
        on_start();
        Ok(Ok(t0))
    }

    /// The end by the final verdict, a stop signal, or a role that exited; `None` while the
    /// run goes on.
    fn ended(&mut self, pairing: &Pairing, p: &mut Progress) -> anyhow::Result<Option<Ending>> {
        if pairing.done {
            return Ok(Some(Ending::Completed));
        }
        if bus::stop_requested() {
            let cause = interrupt_cause();
            let m = format!("interrupted ({cause}) after {} cycles", pairing.trace.cycles());
            return Ok(Some(Ending::Interrupted(m)));
        }
        if let Some(e) = p.early_exit.take()
            && !p.final_seen
        {
            return Ok(Some(Ending::Failed(e)));
        }
        let cycle = p.cycle();
        let mut failed = None;
        for (role, st) in reap(self.procs)? {
            if !st.success() {
                failed.get_or_insert(format!("role {role} died ({}) at cycle {cycle}", describe(&st)));
            } else if !p.final_seen {
                p.early_exit.get_or_insert(format!("role {role} exited early ({}) at cycle {cycle}", describe(&st)));
            }
        }
        Ok(failed.map(Ending::Failed))
    }

    /// The orchestrator itself was stopped (SIGSTOP, then SIGCONT) for the hang bound past the
    /// pass `due`: the run went unsupervised (in real time the plant held up on its full tap,
    /// so the flight froze), and the role found behind once it ran again is not to blame. A
    /// stall of the machine (no SIGCONT) is flown through, as before.
    fn self_stopped(&self, due: Instant, p: &Progress) -> Option<Ending> {
        let late = Instant::now().saturating_duration_since(due);
        (bus::take_continued() && late >= self.hang).then(|| {
            Ending::Failed(format!(
                "orchestrator stopped (SIGSTOP) for {} ms at cycle {}: the run went unsupervised",
                late.as_millis(),
                p.cycle()
            ))
        })
    }

    /// A role that hangs: stopped, behind its input (real time), or the whole chain without
    /// progress for the hang bound.
    fn hung(&mut self, p: &mut Progress, got: bool, now: Instant) -> Option<Ending> {
        if got || p.early_exit.is_some() {
            // A role that just left is judged next round, not taken for a hang of its peer.
            p.last_progress = now;
        }
        let (cycle, hang) = (p.cycle(), self.hang);
        if let Some(role) = self.stopped(p, now) {
            let m = format!("role {role} hung at cycle {cycle}: stopped (SIGSTOP) for {} ms", hang.as_millis());
            return Some(Ending::Failed(m));
        }
        let lag = (hang.as_secs_f64() * f64::from(self.s.rate_hz)) as u64;
        if let Some(role) = self.lagging(p, lag).filter(|_| p.early_exit.is_none()) {
            return Some(Ending::Failed(format!("role {role} hung at cycle {cycle}: {lag} cycles behind its input")));
        }
        if now - p.last_progress >= hang {
            // The chain is plant → observer → monitor → plant: the first role whose output
            // lags its input is the one that hangs.
            let role = if p.estimate_k < p.plant_k {
                Role::Observer
            } else if p.verdict_k < p.estimate_k {
                Role::Monitor
            } else {
                Role::Plant
            };
            return Some(Ending::Failed(format!(
                "role {role} hung at cycle {cycle}: no progress for {} ms",
                hang.as_millis()
            )));
        }
        None
    }

    /// A role stopped (SIGSTOP) for the hang bound: a hang whatever the chain does. Reads
    /// /proc (and lets the console take its input) every 10 ms.
    fn stopped(&mut self, p: &mut Progress, now: Instant) -> Option<Role> {
        if now - p.last_state_check >= Duration::from_millis(10) {
            p.last_state_check = now;
            self.console.poll();
            for r in self.procs.iter_mut().filter(|r| r.status.is_none()) {
                r.stopped_since = if is_stopped(r.child.id()) { r.stopped_since.or(Some(now)) } else { None };
            }
        }
        self.procs.iter().find(|r| r.stopped_since.is_some_and(|t| now - t >= self.hang)).map(|r| r.role)
    }

    /// In real time the plant runs on; a role whose output falls `lag` cycles behind its
    /// input hangs. In lockstep the plant waits, so a hang is the no-progress case (and a
    /// recorder that fell behind on one tap must not look like a lagging role).
    fn lagging(&self, p: &Progress, lag: u64) -> Option<Role> {
        let behind = |ahead: Option<u64>, own: Option<u64>| ahead.is_some_and(|a| a > own.map_or(0, |o| o + 1) + lag);
        if self.clock == Clock::Lockstep {
            None
        } else if behind(p.plant_k, p.estimate_k) {
            Some(Role::Observer)
        } else if behind(p.estimate_k, p.verdict_k) {
            Some(Role::Monitor)
        } else {
            None
        }
    }
}

/// The ending of a run whose recording could not be written at `cycle`: the file and why,
/// what of the flight it keeps (the recorder cut it back to its last flush), and the room left.
fn write_failed(e: &anyhow::Error, w: &WriteFailed, cycle: u64) -> String {
    let dir = w.path.parent().unwrap_or(std::path::Path::new("."));
    let room = bus::Room::of(dir).map_or_else(|_| String::new(), |r| format!("; the disk has {r}"));
    format!(
        "recording stopped at cycle {cycle}: {}; {} keeps the flight up to its last flush, at most {} ms before (bench recover {} rewrites it, given room for a copy){room}",
        crate::exit::error_line(e),
        w.path.display(),
        bench_record::record::FLUSH_EVERY.as_millis(),
        dir.display()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn the_supervisor_takes_a_sixteenth_of_a_tap_per_pass() {
        // Lockstep at 50,000 cycles/s: 50 samples in 1 ms, so 64 in 1.28 ms.
        assert_eq!(poll_pause(50, MS, MS / 2), Duration::from_micros(1280));
        // Faster than a tap's sixteenth every 0.5 ms: no shorter than 0.5 ms.
        assert_eq!(poll_pause(500, MS, MS), MS / 2);
        // Real time at 1 kHz: 5 samples in 5 ms would allow 64 ms; 5 ms at most.
        assert_eq!(poll_pause(5, 5 * MS, 5 * MS), 5 * MS);
        // Nothing came: twice as long each pass, up to 5 ms.
        assert_eq!(poll_pause(0, MS, Duration::ZERO), MS / 2);
        assert_eq!(poll_pause(0, MS, 2 * MS), 4 * MS);
        assert_eq!(poll_pause(0, MS, 4 * MS), 5 * MS);
    }
}
