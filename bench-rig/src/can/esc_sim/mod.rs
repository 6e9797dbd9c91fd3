//! `bench esc-sim`: N virtual DroneCAN ESCs on a CAN interface. Each is its own node: NodeStatus
//! at 1 Hz, RawCommand drives a first-order motor model, ESC Status reports its RPM, current
//! (I = I0 + k·(rpm/max)³), the voltage of the pack all ESCs share (V = V0 − R·ΣI) and a
//! first-order ESC temperature. Faults: stop responding, a capped maximum RPM (degraded
//! motor), noisy RPM, thermal runaway, stall, wrong and stuck telemetry; set at start-up with
//! `--fault` and live through the run's fault commands (rotor and esc_* faults), so the
//! fault injector fails a motor on the far side of the real CAN path. In lockstep each answer
//! ends with `bench.EscSimAnswered`, so the bridge tells a silent ESC from a slow one by what
//! is on the bus, not by a clock.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use hil_harness::Scenario;
use hil_harness::bus::{self, BusConfig, RoleNode, SubscriberOptions};
use hil_harness::config::can::{CanConfig, EscSimParams, Protocol};
use hil_harness::config::scenario::FaultKind;
use hil_harness::wire::{EscCommand, FaultCommand, HEADER_FINAL, HEADER_PREROLL, Role, control_kind};

use crate::can::io::{BusFrame, CanBus};
use crate::roles::Clock;
use dronecan::{self, EscSimAnswered, Message, NodeStatus, Receiver, Transmitter};

mod cyphal;
mod motor;

use cyphal::CyphalEscs;

/// The node esc-sim's ends of answers come from: none of its ESCs (a silent ESC sends nothing),
/// and outside the range a DNA allocator gives (1..=125).
pub const ANSWER_NODE: u8 = 126;
/// Priority of the end of an answer: just after the Status it follows.
const PRIO_ANSWERED: u8 = 17;
pub use motor::{EscFault, Motor, RUNAWAY_HEAT_W, WrongTelemetry, pack_voltage, parse_fault, rotor_fault};

#[derive(Debug, Clone, Args)]
pub struct EscSimArgs {
    /// CAN interface, or the DroneCAN SITL bus `mcast:N[:IFACE]` (IFACE: lo when not given, never
    /// the default route's interface). Default: the scenario's `[can] iface`, else vcan0.
    #[arg(long)]
    pub iface: Option<String>,
    /// Number of ESCs, indices 0..N (default: one per rotor of the scenario, else 4).
    #[arg(long)]
    pub escs: Option<usize>,
    /// Node ID of ESC 0; ESC i is node BASE + i (a scenario's `[[can.motor]] node_id` wins).
    #[arg(long, default_value_t = 20)]
    pub node_id_base: u8,
    /// Status rate per ESC in real time, Hz.
    #[arg(long)]
    pub status_hz: Option<f64>,
    /// Motor lag, s.
    #[arg(long)]
    pub time_constant_s: Option<f64>,
    /// RPM at full command.
    #[arg(long)]
    pub max_rpm: Option<f64>,
    /// 1σ RPM noise of every ESC.
    #[arg(long)]
    pub rpm_noise: Option<f64>,
    #[arg(long)]
    pub seed: Option<u64>,
    /// Open-circuit pack voltage, V (default `[can.esc_sim] pack_voltage_v`, 16).
    #[arg(long)]
    pub pack_voltage_v: Option<f64>,
    /// Pack internal resistance, Ω (sag V = pack − R·ΣI).
    #[arg(long)]
    pub pack_resistance_ohm: Option<f64>,
    /// Current above idle at max RPM, A.
    #[arg(long)]
    pub full_current_a: Option<f64>,
    /// Ambient and start temperature, K.
    #[arg(long)]
    pub ambient_k: Option<f64>,
    /// Start-up faults, ESC=FAULT: silent, healthy, max-rpm:RPM, noise:SIGMA,
    /// thermal-runaway[:W], stall, stuck, wrong:rpm_scale=S,rpm_bias=B,current_scale=S,current_bias=A.
    /// Repeatable.
    #[arg(long = "fault", value_parser = parse_fault)]
    pub faults: Vec<(u8, EscFault)>,
    /// Scenario whose `[can]` table configures the ESCs.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Join this bench run: live rotor faults and its cycle clock (from EscCommand headers
    /// only; the commands themselves come over CAN).
    #[arg(long, value_parser = hil_harness::bus::parse_run_id)]
    pub run: Option<String>,
    /// lockstep: each RawCommand steps the motors by one plant cycle and gets one Status per
    /// ESC (deterministic). realtime (default): wall-clock motors, Status at --status-hz.
    #[arg(long, value_enum)]
    pub clock: Option<Clock>,
    /// Plant rate, Hz (lockstep step length); default the scenario's.
    #[arg(long)]
    pub rate_hz: Option<u32>,
    #[arg(long)]
    pub cpu: Option<usize>,
}

struct RunLink {
    faults: bus::TopicSubscriber<FaultCommand>,
    commands: bus::TopicSubscriber<EscCommand>,
    control: bus::ControlChannel,
    _node: RoleNode,
}

pub fn esc_sim(args: &EscSimArgs) -> anyhow::Result<ExitCode> {
    let mut escs = set_up(args)?;
    escs.run()?;
    let s = escs.rx.stats();
    tracing::info!(transfers = s.transfers, errors = s.errors(), "esc-sim done");
    Ok(ExitCode::SUCCESS)
}

/// The motor model and clock all ESCs share, from the flags, else the scenario.
#[derive(Debug, Clone, Copy)]
struct Params {
    max_rpm: f64,
    /// `[can.esc_sim]` with the flags applied.
    model: EscSimParams,
    status_hz: f64,
    clock: Clock,
    /// Lockstep step length, s.
    dt_s: f64,
}

/// Everything from the flags and the scenario: the motors, the CAN interface and, with
/// `--run`, the iceoryx2 node joined to the run.
fn set_up(args: &EscSimArgs) -> anyhow::Result<Escs> {
    if let Some(cpu) = args.cpu {
        bus::pin_to_cpu(cpu).with_context(|| format!("esc-sim: pinning to CPU {cpu}"))?;
    }
    let scenario = match &args.scenario {
        Some(p) => Some(Scenario::load(p)?),
        None => None,
    };
    let can = scenario.as_ref().and_then(|s| s.can.clone());
    let mut sim = can.as_ref().and_then(|c| c.esc_sim).unwrap_or_default();
    let iface = args.iface.clone().or_else(|| can.as_ref().map(|c| c.iface.clone())).unwrap_or_else(|| "vcan0".into());
    let max_rpm = args.max_rpm.or(can.as_ref().map(|c| c.max_rpm)).unwrap_or(10_000.0);
    sim.time_constant_s = args.time_constant_s.unwrap_or(sim.time_constant_s);
    sim.status_rate_hz = args.status_hz.unwrap_or(sim.status_rate_hz);
    sim.rpm_noise = args.rpm_noise.unwrap_or(sim.rpm_noise);
    sim.seed = args.seed.unwrap_or(sim.seed);
    sim.pack_voltage_v = args.pack_voltage_v.unwrap_or(sim.pack_voltage_v);
    sim.pack_resistance_ohm = args.pack_resistance_ohm.unwrap_or(sim.pack_resistance_ohm);
    sim.full_current_a = args.full_current_a.unwrap_or(sim.full_current_a);
    sim.ambient_k = args.ambient_k.unwrap_or(sim.ambient_k);
    let status_hz = sim.status_rate_hz;
    let clock = args.clock.unwrap_or(Clock::Realtime);
    let rate_hz = args.rate_hz.or(scenario.as_ref().map(|s| s.rate_hz)).unwrap_or(1000);
    let dt_s = 1.0 / f64::from(rate_hz);
    if !(max_rpm.is_finite() && max_rpm > 0.0) {
        bail!("esc-sim: --max-rpm must be > 0, got {max_rpm}");
    }
    sim.validate().map_err(|(f, m)| anyhow::anyhow!("esc-sim: {f} (flag or [can.esc_sim]): {m}"))?;
    let motors = build_motors(args, can.as_ref(), max_rpm, &sim)?;
    let bus_can = CanBus::open(&iface, false).with_context(|| "esc-sim".to_string())?;

    let link = match &args.run {
        Some(run) => {
            hil_harness::bus::die_with_parent(Role::EscSim)?;
            let b = BusConfig::for_run(run)?;
            let node = RoleNode::create(&b, Role::EscSim)?;
            let faults = node.subscriber::<FaultCommand>(SubscriberOptions { buffer: 1024 })?;
            let commands = node.subscriber::<EscCommand>(SubscriberOptions { buffer: 1024 })?;
            let control = node.control()?;
            control.announce_ready()?;
            Some(RunLink { faults, commands, control, _node: node })
        }
        None => {
            // Stand-alone (a bench test): SIGTERM/SIGINT end the loop, exit 0.
            bus::stop_on_signals().context("esc-sim: signal handlers")?;
            None
        }
    };
    tracing::info!(iface, escs = motors.len(), ?clock, "esc-sim up");
    let cyphal = match can.as_ref().filter(|c| c.protocol == Protocol::Cyphal) {
        Some(c) => Some(CyphalEscs::new(c, &motors, if clock == Clock::Lockstep { 1.0 / dt_s } else { status_hz })?),
        None => None,
    };
    let mut escs = Escs::new(scenario, bus_can, link, motors, Params { max_rpm, model: sim, status_hz, clock, dt_s });
    escs.cyphal = cyphal;
    Ok(escs)
}

/// One motor per rotor of the scenario's `[can]` table, else `--escs` of them (default 4)
/// from `--node-id-base` on; then the start-up `--fault`s.
fn build_motors(
    args: &EscSimArgs,
    can: Option<&CanConfig>,
    max_rpm: f64,
    sim: &EscSimParams,
) -> anyhow::Result<Vec<Motor>> {
    let mut motors: Vec<Motor> = match (can, args.escs) {
        (Some(c), None) => c.motors.iter().map(|m| Motor::new(m.esc_index, m.node_id, max_rpm, sim)).collect(),
        (_, n) => {
            let n = n.unwrap_or(4);
            if n == 0 || n > 20 {
                bail!("esc-sim: --escs {n} outside 1..=20");
            }
            (0..n as u8).map(|i| Motor::new(i, args.node_id_base.saturating_add(i), max_rpm, sim)).collect()
        }
    };
    if let Some(m) = motors.iter().find(|m| !(1..=127).contains(&m.node_id)) {
        bail!("esc-sim: ESC {} would be node {}, outside 1..=127 (lower --node-id-base)", m.esc_index, m.node_id);
    }
    for (i, f) in &args.faults {
        let m = motors.iter_mut().find(|m| m.esc_index == *i).with_context(|| format!("--fault {i}=…: no ESC {i}"))?;
        m.apply(*f);
    }
    Ok(motors)
}

/// The virtual ESCs on the bus, and the state of their loop.
struct Escs {
    scenario: Option<Scenario>,
    bus: CanBus,
    link: Option<RunLink>,
    motors: Vec<Motor>,
    p: Params,
    tx: Transmitter,
    rx: Receiver,
    /// Node IDs of our ESCs: their own frames are not commands.
    own: Vec<u8>,
    start: u64,
    next_heartbeat: u64,
    status_period: u64,
    next_status: u64,
    last_step: u64,
    last_command: u64,
    /// Faults from the run, with the cycle they apply at.
    pending: Vec<(u64, FaultKind)>,
    cycle: u64,
    stop_asked: bool,
    /// `[can] protocol = "cyphal"`: UDRAL drives instead of DroneCAN ESCs.
    cyphal: Option<CyphalEscs>,
}

impl Escs {
    fn new(scenario: Option<Scenario>, bus: CanBus, link: Option<RunLink>, motors: Vec<Motor>, p: Params) -> Self {
        let own: Vec<u8> = motors.iter().map(|m| m.node_id).collect();
        let start = bus::monotonic_ns();
        Escs {
            scenario,
            bus,
            link,
            motors,
            p,
            tx: Transmitter::new(),
            rx: Receiver::new(dronecan::DEFAULT_TRANSFER_TIMEOUT_NS),
            own,
            start,
            next_heartbeat: start,
            status_period: (1e9 / p.status_hz) as u64,
            next_status: start,
            last_step: start,
            last_command: start,
            pending: Vec::new(),
            cycle: 0,
            stop_asked: false,
            cyphal: None,
        }
    }

    /// Until a signal, or (with `--run`) the run's STOP once the bridge's zero hold is over.
    fn run(&mut self) -> anyhow::Result<()> {
        loop {
            let now = bus::monotonic_ns();
            if bus::stop_requested() {
                break;
            }
            if self.follow_run(now)? {
                break;
            }
            // The ESCs' own safety: no command for 0.5 s means stop.
            if now.saturating_sub(self.last_command) > 500_000_000 {
                for m in &mut self.motors {
                    m.command = 0.0;
                }
            }
            let commanded = self.receive(now)?;
            if self.p.clock == Clock::Realtime {
                self.realtime_status(now)?;
            }
            if now >= self.next_heartbeat {
                self.heartbeat(now)?;
                self.next_heartbeat += 1_000_000_000;
            }
            if commanded {
                continue;
            }
            let mut deadline = self.next_heartbeat;
            if self.p.clock == Clock::Realtime {
                deadline = deadline.min(self.next_status);
            }
            let wait = Duration::from_nanos(deadline.saturating_sub(bus::monotonic_ns()).min(20_000_000));
            self.bus.wait_readable(wait)?;
        }
        Ok(())
    }

    /// With `--run`: takes the run's faults, cycle clock and control. `true` when it is time
    /// to leave: STOP came and no RawCommand for 0.3 s.
    fn follow_run(&mut self, now: u64) -> anyhow::Result<bool> {
        let Some(l) = &self.link else { return Ok(false) };
        while let Some(f) = l.faults.try_recv()? {
            if f.header.flags & HEADER_FINAL == 0
                && let Some(s) = &self.scenario
                && let Ok(kind) = f.to_kind(s.airframe.n_rotors())
            {
                self.pending.push((f.header.cycle, kind));
            }
        }
        follow_cycle(l, &mut self.cycle)?;
        let _ = l.faults.drain_wakeups();
        let _ = l.commands.drain_wakeups();
        while let Some(c) = l.control.poll()? {
            self.stop_asked |= c.kind == control_kind::STOP;
        }
        // Keep answering the bridge's zero hold after the run's end, then leave.
        Ok(self.stop_asked && now.saturating_sub(self.last_command) > 300_000_000)
    }

    /// Drains the socket; a RawCommand sets the motors' commands, and in lockstep steps them
    /// one cycle and answers with a Status per ESC. `true` when a RawCommand came.
    fn receive(&mut self, now: u64) -> anyhow::Result<bool> {
        if self.cyphal.is_some() {
            return self.receive_cyphal(now);
        }
        let mut commanded = false;
        while let Some(r) = self.bus.recv()? {
            let BusFrame::Extended(f) = r.frame else { continue };
            if let Ok(Some(t)) = self.rx.push(&f, r.wall_ns)
                && !self.own.contains(&t.id.source_node)
                && matches!(t.message, Message::RawCommand(_) | Message::RpmCommand(_))
            {
                for m in &mut self.motors {
                    let i = usize::from(m.esc_index);
                    // The model is command ∝ RPM: a speed command is its fraction of max_rpm.
                    match &t.message {
                        Message::RawCommand(c) => {
                            if let Some(&c) = c.cmd().get(i) {
                                m.command = f64::from(c.max(0)) / 8191.0;
                            }
                        }
                        Message::RpmCommand(c) => {
                            if let Some(&r) = c.rpm().get(i) {
                                m.command = f64::from(r.max(0)) / m.max_rpm;
                            }
                        }
                        _ => {}
                    }
                }
                commanded = true;
                self.last_command = now;
                if self.p.clock == Clock::Lockstep {
                    let answered = self.lockstep_step()?;
                    let end = Message::EscSimAnswered(EscSimAnswered { command_transfer_id: t.transfer_id, answered });
                    send(&self.bus, &mut self.tx, &end, PRIO_ANSWERED, ANSWER_NODE, true)?;
                }
            }
        }
        Ok(commanded)
    }

    /// Cyphal: readiness, and each setpoint array as a RawCommand is taken above.
    fn receive_cyphal(&mut self, now: u64) -> anyhow::Result<bool> {
        let mut commanded = false;
        while let Some(r) = self.bus.recv()? {
            let BusFrame::Extended(f) = r.frame else { continue };
            let Some(c) = self.cyphal.as_mut() else { break };
            let Some(sp) = c.hear(&f, r.wall_ns, now, &self.own) else { continue };
            for m in &mut self.motors {
                m.command = c.command(&sp, m, now);
            }
            commanded = true;
            self.last_command = now;
            if self.p.clock == Clock::Lockstep {
                let answered = self.lockstep_step()?;
                if let Some(c) = self.cyphal.as_mut() {
                    c.answered(sp.transfer_id, answered);
                }
                self.flush_cyphal(true);
            }
        }
        Ok(commanded)
    }

    /// Lockstep, on a command: the faults due this cycle, then one step reported. The plant
    /// published this cycle's EscCommand before the bridge sent the command, but maybe after
    /// the drain at the top of the loop: take it now, or a fault due this cycle would land one
    /// cycle late in some runs.
    fn lockstep_step(&mut self) -> anyhow::Result<u32> {
        if let Some(l) = &self.link {
            follow_cycle(l, &mut self.cycle)?;
        }
        apply_due(&mut self.pending, self.cycle, &mut self.motors, self.scenario.as_ref(), self.p.max_rpm);
        self.step_and_report(self.p.dt_s)
    }

    /// What the Cyphal side queued, on the bus (`wait`: lockstep answers need every frame).
    fn flush_cyphal(&mut self, wait: bool) {
        let Some(c) = self.cyphal.as_mut() else { return };
        for f in c.frames() {
            let sent = if wait {
                self.bus.send_waiting(&f, crate::can::bridge::LOCKSTEP_SEND_WAIT)
            } else {
                self.bus.send(&f)
            };
            if let Err(e) = sent {
                tracing::warn!(error = %e, "esc-sim: frame dropped");
            }
        }
    }

    /// Real time: faults as they fall due, and the motors stepped and reported at the Status rate.
    fn realtime_status(&mut self, now: u64) -> anyhow::Result<()> {
        apply_due(&mut self.pending, self.cycle, &mut self.motors, self.scenario.as_ref(), self.p.max_rpm);
        if now >= self.next_status {
            let dt = (now - self.last_step) as f64 * 1e-9;
            self.last_step = now;
            self.step_and_report(dt)?;
            self.next_status = self.next_status.saturating_add(self.status_period).max(now);
        }
        Ok(())
    }

    /// Steps every motor by `dt_s`; each ESC that is not silent sends its Status, at the
    /// voltage of the pack they all draw from. A bit per ESC index that sent one.
    fn step_and_report(&mut self, dt_s: f64) -> anyhow::Result<u32> {
        for m in &mut self.motors {
            m.step(dt_s, &self.p.model);
        }
        let v = pack_voltage(&self.p.model, self.motors.iter().map(|m| m.current_a));
        let lockstep = self.p.clock == Clock::Lockstep;
        let mut answered = 0u32;
        let now = bus::monotonic_ns();
        for (i, m) in self.motors.iter_mut().enumerate() {
            if !m.silent {
                let s = m.status(v);
                match self.cyphal.as_mut() {
                    Some(c) => c.report(i, &s, now),
                    None => send(&self.bus, &mut self.tx, &Message::EscStatus(s), 16, m.node_id, lockstep)?,
                }
                // ESC indices 0..20, as RawCommand has them (the message's 20 bits).
                answered |= 1u32.checked_shl(u32::from(m.esc_index)).unwrap_or(0) & 0xF_FFFF;
            }
        }
        if let Some(c) = self.cyphal.as_mut() {
            c.reported();
        }
        self.flush_cyphal(lockstep);
        Ok(answered)
    }

    /// Each ESC that is not silent sends its NodeStatus.
    fn heartbeat(&mut self, now: u64) -> anyhow::Result<()> {
        let uptime = ((now - self.start) / 1_000_000_000) as u32;
        if let Some(c) = self.cyphal.as_mut() {
            for (i, _) in self.motors.iter().enumerate().filter(|(_, m)| !m.silent) {
                c.heartbeat(i, uptime);
            }
            self.flush_cyphal(false);
            return Ok(());
        }
        for m in self.motors.iter().filter(|m| !m.silent) {
            let ns = Message::NodeStatus(NodeStatus {
                uptime_sec: uptime,
                health: NodeStatus::HEALTH_OK,
                mode: NodeStatus::MODE_OPERATIONAL,
                sub_mode: 0,
                vendor_specific_status_code: 0,
            });
            send(&self.bus, &mut self.tx, &ns, 24, m.node_id, false)?;
        }
        Ok(())
    }
}

/// Encodes `m` from `node` and puts its frames on the bus; a frame the bus refuses is logged
/// and dropped (`wait`: after waiting out a full queue, as lockstep answers need every frame).
fn send(bus_can: &CanBus, tx: &mut Transmitter, m: &Message, prio: u8, node: u8, wait: bool) -> anyhow::Result<()> {
    let t = tx.encode(m, prio, node)?;
    for f in t.frames() {
        let sent =
            if wait { bus_can.send_waiting(&f, crate::can::bridge::LOCKSTEP_SEND_WAIT) } else { bus_can.send(&f) };
        if let Err(e) = sent {
            tracing::warn!(error = %e, "esc-sim: frame dropped");
        }
    }
    Ok(())
}

/// The run's cycle clock: the latest cycle of the plant's EscCommands (spin-up excluded).
fn follow_cycle(l: &RunLink, cycle: &mut u64) -> anyhow::Result<()> {
    while let Some(c) = l.commands.try_recv()? {
        if c.header.flags & HEADER_PREROLL == 0 {
            *cycle = (*cycle).max(c.header.cycle);
        }
    }
    Ok(())
}

fn apply_due(
    pending: &mut Vec<(u64, FaultKind)>,
    cycle: u64,
    motors: &mut [Motor],
    scenario: Option<&Scenario>,
    max_rpm: f64,
) {
    let Some(can) = scenario.and_then(|s| s.can.as_ref()) else { return };
    pending.retain(|(c, kind)| {
        if *c > cycle {
            return true;
        }
        let (rotor, f) = match *kind {
            FaultKind::Rotor { rotor, efficiency } => match can.motors.get(rotor.wrapping_sub(1)) {
                Some(m) => (rotor, rotor_fault(efficiency, &m.rpm_to_thrust, max_rpm)),
                None => return false,
            },
            FaultKind::EscNoise { rotor, rpm_sigma } => (rotor, EscFault::Noise(rpm_sigma)),
            FaultKind::EscThermal { rotor, heat_w } => (rotor, EscFault::Thermal(heat_w)),
            FaultKind::EscStall { rotor, stalled } => (rotor, EscFault::Stall(stalled)),
            FaultKind::EscWrong { rotor, rpm_scale, rpm_bias, current_scale, current_bias } => {
                (rotor, EscFault::Wrong(WrongTelemetry { rpm_scale, rpm_bias, current_scale, current_bias }))
            }
            FaultKind::EscStuck { rotor, stuck } => (rotor, EscFault::Stuck(stuck)),
            _ => return false,
        };
        if let Some(m) = can.motors.get(rotor.wrapping_sub(1))
            && let Some(esc) = motors.iter_mut().find(|e| e.esc_index == m.esc_index)
        {
            tracing::info!(rotor, esc = m.esc_index, ?f, cycle, "esc-sim: fault");
            esc.apply(f);
        }
        false
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use hil_harness::config::can::Curve;

    #[test]
    fn faults_parse() {
        assert_eq!(parse_fault("2=silent"), Ok((2, EscFault::Silent)));
        assert_eq!(parse_fault("0=max-rpm:5000"), Ok((0, EscFault::MaxRpm(5000.0))));
        assert_eq!(parse_fault("3=noise:40"), Ok((3, EscFault::Noise(40.0))));
        assert!(parse_fault("2").is_err());
        assert!(parse_fault("25=silent").is_err());
        assert!(parse_fault("1=max-rpm:-3").is_err());
        assert!(parse_fault("1=explode").is_err());
    }

    fn params(tau: f64) -> EscSimParams {
        EscSimParams { time_constant_s: tau, ..Default::default() }
    }

    #[test]
    fn new_faults_parse() {
        assert_eq!(parse_fault("1=thermal-runaway"), Ok((1, EscFault::Thermal(RUNAWAY_HEAT_W))));
        assert_eq!(parse_fault("1=thermal-runaway:120"), Ok((1, EscFault::Thermal(120.0))));
        assert_eq!(parse_fault("0=stall"), Ok((0, EscFault::Stall(true))));
        assert_eq!(parse_fault("3=stuck"), Ok((3, EscFault::Stuck(true))));
        let w = WrongTelemetry { rpm_scale: 0.8, rpm_bias: -50.0, ..WrongTelemetry::TRUE };
        assert_eq!(parse_fault("2=wrong:rpm_scale=0.8,rpm_bias=-50"), Ok((2, EscFault::Wrong(w))));
        let e = parse_fault("2=wrong:rpm_scale=x").expect_err("number");
        assert!(e.contains("rpm_scale"), "{e}");
        assert!(parse_fault("2=wrong:speed=2").expect_err("key").contains("speed"));
        assert!(parse_fault("2=wrong:rpm_scale").is_err());
        assert!(parse_fault("2=thermal-runaway:-1").is_err());
    }

    #[test]
    fn motor_follows_its_command_with_lag_and_caps() {
        let p = params(0.02);
        let mut m = Motor::new(0, 20, 10_000.0, &p);
        m.command = 0.5;
        m.step(0.02, &p);
        assert!((m.rpm - 5000.0 * (1.0 - (-1.0f64).exp())).abs() < 1e-6);
        for _ in 0..100 {
            m.step(0.01, &p);
        }
        assert!((m.rpm - 5000.0).abs() < 1.0);
        m.apply(EscFault::MaxRpm(3000.0));
        for _ in 0..100 {
            m.step(0.01, &p);
        }
        assert!((m.status(16.0).rpm - 3000).abs() <= 1);
        m.apply(EscFault::Silent);
        for _ in 0..100 {
            m.step(0.01, &p);
        }
        assert!(m.rpm < 1.0, "a dead ESC's motor stops");
        assert_eq!(m.current_a, 0.0, "and draws nothing");
    }

    #[test]
    fn current_is_cubic_in_rpm_and_the_pack_sags() {
        let p = params(0.02);
        let mut m = Motor::new(0, 20, 10_000.0, &p);
        m.command = 0.5;
        for _ in 0..200 {
            m.step(0.01, &p);
        }
        let want = p.idle_current_a + p.full_current_a * 0.125;
        assert!((m.current_a - want).abs() < 0.01, "{} vs {want}", m.current_a);
        // Four ESCs at 10 A from a 20 mΩ pack: 0.8 V of sag.
        let v = pack_voltage(&p, [10.0; 4].into_iter());
        assert!((v - (p.pack_voltage_v - 0.8)).abs() < 1e-9);
        assert_eq!(m.status(v).voltage, v as f32);
    }

    #[test]
    fn temperature_settles_at_ambient_plus_loss_times_r_th() {
        let p = params(0.02);
        let mut m = Motor::new(0, 20, 10_000.0, &p);
        m.command = 1.0;
        let i = p.idle_current_a + p.full_current_a;
        // Ten thermal time constants (R·C = 40 s), in steps of 10 ms.
        for _ in 0..40_000 {
            m.step(0.01, &p);
        }
        let want = p.ambient_k + p.loss_resistance_ohm * i * i * p.thermal_resistance_k_per_w;
        assert!((m.temperature_k - want).abs() < 0.1, "{} vs {want}", m.temperature_k);
        // The exact step does not blow up at a step much longer than R·C.
        let mut big = Motor::new(0, 20, 10_000.0, &p);
        big.command = 1.0;
        big.step(1000.0, &p);
        big.step(1000.0, &p);
        assert!((big.temperature_k - want).abs() < 0.1);
    }

    #[test]
    fn thermal_runaway_climbs_several_kelvin_per_second() {
        let p = params(0.02);
        let mut m = Motor::new(0, 20, 10_000.0, &p);
        m.apply(EscFault::Thermal(RUNAWAY_HEAT_W));
        for _ in 0..100 {
            m.step(0.01, &p);
        }
        let rise = m.temperature_k - p.ambient_k;
        assert!((2.5..3.1).contains(&rise), "{rise} K in 1 s");
        m.apply(EscFault::Thermal(0.0));
        let hot = m.temperature_k;
        m.step(1.0, &p);
        assert!(m.temperature_k < hot, "it cools once the heat is gone");
    }

    #[test]
    fn a_stalled_motor_stops_and_draws_stall_current() {
        let p = params(0.02);
        let mut m = Motor::new(0, 20, 10_000.0, &p);
        m.command = 0.5;
        for _ in 0..100 {
            m.step(0.01, &p);
        }
        let spinning = m.current_a;
        m.apply(EscFault::Stall(true));
        for _ in 0..50 {
            m.step(0.01, &p);
        }
        assert!(m.status(16.0).rpm == 0, "rpm {}", m.rpm);
        assert!((m.current_a - (p.idle_current_a + 0.5 * p.stall_current_a)).abs() < 1e-9);
        assert!(m.current_a > 3.0 * spinning);
        m.apply(EscFault::Stall(false));
        for _ in 0..100 {
            m.step(0.01, &p);
        }
        assert!((m.rpm - 5000.0).abs() < 1.0);
    }

    #[test]
    fn wrong_telemetry_scales_and_stuck_freezes() {
        let p = params(0.02);
        let mut m = Motor::new(0, 20, 10_000.0, &p);
        m.command = 0.5;
        for _ in 0..200 {
            m.step(0.01, &p);
        }
        let truth = m.status(16.0);
        m.apply(EscFault::Wrong(WrongTelemetry {
            rpm_scale: 0.8,
            rpm_bias: 100.0,
            current_scale: 2.0,
            current_bias: 1.0,
        }));
        let w = m.status(16.0);
        assert_eq!(w.rpm, (f64::from(truth.rpm) * 0.8 + 100.0).round() as i32);
        assert!((w.current - (truth.current * 2.0 + 1.0)).abs() < 1e-4);
        m.apply(EscFault::Wrong(WrongTelemetry::TRUE));
        m.apply(EscFault::Stuck(true));
        let frozen = m.status(16.0);
        m.command = 1.0;
        for _ in 0..100 {
            m.step(0.01, &p);
        }
        assert_eq!(m.status(15.0), frozen, "frozen at the last Status");
        assert!(m.rpm > 9000.0, "while the motor goes on");
        m.apply(EscFault::Stuck(false));
        assert!(m.status(15.0).rpm > 9000);
    }

    #[test]
    fn rotor_faults_map_to_esc_faults() {
        let c = Curve::sampled(10_000.0, 21, |r| 6.0 * (r / 10_000.0).powi(2));
        assert_eq!(rotor_fault(0.0, &c, 10_000.0), EscFault::Silent);
        assert_eq!(rotor_fault(1.0, &c, 10_000.0), EscFault::Healthy);
        let EscFault::MaxRpm(r) = rotor_fault(0.25, &c, 10_000.0) else { panic!("cap") };
        assert!((r - 5000.0).abs() < 1.0, "a quarter of the thrust at half the RPM: {r}");
    }

    #[test]
    fn noise_is_seeded() {
        let p = EscSimParams { rpm_noise: 50.0, seed: 7, ..Default::default() };
        let mut a = Motor::new(1, 21, 10_000.0, &p);
        let mut b = Motor::new(1, 21, 10_000.0, &p);
        a.rpm = 5000.0;
        b.rpm = 5000.0;
        let sa: Vec<i32> = (0..5).map(|_| a.status(16.0).rpm).collect();
        let sb: Vec<i32> = (0..5).map(|_| b.status(16.0).rpm).collect();
        assert_eq!(sa, sb);
        assert!(sa.iter().any(|r| *r != 5000));
    }
}
