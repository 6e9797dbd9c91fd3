//! A thrust-stand load cell on a serial line (a DIY HX711 stand or a thrust-stand adapter)
//! printing one sample a line, such as `t_ms,thrust_n,torque_nm`. The profile's `[load_cell]`
//! table ([`LoadCellConfig`]) names the port, the baud rate and which column is which.
//! [`LoadCell::poll`] never blocks: it takes what the port has and returns the newest sample.

use std::time::Duration;

use serde::{Deserialize, Deserializer};
use serialport::SerialPort;

fn d_baud() -> u32 {
    115_200
}
fn d_time() -> Option<usize> {
    Some(0)
}
fn d_thrust() -> usize {
    1
}
fn d_torque() -> Option<usize> {
    Some(2)
}
fn d_ms() -> f64 {
    0.001
}
fn d_one() -> f64 {
    1.0
}
fn d_comma() -> char {
    ','
}

/// `[load_cell]`: where the load cell is and how to read its lines. Columns count from 0; a
/// time or torque column can be `"none"`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoadCellConfig {
    /// Serial device, e.g. `/dev/ttyUSB0` (or a pty's slave).
    pub port: String,
    #[serde(default = "d_baud")]
    pub baud: u32,
    /// Column of the device's clock (`"none"`: only the host's receive time).
    #[serde(default = "d_time", deserialize_with = "column_or_none")]
    pub time_column: Option<usize>,
    /// Seconds per unit of the time column (0.001 for t_ms).
    #[serde(default = "d_ms")]
    pub time_unit_s: f64,
    #[serde(default = "d_thrust")]
    pub thrust_column: usize,
    /// Column of the torque (`"none"`: a thrust-only stand).
    #[serde(default = "d_torque", deserialize_with = "column_or_none")]
    pub torque_column: Option<usize>,
    /// thrust_n = raw · thrust_scale + thrust_offset (calibration of a raw HX711 count).
    #[serde(default = "d_one")]
    pub thrust_scale: f64,
    #[serde(default)]
    pub thrust_offset: f64,
    #[serde(default = "d_one")]
    pub torque_scale: f64,
    #[serde(default)]
    pub torque_offset: f64,
    /// Field separator.
    #[serde(default = "d_comma")]
    pub separator: char,
}

fn column_or_none<'de, D: Deserializer<'de>>(d: D) -> Result<Option<usize>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Col {
        Index(usize),
        Word(String),
    }
    match Col::deserialize(d)? {
        Col::Index(i) => Ok(Some(i)),
        Col::Word(w) if w == "none" => Ok(None),
        Col::Word(w) => Err(serde::de::Error::custom(format!("`{w}`: a column index (0, 1, …) or \"none\""))),
    }
}

impl LoadCellConfig {
    /// `t_ms,thrust_n,torque_nm` at 115200 baud on `port`.
    pub fn new(port: impl Into<String>) -> Self {
        LoadCellConfig {
            port: port.into(),
            baud: d_baud(),
            time_column: d_time(),
            time_unit_s: d_ms(),
            thrust_column: d_thrust(),
            torque_column: d_torque(),
            thrust_scale: 1.0,
            thrust_offset: 0.0,
            torque_scale: 1.0,
            torque_offset: 0.0,
            separator: ',',
        }
    }

    /// The first bad field and why (`load_cell.FIELD`).
    pub fn validate(&self) -> Result<(), (String, String)> {
        let e = |f: &str, m: String| Err((format!("load_cell.{f}"), m));
        if self.port.is_empty() {
            return e("port", "empty".into());
        }
        if self.baud == 0 {
            return e("baud", "must be > 0".into());
        }
        for (f, v) in [
            ("time_unit_s", self.time_unit_s),
            ("thrust_scale", self.thrust_scale),
            ("thrust_offset", self.thrust_offset),
            ("torque_scale", self.torque_scale),
            ("torque_offset", self.torque_offset),
        ] {
            if !v.is_finite() {
                return e(f, format!("must be finite, got {v}"));
            }
        }
        if self.time_unit_s <= 0.0 {
            return e("time_unit_s", format!("must be > 0, got {}", self.time_unit_s));
        }
        let cols = [Some(self.thrust_column), self.time_column, self.torque_column];
        let used: Vec<usize> = cols.iter().flatten().copied().collect();
        if (1..used.len()).any(|i| used[..i].contains(&used[i])) {
            return e("thrust_column", format!("time, thrust and torque columns must differ, got {cols:?}"));
        }
        if self.separator.is_ascii_digit() || matches!(self.separator, '.' | '-' | '+' | '\n' | '\r') {
            return e("separator", format!("{:?} cannot separate numbers", self.separator));
        }
        Ok(())
    }
}

/// One load-cell reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoadCellSample {
    /// The device's own clock, s, if it sends one.
    pub t_device_s: Option<f64>,
    /// CLOCK_MONOTONIC when its line was read, ns.
    pub host_ns: u64,
    pub thrust_n: f64,
    pub torque_nm: Option<f64>,
    /// 1-based line number on the port.
    pub line: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum LoadCellError {
    #[error("load cell {port} at {baud} baud: {source}")]
    Open { port: String, baud: u32, source: serialport::Error },
    #[error("load cell {port}: read: {source}")]
    Read { port: String, source: std::io::Error },
    #[error("{0}: {1}")]
    Config(String, String),
}

/// Longest line kept; a longer one is a bad line (a stream of garbage never grows the buffer).
const MAX_LINE: usize = 256;

/// Bytes in, samples out: splits lines, parses them with the column mapping and counts bad
/// lines. Separate from the port so the same code reads any byte stream.
#[derive(Debug, Clone)]
pub struct LineParser {
    cfg: LoadCellConfig,
    buf: Vec<u8>,
    /// Lines seen, good or bad.
    lines: u64,
    good: u64,
    bad: u64,
    first_error: Option<String>,
    latest: Option<LoadCellSample>,
}

impl LineParser {
    pub fn new(cfg: LoadCellConfig) -> Self {
        LineParser { cfg, buf: Vec::new(), lines: 0, good: 0, bad: 0, first_error: None, latest: None }
    }

    /// Takes `bytes` read at `host_ns`; the newest sample they completed, if any.
    pub fn push(&mut self, bytes: &[u8], host_ns: u64) -> Option<LoadCellSample> {
        let mut newest = None;
        for &b in bytes {
            if b == b'\n' {
                let line = std::mem::take(&mut self.buf);
                if let Some(s) = self.line(&line, host_ns) {
                    newest = Some(s);
                }
            } else if self.buf.len() <= MAX_LINE {
                self.buf.push(b);
            }
        }
        if newest.is_some() {
            self.latest = newest;
        }
        newest
    }

    fn line(&mut self, raw: &[u8], host_ns: u64) -> Option<LoadCellSample> {
        let text = String::from_utf8_lossy(raw);
        let text = text.trim_end_matches('\r');
        if text.trim().is_empty() {
            return None;
        }
        self.lines += 1;
        let n = self.lines;
        if raw.len() > MAX_LINE {
            self.bad_line(n, text, format!("longer than {MAX_LINE} bytes"));
            return None;
        }
        match self.parse(text) {
            Ok((t, thrust, torque)) => {
                self.good += 1;
                Some(LoadCellSample { t_device_s: t, host_ns, thrust_n: thrust, torque_nm: torque, line: n })
            }
            // A header line (`t_ms,thrust_n,torque_nm`) before any data is no error.
            Err(_) if self.good == 0 && self.bad == 0 && text.chars().any(char::is_alphabetic) && n == 1 => None,
            Err(why) => {
                self.bad_line(n, text, why);
                None
            }
        }
    }

    /// Counts a bad line; the first one is logged with its number and text, the rest counted.
    fn bad_line(&mut self, n: u64, text: &str, why: String) {
        self.bad += 1;
        if self.first_error.is_none() {
            let shown: String = text.chars().take(80).collect();
            let msg = format!("load cell {} line {n}: {why}: `{shown}`", self.cfg.port);
            tracing::warn!("{msg} (further bad lines are only counted)");
            self.first_error = Some(msg);
        }
    }

    /// (device time s, thrust N, torque N·m) of one line, or why not.
    pub fn parse(&self, text: &str) -> Result<(Option<f64>, f64, Option<f64>), String> {
        let fields: Vec<&str> = text.split(self.cfg.separator).map(str::trim).collect();
        let get = |col: usize, what: &str| -> Result<f64, String> {
            let f =
                fields.get(col).ok_or_else(|| format!("no column {col} ({what}); the line has {}", fields.len()))?;
            f.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("column {col} ({what}) `{f}` is not a finite number"))
        };
        let c = &self.cfg;
        let t = c.time_column.map(|col| get(col, "time")).transpose()?.map(|v| v * c.time_unit_s);
        let thrust = get(c.thrust_column, "thrust")? * c.thrust_scale + c.thrust_offset;
        let torque =
            c.torque_column.map(|col| get(col, "torque")).transpose()?.map(|v| v * c.torque_scale + c.torque_offset);
        Ok((t, thrust, torque))
    }

    pub fn latest(&self) -> Option<LoadCellSample> {
        self.latest
    }
    pub fn good_lines(&self) -> u64 {
        self.good
    }
    pub fn bad_lines(&self) -> u64 {
        self.bad
    }
    /// The first bad line: its number, why, and its text.
    pub fn first_error(&self) -> Option<&str> {
        self.first_error.as_deref()
    }
}

/// A load cell on a serial port.
pub struct LoadCell {
    port: Box<dyn SerialPort>,
    parser: LineParser,
    buf: Vec<u8>,
}

impl std::fmt::Debug for LoadCell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoadCell").field("port", &self.parser.cfg.port).field("parser", &self.parser).finish()
    }
}

impl LoadCell {
    /// Opens `cfg.port` at `cfg.baud`, 8N1, after checking the table.
    pub fn open(cfg: &LoadCellConfig) -> Result<LoadCell, LoadCellError> {
        cfg.validate().map_err(|(f, m)| LoadCellError::Config(f, m))?;
        let port = serialport::new(&cfg.port, cfg.baud)
            .timeout(Duration::ZERO)
            .open()
            .map_err(|source| LoadCellError::Open { port: cfg.port.clone(), baud: cfg.baud, source })?;
        Ok(LoadCell { port, parser: LineParser::new(cfg.clone()), buf: vec![0; 4096] })
    }

    /// Reads what the port has now, without waiting; the newest sample it completed.
    pub fn poll(&mut self) -> Result<Option<LoadCellSample>, LoadCellError> {
        let mut newest = None;
        loop {
            let ready = self.port.bytes_to_read().map_err(|e| self.read_error(e.into()))? as usize;
            if ready == 0 {
                return Ok(newest);
            }
            let want = ready.min(self.buf.len());
            let n = match self.port.read(&mut self.buf[..want]) {
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut || e.kind() == std::io::ErrorKind::WouldBlock => {
                    return Ok(newest);
                }
                Err(e) => return Err(self.read_error(e)),
            };
            if n == 0 {
                return Ok(newest);
            }
            let now = hil_harness::bus::monotonic_ns();
            if let Some(s) = self.parser.push(&self.buf[..n], now) {
                newest = Some(s);
            }
        }
    }

    fn read_error(&self, source: std::io::Error) -> LoadCellError {
        LoadCellError::Read { port: self.parser.cfg.port.clone(), source }
    }

    /// The newest sample so far.
    pub fn latest(&self) -> Option<LoadCellSample> {
        self.parser.latest()
    }
    pub fn parser(&self) -> &LineParser {
        &self.parser
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn cfg() -> LoadCellConfig {
        LoadCellConfig::new("/dev/null")
    }

    #[test]
    fn lines_parse_with_the_column_mapping() {
        let mut p = LineParser::new(cfg());
        assert_eq!(p.push(b"t_ms,thrust_n,torque_nm\n1000,2.5,0.04\n", 7).map(|s| s.thrust_n), Some(2.5));
        let s = p.latest().expect("sample");
        assert_eq!((s.t_device_s, s.torque_nm, s.line, s.host_ns), (Some(1.0), Some(0.04), 2, 7));
        assert_eq!((p.good_lines(), p.bad_lines()), (1, 0), "the header is no bad line");
        // Split across reads, CRLF, and a remapped, calibrated raw HX711 count.
        let c = LoadCellConfig {
            thrust_column: 0,
            time_column: None,
            torque_column: None,
            thrust_scale: 0.001,
            thrust_offset: -1.0,
            separator: '\t',
            ..cfg()
        };
        let mut p = LineParser::new(c);
        assert_eq!(p.push(b"30", 1), None);
        let s = p.push(b"00\tjunk\r\n", 2).expect("sample");
        assert_eq!((s.thrust_n, s.t_device_s, s.torque_nm), (2.0, None, None));
    }

    #[test]
    fn bad_lines_are_counted_and_the_first_named() {
        let mut p = LineParser::new(cfg());
        let s = p.push(b"1,2,3\n2,x,3\n3,4\n\n4,5,6\n", 0).expect("last good line");
        assert_eq!(s.line, 4);
        assert_eq!((p.good_lines(), p.bad_lines()), (2, 2));
        let e = p.first_error().expect("first error");
        assert!(e.contains("line 2") && e.contains("`x`") && e.contains("2,x,3"), "{e}");
        // Garbage without newlines never grows the buffer past a line.
        p.push(&[b'9'; 10_000], 0);
        assert!(p.buf.len() <= MAX_LINE + 1);
        assert_eq!(p.push(b"\n", 0), None);
        assert_eq!(p.bad_lines(), 3);
        assert_eq!(p.push(b"5,1,1\n", 0).map(|s| s.line), Some(6));
    }

    #[test]
    fn the_table_is_checked_and_names_the_field() {
        let c: LoadCellConfig =
            toml::from_str("port = \"/dev/ttyUSB0\"\ntorque_column = \"none\"\nbaud = 57600").expect("table");
        assert_eq!((c.torque_column, c.time_column, c.baud), (None, Some(0), 57600));
        let e = toml::from_str::<LoadCellConfig>("port = \"p\"\nthrust_col = 1").expect_err("unknown");
        assert!(e.to_string().contains("thrust_col"), "{e}");
        let e = toml::from_str::<LoadCellConfig>("port = \"p\"\ntime_column = \"off\"").expect_err("word");
        assert!(e.to_string().contains("none"), "{e}");
        let c = LoadCellConfig { thrust_column: 2, ..cfg() };
        assert_eq!(c.validate().expect_err("same column").0, "load_cell.thrust_column");
        let c = LoadCellConfig { time_unit_s: 0.0, ..cfg() };
        assert_eq!(c.validate().expect_err("unit").0, "load_cell.time_unit_s");
    }

    #[test]
    fn a_missing_port_is_named() {
        let Err(e) = LoadCell::open(&LoadCellConfig::new("/dev/no-such-load-cell")) else { panic!("opened") };
        assert!(e.to_string().contains("/dev/no-such-load-cell"), "{e}");
    }

    /// Over a real pseudo-terminal pair: what the far end writes, `poll` returns, never blocking.
    #[test]
    fn reads_a_real_pty() {
        let (mut master, slave) = serialport::TTYPort::pair().expect("openpty");
        let path = slave.name().expect("slave path");
        // Our own open sets raw mode; the pair's slave fd is not needed.
        drop(slave);
        let mut cell = LoadCell::open(&LoadCellConfig::new(path)).expect("open the slave");
        assert_eq!(cell.poll().expect("poll"), None, "nothing written yet, and no wait");
        master.write_all(b"t_ms,thrust_n,torque_nm\n10,1.5,0.02\n20,1.6,0.03\n30,bad\n").expect("write");
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        while cell.parser().good_lines() < 2 || cell.parser().bad_lines() < 1 {
            cell.poll().expect("poll");
            assert!(std::time::Instant::now() < deadline, "lines not seen: {:?}", cell.parser());
            std::thread::sleep(Duration::from_millis(5));
        }
        let s = cell.latest().expect("latest");
        assert_eq!((s.thrust_n, s.torque_nm, s.t_device_s), (1.6, Some(0.03), Some(0.02)));
    }
}
