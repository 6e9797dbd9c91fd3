//! The roles of a bench run, each a separate OS process started by `bench run`: plant
//! (airframe + flight controller), observer, monitor and fault injector, one file each.
//! Each role calls the same library functions as `bench sim` and only moves samples; the
//! set-up they share (CPU, priority, scenario and overrides, bus, node) is [`RoleContext`].

mod fault_injector;
mod monitor;
mod observer;
mod plant;
mod rpm_estimate;

pub use fault_injector::fault_injector;
pub use monitor::monitor;
pub use observer::observer;
pub use plant::plant;

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Args, ValueEnum};
use hil_harness::Scenario;
use hil_harness::bus::{self, BusConfig, BusError, RecvError, RoleNode, WaitStrategy};
use hil_harness::wire::{Role, Topic};
use serde::{Deserialize, Serialize};

/// Lockstep: the plant waits for verdict k before step k + 1 (deterministic, CI).
/// Real time: the plant steps on an absolute timer and flies the latest verdict (bench).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
pub enum Clock {
    Lockstep,
    Realtime,
}

impl Clock {
    /// Whole cycles since a plant sample was published at `pub_ns` (its `t_pub_ns`, on the
    /// shared monotonic clock). Real time: its age. Lockstep: 0, since the plant waits for
    /// every role; also 0 for an unstamped sample.
    pub fn cycles_since(self, pub_ns: u64, dt_ns: u64) -> u64 {
        match self {
            Clock::Realtime if pub_ns != 0 => bus::monotonic_ns().saturating_sub(pub_ns) / dt_ns.max(1),
            _ => 0,
        }
    }
}

/// What every role is told by the orchestrator.
#[derive(Debug, Clone, Args)]
pub struct RoleArgs {
    /// Scenario TOML.
    #[arg(long)]
    pub scenario: PathBuf,
    /// Run id (the iceoryx2 prefix is derived from it).
    #[arg(long, value_parser = hil_harness::bus::parse_run_id)]
    pub run: String,
    #[arg(long, value_enum, default_value = "lockstep")]
    pub clock: Clock,
    /// block, yield, spin or spin-then-block:<µs>.
    #[arg(long, default_value = "block", value_parser = parse_wait)]
    pub wait: WaitStrategy,
    /// Pin this process to a CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
    #[arg(long, value_parser = ["pinv", "qp", "pinv-qp"])]
    pub allocation: Option<String>,
    #[arg(long)]
    pub seed: Option<u64>,
    /// Run folder: the plant writes its timing statistics there.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long)]
    pub rate_hz: Option<u32>,
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Real time: busy-wait this long before each deadline instead of sleeping through it.
    #[arg(long, default_value_t = 50)]
    pub spin_us: u64,
    /// Run under SCHED_FIFO at this priority (1–99).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=99))]
    pub rt_priority: Option<u8>,
}

/// Puts the calling thread (and the threads it starts later) under SCHED_FIFO at `prio`.
pub fn set_realtime_priority(prio: u8) -> anyhow::Result<()> {
    use thread_priority::{
        Error, RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy, set_thread_priority_and_policy,
        thread_native_id,
    };
    let priority = ThreadPriority::try_from(prio).map_err(|e| anyhow::anyhow!("--rt-priority {prio}: {e}"))?;
    let policy = ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo);
    set_thread_priority_and_policy(thread_native_id(), priority, policy).map_err(|e| match e {
        Error::OS(code) if code == rustix::io::Errno::PERM.raw_os_error() => anyhow::anyhow!(
            "--rt-priority {prio}: not permitted to use SCHED_FIFO; run as root, give the binary CAP_SYS_NICE \
             (setcap cap_sys_nice+ep), or raise the rtprio limit (ulimit -r {prio})"
        ),
        e => anyhow::anyhow!("--rt-priority {prio}: cannot set SCHED_FIFO: {e}"),
    })
}

/// Tries SCHED_FIFO at `prio` on a throwaway thread, so `bench run` can refuse before it
/// starts any role.
pub fn check_realtime_priority(prio: u8) -> anyhow::Result<()> {
    std::thread::spawn(move || set_realtime_priority(prio))
        .join()
        .map_err(|_| anyhow::anyhow!("--rt-priority {prio}: the check thread panicked"))?
}

pub fn parse_wait(s: &str) -> Result<WaitStrategy, String> {
    s.parse()
}

/// How long a lockstep role waits for its input before it calls the peer dead.
pub(crate) const PEER_TIMEOUT: Duration = Duration::from_secs(10);
/// Every role publishes to these many subscribers before it reports ready.
const PLANT_SUBSCRIBERS: usize = 3; // observer, fault injector, recorder
const ESTIMATE_SUBSCRIBERS: usize = 2; // monitor, recorder
const VERDICT_SUBSCRIBERS: usize = 2; // plant, recorder
const FAULT_SUBSCRIBERS: usize = 2; // plant, recorder (+ esc-sim)
const READY_TIMEOUT: Duration = Duration::from_secs(20);

/// Timing of a real-time plant, written to `plant-timing.json`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct PlantTiming {
    pub clock: Option<Clock>,
    pub rate_hz: u32,
    pub cycles: u64,
    /// Cycles that started without the verdict of the cycle before.
    pub late_verdicts: u64,
    /// Cycles that ended after the next deadline.
    pub deadline_misses: u64,
    /// Wake-up minus deadline, µs.
    pub jitter_us_p50: f64,
    pub jitter_us_p99: f64,
    pub jitter_us_max: f64,
    /// Faults applied, as (cycle, description).
    pub faults_applied: Vec<(u64, String)>,
}

/// What every role sets up the same way: its CPU and priority, the scenario with the
/// orchestrator's overrides, and its node on the run's bus.
#[derive(Debug)]
pub struct RoleContext {
    pub role: Role,
    pub scenario: Scenario,
    pub node: RoleNode,
}

impl RoleContext {
    pub fn new(args: &RoleArgs, role: Role) -> anyhow::Result<Self> {
        Self::with(role, &args.scenario, &args.run, args.cpu, args.rt_priority, |s| {
            s.apply_overrides(args.allocation.as_deref(), args.seed);
            if let Some(r) = args.rate_hz {
                s.rate_hz = r;
            }
            if let Some(d) = args.duration_s {
                s.duration_s = d;
            }
        })
    }

    /// For roles with arguments of their own (can-bridge, esc-sim).
    pub fn with(
        role: Role,
        scenario: &std::path::Path,
        run_id: &str,
        cpu: Option<usize>,
        rt_priority: Option<u8>,
        overrides: impl FnOnce(&mut Scenario),
    ) -> anyhow::Result<Self> {
        bus::die_with_parent(role)?;
        if let Some(cpu) = cpu {
            bus::pin_to_cpu(cpu).with_context(|| format!("{role}: pinning to CPU {cpu}"))?;
        }
        if let Some(prio) = rt_priority {
            set_realtime_priority(prio).with_context(|| format!("{role}"))?;
        }
        let mut scenario = Scenario::load(scenario)?;
        overrides(&mut scenario);
        let bus = BusConfig::for_run(run_id)?;
        let node = RoleNode::create(&bus, role)?;
        Ok(Self { role, scenario, node })
    }

    /// Runs the role's work and turns its ending into the process exit: a stop request
    /// (a stop signal) is not a failure; any other error is, named with the role.
    pub fn finish(&self, r: anyhow::Result<()>) -> anyhow::Result<ExitCode> {
        let role = self.role;
        match r {
            Ok(()) => Ok(ExitCode::SUCCESS),
            Err(e)
                if e.chain().any(|c| {
                    c.downcast_ref::<RecvError>().is_some_and(RecvError::is_stop)
                        || c.downcast_ref::<BusError>().is_some_and(BusError::is_stop)
                        // A blocked delivery given up on a stop signal (by iceoryx2 as
                        // SendError::InternalError, or by our backpressure handler): a stop.
                        || (c.downcast_ref::<hil_harness::bus::PublishError>().is_some() && bus::stop_requested())
                }) =>
            {
                tracing::info!(%role, "stopped");
                Ok(ExitCode::SUCCESS)
            }
            Err(e) => Err(e.context(format!("role {role}"))),
        }
    }
}

/// Block for the next sample, in slices, until it comes or a stop is requested.
fn next<T: Topic>(sub: &bus::TopicSubscriber<T>, wait: WaitStrategy, patience: Duration) -> Result<T, RecvError> {
    sub.recv(wait, patience)
}

/// Wait for the next sample however long it takes (the orchestrator stops us if a peer
/// dies), waking every second to notice a stop request.
fn next_forever<T: Topic>(sub: &bus::TopicSubscriber<T>, wait: WaitStrategy) -> Result<T, RecvError> {
    loop {
        match sub.recv(wait, Duration::from_secs(1)) {
            Err(RecvError::Timeout { .. }) => continue,
            r => return r,
        }
    }
}
