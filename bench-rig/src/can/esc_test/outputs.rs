//! What a test writes as it runs: `esc-test.csv` (a row per ESC Status, streamed), `run.mcap`
//! (the bench's recorder: `/esc/command` and `/esc/telemetry`), and the running tables for
//! `summary.json`: per-step steady state, settling times, the endurance trend. Memory grows
//! with the number of steps, never with the test's length.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;
use hil_harness::config::can::CanMotor;
use hil_harness::wire::{EscCommand, EscTelemetry, SampleHeader};
use hil_harness::{MAX_ROTORS, Scenario};
use serde::Serialize;

use crate::can::esc_test::driver::Sample;
use crate::can::esc_test::profile::Window;
use crate::can::loadcell::LoadCell;
use bench_record::record::{Recorder, RunInfo};

pub const CSV_FILE: &str = "esc-test.csv";
pub const CSV_HEADER: &str = "t_s,esc,command,rpm,voltage_v,current_a,power_w,temperature_c,thrust_n,thrust_source,torque_nm,mech_power_w,efficiency_g_per_w";
const G: f64 = 9.80665;
/// A load-cell reading older than this is not the thrust of the Status at hand.
const LOAD_CELL_FRESH_NS: u64 = 250_000_000;

/// Running sums of one ESC over one steady-state window.
#[derive(Debug, Clone, Copy, Default)]
struct Acc {
    n: u64,
    command: f64,
    rpm: f64,
    rpm2: f64,
    voltage: f64,
    current: f64,
    power: f64,
    temp_c: f64,
    thrust: f64,
    /// Samples whose thrust the load cell measured.
    measured: u64,
}

/// One line of the steady-state table.
#[derive(Debug, Clone, Serialize)]
pub struct StepRow {
    pub esc: u8,
    pub level: f64,
    pub samples: u64,
    pub command: f64,
    pub rpm: f64,
    pub rpm_std: f64,
    pub voltage_v: f64,
    pub current_a: f64,
    pub power_w: f64,
    pub temperature_c: f64,
    pub thrust_n: f64,
    pub thrust_source: &'static str,
    pub efficiency_g_per_w: Option<f64>,
}

/// Settling of one step of one ESC.
#[derive(Debug, Clone, Serialize)]
pub struct Settling {
    pub esc: u8,
    pub level: f64,
    pub initial_rpm: f64,
    pub final_rpm: f64,
    /// 10 % → 90 % of the RPM change, s; none when the RPM hardly changed or never got there.
    pub rise_10_90_s: Option<f64>,
    /// From the step until the RPM stays within ±5 % of its final value, s.
    pub settle_5pct_s: Option<f64>,
}

/// Least-squares slope of y over t, online.
#[derive(Debug, Clone, Copy, Default)]
struct Trend {
    n: f64,
    t: f64,
    y: f64,
    tt: f64,
    ty: f64,
    first: Option<f64>,
    last: f64,
}

impl Trend {
    fn add(&mut self, t: f64, y: f64) {
        self.n += 1.0;
        self.t += t;
        self.y += y;
        self.tt += t * t;
        self.ty += t * y;
        self.first.get_or_insert(y);
        self.last = y;
    }
    fn per_minute(&self) -> Option<f64> {
        let d = self.n * self.tt - self.t * self.t;
        (self.n >= 2.0 && d > 0.0).then(|| 60.0 * (self.n * self.ty - self.t * self.y) / d)
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct EnduranceTrend {
    pub esc: u8,
    pub temperature_c_first: Option<f64>,
    pub temperature_c_last: f64,
    pub temperature_c_per_min: Option<f64>,
    pub current_a_first: Option<f64>,
    pub current_a_last: f64,
    pub current_a_per_min: Option<f64>,
}

#[derive(Debug)]
pub struct Outputs {
    dir: PathBuf,
    csv: BufWriter<File>,
    rows: u64,
    rec: Option<Recorder>,
    motors: Vec<CanMotor>,
    /// Rotor index (the scenario's) of each tested ESC.
    rotors: Vec<usize>,
    windows: Vec<Window>,
    steps: Vec<Vec<Acc>>,
    settling_kind: bool,
    /// Settling: the current hold's (t, rpm) per ESC and which window it belongs to.
    hold: Vec<(usize, Vec<(f64, f64)>)>,
    settled: Vec<Settling>,
    temperature: Vec<Trend>,
    current: Vec<Trend>,
    tel: EscTelemetry,
    seq: u64,
    start_ns: u64,
    error: Option<anyhow::Error>,
    /// `--watch`: the next live line is due at this t, s.
    watch_at: Option<f64>,
    /// The test has ended (zero hold): rows still go to the CSV, no longer into the tables.
    frozen: bool,
    /// Under the first tested ESC's motor.
    load_cell: Option<LoadCell>,
}

impl Outputs {
    pub fn create(
        dir: &Path,
        scenario: &Scenario,
        motors: &[CanMotor],
        windows: Vec<Window>,
        settling_kind: bool,
        run_id: &str,
        load_cell: Option<LoadCell>,
    ) -> anyhow::Result<Self> {
        let p = dir.join(CSV_FILE);
        let mut csv = BufWriter::new(File::create(&p).with_context(|| format!("creating {}", p.display()))?);
        writeln!(csv, "{CSV_HEADER}")?;
        let can = scenario.can.as_ref().context("the scenario has no [can] table")?;
        let rotors: Vec<usize> = motors.iter().filter_map(|m| can.rotor_of_esc(m.esc_index)).collect();
        let info = RunInfo::now(run_id, "esc-test", scenario);
        let rec = Recorder::create(&dir.join("run.mcap"), scenario, &info)?;
        let n = motors.len();
        Ok(Outputs {
            dir: dir.to_path_buf(),
            csv,
            rows: 0,
            rec: Some(rec),
            motors: motors.to_vec(),
            rotors,
            steps: vec![vec![Acc::default(); n]; windows.len()],
            windows,
            settling_kind,
            hold: vec![(usize::MAX, Vec::new()); n],
            settled: Vec::new(),
            temperature: vec![Trend::default(); n],
            current: vec![Trend::default(); n],
            tel: EscTelemetry { n_rotors: scenario.airframe.n_rotors() as u32, ..Default::default() },
            seq: 0,
            start_ns: 0,
            error: None,
            watch_at: None,
            frozen: false,
            load_cell,
        })
    }

    pub fn start(&mut self, start_ns: u64) {
        self.start_ns = start_ns;
    }

    /// `--watch`: a live line on stderr every 0.5 s.
    pub fn watch(&mut self, on: bool) {
        self.watch_at = on.then_some(0.0);
    }

    /// The plan is over (completed, cut off, signalled): the tables take no more samples.
    pub fn freeze(&mut self) {
        self.frozen = true;
    }

    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// The first write error since the last check.
    pub fn check(&mut self) -> anyhow::Result<()> {
        self.error.take().map_or(Ok(()), Err)
    }

    /// Takes what the load cell has sent (never blocks).
    pub fn poll(&mut self) -> anyhow::Result<()> {
        if let Some(lc) = self.load_cell.as_mut() {
            lc.poll()?;
        }
        Ok(())
    }

    /// Thrust (and torque) of ESC `j` at `rpm`: the load cell's newest reading for the first
    /// tested ESC while it is fresh, else its `rpm_to_thrust` curve (derived).
    fn thrust(&self, j: usize, rpm: f64) -> (f64, &'static str, Option<f64>) {
        if j == 0
            && let Some(s) = self.load_cell.as_ref().and_then(LoadCell::latest)
            && hil_harness::bus::monotonic_ns().saturating_sub(s.host_ns) <= LOAD_CELL_FRESH_NS
        {
            return (s.thrust_n, "load-cell", s.torque_nm);
        }
        (self.motors[j].rpm_to_thrust.eval(rpm.abs()), "derived", None)
    }

    /// `load-cell` when the stand measured this ESC's thrust.
    pub fn thrust_source(&self) -> &'static str {
        if self.load_cell.is_some() { "load-cell" } else { "derived" }
    }

    /// Lines the load cell sent and those it could not parse.
    pub fn load_cell_lines(&self) -> Option<(u64, u64, Option<String>)> {
        self.load_cell.as_ref().map(|lc| {
            let p = lc.parser();
            (p.good_lines(), p.bad_lines(), p.first_error().map(str::to_string))
        })
    }

    pub fn sample(&mut self, s: &Sample) {
        if let Err(e) = self.sample_inner(s) {
            self.error.get_or_insert(e);
        }
    }

    fn sample_inner(&mut self, s: &Sample) -> anyhow::Result<()> {
        let power = s.voltage * s.current;
        let temp_c = s.temperature_k - 273.15;
        let (thrust, source, torque) = self.thrust(s.j, s.rpm);
        let eff = (power > 0.5).then(|| thrust / G * 1000.0 / power);
        let mech = torque.map(|q| q * s.rpm * std::f64::consts::TAU / 60.0);
        let opt = |v: Option<f64>, d: usize| v.map_or(String::new(), |v| format!("{v:.d$}"));
        writeln!(
            self.csv,
            "{:.4},{},{:.4},{},{:.3},{:.3},{:.2},{:.2},{:.4},{source},{},{},{}",
            s.t,
            s.esc,
            s.command,
            s.rpm,
            s.voltage,
            s.current,
            power,
            temp_c,
            thrust,
            opt(torque, 5),
            opt(mech, 2),
            opt(eff, 3)
        )?;
        self.rows += 1;
        if let Some(at) = self.watch_at
            && s.t >= at
        {
            // Each ESC's next Status prints once the line is due; the last one moves it on.
            if s.j + 1 == self.motors.len() {
                self.watch_at = Some(at + 0.5);
            }
            eprintln!(
                "t {:6.2} s  ESC {}  command {:5.3}  {:6.0} rpm  {:6.2} A  {:6.2} V  {:5.1} °C  {thrust:.3} N ({source})",
                s.t, s.esc, s.command, s.rpm, s.current, s.voltage, temp_c
            );
        }
        for (k, w) in self.windows.iter().enumerate() {
            if !self.frozen && s.t >= w.w0 && s.t < w.t1 {
                let a = &mut self.steps[k][s.j];
                a.n += 1;
                a.command += s.command;
                a.rpm += s.rpm;
                a.rpm2 += s.rpm * s.rpm;
                a.voltage += s.voltage;
                a.current += s.current;
                a.power += power;
                a.temp_c += temp_c;
                a.thrust += thrust;
                a.measured += u64::from(source == "load-cell");
            }
        }
        if self.settling_kind && !self.frozen {
            let k = self.windows.iter().position(|w| s.t >= w.t0 && s.t < w.t1);
            if self.hold[s.j].0 != k.unwrap_or(usize::MAX) {
                self.close_hold(s.j);
                if let Some(k) = k {
                    self.hold[s.j].0 = k;
                }
            }
            if k.is_some() {
                self.hold[s.j].1.push((s.t, s.rpm));
            }
        }
        // The trend of the held level only: not the spin-up, not the zero hold.
        if !self.frozen && self.windows.iter().any(|w| s.t >= w.w0 && s.t < w.t1) {
            self.temperature[s.j].add(s.t, temp_c);
            self.current[s.j].add(s.t, s.current);
        }
        if let Some(rec) = self.rec.as_mut() {
            let i = self.rotors[s.j];
            let t = &mut self.tel;
            t.header = SampleHeader {
                t_pub_ns: hil_harness::bus::monotonic_ns(),
                ..SampleHeader::new(self.seq, (s.t * 1e9) as u64)
            };
            t.set_status(i, s.rpm, s.voltage, s.current, s.temperature_k);
            t.command_seq = self.seq;
            t.fresh = 1 << i;
            t.online |= 1 << i;
            rec.esc_telemetry(t)?;
        }
        Ok(())
    }

    /// Settling of the hold ESC `j` has just left.
    fn close_hold(&mut self, j: usize) {
        let (k, pts) = std::mem::replace(&mut self.hold[j], (usize::MAX, Vec::new()));
        let Some(w) = self.windows.get(k) else { return };
        if pts.len() < 2 {
            return;
        }
        let tail: Vec<f64> = pts.iter().filter(|p| p.0 >= w.w0).map(|p| p.1).collect();
        if tail.is_empty() {
            return;
        }
        let fin = tail.iter().sum::<f64>() / tail.len() as f64;
        let init = pts[0].1;
        let delta = fin - init;
        let cross = |f: f64| pts.iter().find(|p| (p.1 - init) / delta >= f).map(|p| p.0);
        let rise = if delta.abs() >= 1.0 { cross(0.1).zip(cross(0.9)).map(|(a, b)| b - a) } else { None };
        // ±5 % of the final RPM; a step to zero has no such band, so 5 % of the change there.
        let band = if fin.abs() > 1.0 { 0.05 * fin.abs() } else { 0.05 * delta.abs() };
        let last_out = pts.iter().rposition(|p| (p.1 - fin).abs() > band);
        let settle = match last_out {
            None => Some(0.0),
            Some(i) => pts.get(i + 1).map(|p| p.0 - w.t0),
        };
        self.settled.push(Settling {
            esc: self.motors[j].esc_index,
            level: w.level,
            initial_rpm: init,
            final_rpm: fin,
            rise_10_90_s: rise,
            settle_5pct_s: settle,
        });
    }

    /// The command sent at `t` (the interlock's output per tested ESC).
    pub fn command(&mut self, t: f64, out: &[f64]) -> anyhow::Result<()> {
        let Some(rec) = self.rec.as_mut() else { return Ok(()) };
        let mut c = EscCommand {
            header: SampleHeader {
                t_pub_ns: hil_harness::bus::monotonic_ns(),
                ..SampleHeader::new(self.seq, (t * 1e9) as u64)
            },
            seq: self.seq,
            armed: u32::from(out.iter().any(|v| *v > 0.0)),
            n_rotors: self.tel.n_rotors,
            ..Default::default()
        };
        for (j, &v) in out.iter().enumerate() {
            let i = self.rotors[j];
            if i < MAX_ROTORS {
                c.throttle[i] = v;
                c.thrust_n[i] = self.motors[j].thrust_to_command.inverse(v);
            }
        }
        self.seq += 1;
        rec.esc_command(&c)
    }

    pub fn steps(&self) -> Vec<StepRow> {
        let mut out = Vec::new();
        for (k, w) in self.windows.iter().enumerate() {
            for (j, a) in self.steps[k].iter().enumerate() {
                if a.n == 0 {
                    continue;
                }
                let n = a.n as f64;
                let rpm = a.rpm / n;
                let power = a.power / n;
                let thrust = a.thrust / n;
                out.push(StepRow {
                    esc: self.motors[j].esc_index,
                    level: w.level,
                    samples: a.n,
                    command: a.command / n,
                    rpm,
                    rpm_std: (a.rpm2 / n - rpm * rpm).max(0.0).sqrt(),
                    voltage_v: a.voltage / n,
                    current_a: a.current / n,
                    power_w: power,
                    temperature_c: a.temp_c / n,
                    thrust_n: thrust,
                    thrust_source: if a.measured == a.n {
                        "load-cell"
                    } else if a.measured == 0 {
                        "derived"
                    } else {
                        "mixed"
                    },
                    efficiency_g_per_w: (power > 0.5).then(|| thrust / G * 1000.0 / power),
                });
            }
        }
        out
    }

    pub fn trends(&self) -> Vec<EnduranceTrend> {
        (0..self.motors.len())
            .map(|j| EnduranceTrend {
                esc: self.motors[j].esc_index,
                temperature_c_first: self.temperature[j].first,
                temperature_c_last: self.temperature[j].last,
                temperature_c_per_min: self.temperature[j].per_minute(),
                current_a_first: self.current[j].first,
                current_a_last: self.current[j].last,
                current_a_per_min: self.current[j].per_minute(),
            })
            .collect()
    }

    /// Flushes the CSV and closes the recording; the settling table is complete after this.
    pub fn finish(&mut self) -> anyhow::Result<Vec<Settling>> {
        for j in 0..self.motors.len() {
            self.close_hold(j);
        }
        self.csv.flush().with_context(|| format!("writing {}", self.dir.join(CSV_FILE).display()))?;
        if let Some(rec) = self.rec.take() {
            rec.finish()?;
        }
        self.check()?;
        Ok(std::mem::take(&mut self.settled))
    }
}
