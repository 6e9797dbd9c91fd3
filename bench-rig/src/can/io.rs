//! The bus transports behind one [`CanBus`]: SocketCAN (socketcan 4), a non-blocking raw
//! socket with kernel receive timestamps and CAN FD mode where the interface's MTU allows it;
//! and the DroneCAN SITL bus `mcast:N[:IFACE]` ([`super::mcast`], UDP multicast, `lo` when no
//! IFACE is given). Errors name the interface and say how to create a vcan.

use std::io::{ErrorKind, Write};
use std::os::fd::{AsFd, BorrowedFd};
use std::path::Path;
use std::time::{Duration, SystemTime};

use socketcan::{
    CanAnyFrame, CanDataFrame, CanFdSocket, CanFrame as SockFrame, CanSocket, EmbeddedFrame, ExtendedId, Frame, Socket,
    SocketOptions,
};

use dronecan::{self, CanFrame};

use super::mcast::{self, McastSocket};

/// `ARPHRD_CAN` in /sys/class/net/IF/type.
const ARPHRD_CAN: u32 = 280;
/// MTU of an interface that carries CAN FD frames.
pub const CANFD_MTU: u32 = 72;

#[derive(Debug, thiserror::Error)]
pub enum CanIoError {
    #[error(
        "CAN interface {iface} does not exist. For a virtual bus: sudo modprobe vcan && sudo ip link add dev {iface} type vcan && sudo ip link set {iface} mtu 72 up (on a kernel without vcan, run the command under tools/vcan-run)"
    )]
    NoSuchInterface { iface: String },
    #[error(
        "CAN interface {iface} is down: sudo ip link set {iface} up (a real adapter needs its bitrate first: sudo ip link set {iface} type can bitrate 1000000)"
    )]
    Down { iface: String },
    #[error("{iface} is not a CAN interface (link type {link_type}, CAN is {ARPHRD_CAN})")]
    NotCan { iface: String, link_type: u32 },
    #[error("CAN interface {iface}: {op}: {source}")]
    Io { iface: String, op: &'static str, source: std::io::Error },
    #[error("CAN interface {iface}: transmit queue full, frame {frame} dropped")]
    TxFull { iface: String, frame: CanFrame },
    #[error(
        "CAN bus {uri}: {why} (the SITL bus is mcast:N or mcast:N:IFACE, N in 0..=9, IFACE an interface name or IPv4 address; mcast:N means lo)"
    )]
    BadUri { uri: String, why: String },
}

/// What the socket delivered, converted so that nothing downstream depends on socketcan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusFrame {
    /// A classic data frame with a 29-bit ID: the only kind DroneCAN uses.
    Extended(CanFrame),
    /// Any other frame (11-bit ID, remote, error, CAN FD), or a datagram on the SITL bus that
    /// is not a frame: logged, counted, not decoded.
    Other { id: u32, len: u8, kind: OtherKind },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OtherKind {
    Standard,
    Remote,
    Error,
    Fd,
    /// A datagram on `mcast:N` with a bad magic, CRC or length (`id` and `len` are 0).
    BadPacket(mcast::BadPacket),
}

/// A received frame and its kernel receive time (SO_TIMESTAMPNS: wall clock, not
/// CLOCK_MONOTONIC; on `mcast:N` the read time when the kernel gave none), ns since the Unix
/// epoch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Received {
    pub frame: BusFrame,
    pub wall_ns: u64,
}

#[derive(Debug)]
enum Sock {
    Classic(CanSocket),
    Fd(CanFdSocket),
    Mcast(McastSocket),
}

/// One raw CAN socket on one interface, or the SITL bus `mcast:N[:IFACE]`; non-blocking.
#[derive(Debug)]
pub struct CanBus {
    iface: String,
    sock: Sock,
}

fn sys_u32(iface: &str, attr: &str) -> Option<u32> {
    let text = std::fs::read_to_string(Path::new("/sys/class/net").join(iface).join(attr)).ok()?;
    let t = text.trim();
    t.strip_prefix("0x").map_or_else(|| t.parse().ok(), |hex| u32::from_str_radix(hex, 16).ok())
}

/// The SITL bus `uri` and its interface's IPv4 address, or why not.
fn mcast_target(uri: &str) -> Result<(mcast::McastUri, std::net::Ipv4Addr), CanIoError> {
    let bad = |why| CanIoError::BadUri { uri: uri.to_owned(), why };
    let u = mcast::parse_uri(uri).map_err(bad)?;
    let addr = mcast::interface_addr(&u).map_err(bad)?;
    Ok((u, addr))
}

/// Checks that `iface` exists, is CAN and is up, or that it is a SITL bus URI whose interface
/// has an IPv4 address; returns its MTU (16, classic frames, for `mcast:N`).
pub fn check_interface(iface: &str) -> Result<u32, CanIoError> {
    if mcast::is_mcast(iface) {
        return mcast_target(iface).map(|_| 16);
    }
    let valid = !iface.is_empty() && iface.len() < 16 && !iface.contains(['/', '.']) && iface != "..";
    if !valid || !Path::new("/sys/class/net").join(iface).exists() {
        return Err(CanIoError::NoSuchInterface { iface: iface.to_owned() });
    }
    let link_type = sys_u32(iface, "type").unwrap_or(0);
    if link_type != ARPHRD_CAN {
        return Err(CanIoError::NotCan { iface: iface.to_owned(), link_type });
    }
    // IFF_UP: administratively up (vcan has no carrier state worth checking).
    if sys_u32(iface, "flags").is_some_and(|f| f & 1 == 0) {
        return Err(CanIoError::Down { iface: iface.to_owned() });
    }
    Ok(sys_u32(iface, "mtu").unwrap_or(16))
}

impl CanBus {
    /// Opens `iface` non-blocking with receive timestamps, in CAN FD mode when its MTU is 72;
    /// `mcast:N[:IFACE]` opens the SITL bus (classic frames only).
    /// `own_frames`: also receive what this socket sends (for a complete bus capture).
    pub fn open(iface: &str, own_frames: bool) -> Result<Self, CanIoError> {
        if mcast::is_mcast(iface) {
            let (uri, addr) = mcast_target(iface)?;
            let sock = McastSocket::open(&uri, addr, own_frames).map_err(|(op, source)| CanIoError::Io {
                iface: iface.to_owned(),
                op,
                source,
            })?;
            return Ok(CanBus { iface: iface.to_owned(), sock: Sock::Mcast(sock) });
        }
        let mtu = check_interface(iface)?;
        let io = |op| move |source| CanIoError::Io { iface: iface.to_owned(), op, source };
        let sock = if mtu >= CANFD_MTU {
            Sock::Fd(CanFdSocket::open(iface).map_err(io("open CAN FD socket"))?)
        } else {
            Sock::Classic(CanSocket::open(iface).map_err(io("open CAN socket"))?)
        };
        let bus = CanBus { iface: iface.to_owned(), sock };
        match &bus.sock {
            Sock::Classic(s) => {
                s.set_nonblocking(true).map_err(io("set non-blocking"))?;
                s.set_recv_timestamp(true).map_err(io("enable receive timestamps"))?;
                s.set_recv_own_msgs(own_frames).map_err(io("receive own frames"))?;
            }
            Sock::Fd(s) => {
                s.set_nonblocking(true).map_err(io("set non-blocking"))?;
                s.set_recv_timestamp(true).map_err(io("enable receive timestamps"))?;
                s.set_recv_own_msgs(own_frames).map_err(io("receive own frames"))?;
            }
            Sock::Mcast(_) => {}
        }
        Ok(bus)
    }

    pub fn iface(&self) -> &str {
        &self.iface
    }

    pub fn is_fd(&self) -> bool {
        matches!(self.sock, Sock::Fd(_))
    }

    /// Datagrams on the SITL bus that were not frames (bad magic, CRC or length), since open;
    /// always 0 on SocketCAN.
    pub fn bad_packets(&self) -> u64 {
        match &self.sock {
            Sock::Mcast(m) => m.bad_packets(),
            Sock::Classic(_) | Sock::Fd(_) => 0,
        }
    }

    /// Sends one classic frame. A full transmit queue is [`CanIoError::TxFull`] (the caller
    /// counts it and carries on: the next cycle sends fresh values).
    pub fn send(&self, frame: &CanFrame) -> Result<(), CanIoError> {
        let id = ExtendedId::new(frame.id()).ok_or(CanIoError::Io {
            iface: self.iface.clone(),
            op: "build frame",
            source: std::io::Error::new(ErrorKind::InvalidInput, format!("{frame}: ID exceeds 29 bits")),
        })?;
        let data = CanDataFrame::new(id, frame.data()).ok_or(CanIoError::Io {
            iface: self.iface.clone(),
            op: "build frame",
            source: std::io::Error::new(ErrorKind::InvalidInput, format!("{frame}: more than 8 bytes")),
        })?;
        let r = match &self.sock {
            Sock::Classic(s) => s.write_frame(&SockFrame::Data(data)),
            Sock::Fd(s) => s.write_frame(&SockFrame::Data(data)),
            Sock::Mcast(m) => m.send(frame),
        };
        match r {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == ErrorKind::WouldBlock || e.raw_os_error() == Some(105) => {
                // 105 = ENOBUFS: the interface's queue is full (no bus, or nobody acking).
                Err(CanIoError::TxFull { iface: self.iface.clone(), frame: *frame })
            }
            Err(source) => Err(CanIoError::Io { iface: self.iface.clone(), op: "send", source }),
        }
    }

    /// As [`CanBus::send`], but a full transmit queue is waited out for up to `within`: a
    /// lockstep run needs every frame (a lost Status would make a healthy ESC silent in some
    /// runs only). Still [`CanIoError::TxFull`] after that.
    pub fn send_waiting(&self, frame: &CanFrame, within: Duration) -> Result<(), CanIoError> {
        let until = std::time::Instant::now() + within;
        loop {
            match self.send(frame) {
                Err(CanIoError::TxFull { .. }) if std::time::Instant::now() < until => {
                    // POLLOUT says nothing of a full interface queue (ENOBUFS): retry soon.
                    std::thread::sleep(Duration::from_millis(1));
                }
                r => return r,
            }
        }
    }

    /// Next received frame, or `None` when the queue is empty. Never blocks.
    pub fn recv(&self) -> Result<Option<Received>, CanIoError> {
        let r = match &self.sock {
            Sock::Classic(s) => s.read_frame_with_timestamp().map(|(f, t)| (convert_classic(&f), t)),
            Sock::Fd(s) => s.read_frame_with_timestamp().map(|(f, t)| (convert_any(&f), t)),
            Sock::Mcast(m) => return self.recv_mcast(m),
        };
        match r {
            Ok((frame, t)) => Ok(Some(Received { frame, wall_ns: wall_ns(t) })),
            Err(e) if e.kind() == ErrorKind::WouldBlock => Ok(None),
            Err(e) if e.kind() == ErrorKind::Interrupted => Ok(None),
            Err(source) => Err(CanIoError::Io { iface: self.iface.clone(), op: "receive", source }),
        }
    }

    fn recv_mcast(&self, m: &McastSocket) -> Result<Option<Received>, CanIoError> {
        let d = m.recv().map_err(|source| CanIoError::Io { iface: self.iface.clone(), op: "receive", source })?;
        Ok(d.map(|d| Received {
            frame: d.frame.unwrap_or_else(|bad| BusFrame::Other { id: 0, len: 0, kind: OtherKind::BadPacket(bad) }),
            wall_ns: d.wall_ns,
        }))
    }

    /// Blocks until a frame is readable or `timeout` passed (or a signal came). True when
    /// readable.
    pub fn wait_readable(&self, timeout: Duration) -> Result<bool, CanIoError> {
        wait_any(&[self.as_fd()], timeout).map(|r| r[0]).map_err(|source| CanIoError::Io {
            iface: self.iface.clone(),
            op: "poll",
            source,
        })
    }

    pub fn as_fd(&self) -> BorrowedFd<'_> {
        match &self.sock {
            Sock::Classic(s) => s.as_fd(),
            Sock::Fd(s) => s.as_fd(),
            Sock::Mcast(m) => m.as_fd(),
        }
    }
}

/// poll(2) on up to 4 descriptors; which are readable. EINTR counts as "nothing yet".
pub fn wait_any(fds: &[BorrowedFd<'_>], timeout: Duration) -> std::io::Result<[bool; 4]> {
    use rustix::event::{PollFd, PollFlags, poll};
    let n = fds.len().min(4);
    let mut pfds: [PollFd<'_>; 4] = core::array::from_fn(|i| {
        PollFd::from_borrowed_fd(fds[i.min(n - 1)], if i < n { PollFlags::IN } else { PollFlags::empty() })
    });
    let ts = rustix::time::Timespec { tv_sec: timeout.as_secs() as i64, tv_nsec: i64::from(timeout.subsec_nanos()) };
    match poll(&mut pfds[..n], Some(&ts)) {
        Ok(_) => {}
        Err(rustix::io::Errno::INTR) => return Ok([false; 4]),
        Err(e) => return Err(e.into()),
    }
    let mut out = [false; 4];
    for (o, p) in out.iter_mut().zip(&pfds[..n]) {
        *o = p.revents().intersects(PollFlags::IN | PollFlags::ERR | PollFlags::HUP);
    }
    Ok(out)
}

/// A kernel receive stamp on the bench's one wall clock ([`bench_record::time::utc_now_ns`]).
fn wall_ns(t: SystemTime) -> u64 {
    t.duration_since(SystemTime::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

fn data_frame(f: &CanDataFrame) -> BusFrame {
    if f.is_extended() {
        match CanFrame::new(f.raw_id(), f.data()) {
            Ok(c) => BusFrame::Extended(c),
            Err(_) => BusFrame::Other { id: f.raw_id(), len: f.len() as u8, kind: OtherKind::Standard },
        }
    } else {
        BusFrame::Other { id: f.raw_id(), len: f.len() as u8, kind: OtherKind::Standard }
    }
}

fn convert_classic(f: &SockFrame) -> BusFrame {
    match f {
        SockFrame::Data(d) => data_frame(d),
        SockFrame::Remote(r) => BusFrame::Other { id: r.raw_id(), len: 0, kind: OtherKind::Remote },
        SockFrame::Error(e) => BusFrame::Other { id: e.raw_id(), len: 0, kind: OtherKind::Error },
    }
}

fn convert_any(f: &CanAnyFrame) -> BusFrame {
    match f {
        CanAnyFrame::Normal(d) => data_frame(d),
        CanAnyFrame::Remote(r) => BusFrame::Other { id: r.raw_id(), len: 0, kind: OtherKind::Remote },
        CanAnyFrame::Error(e) => BusFrame::Other { id: e.raw_id(), len: 0, kind: OtherKind::Error },
        CanAnyFrame::Fd(d) => BusFrame::Other { id: d.raw_id(), len: d.len() as u8, kind: OtherKind::Fd },
    }
}

/// Writes the bus to a candump `-L` file: `(SECONDS.MICROS) IFACE ID#DATA`. Frames that
/// DroneCAN does not use are written as comments (`# ...`), which `bench can decode` reports.
#[derive(Debug)]
pub struct Capture {
    out: std::io::BufWriter<std::fs::File>,
    iface: String,
    pub frames: u64,
}

impl Capture {
    pub fn create(path: &Path, iface: &str) -> std::io::Result<Self> {
        let f = std::fs::File::create(path)?;
        Ok(Capture { out: std::io::BufWriter::with_capacity(1 << 16, f), iface: iface.to_owned(), frames: 0 })
    }

    /// No allocation: formats straight into the buffer.
    pub fn write(&mut self, r: &Received) -> std::io::Result<()> {
        let us = r.wall_ns / 1000;
        let (s, frac) = (us / 1_000_000, us % 1_000_000);
        self.frames += 1;
        match r.frame {
            BusFrame::Extended(f) => writeln!(self.out, "({s:010}.{frac:06}) {} {f}", self.iface),
            BusFrame::Other { id, len, kind } => {
                writeln!(self.out, "# ({s:010}.{frac:06}) {} {kind:?} frame id {id:X} len {len}", self.iface)
            }
        }
    }

    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

impl Drop for Capture {
    fn drop(&mut self) {
        let _ = self.out.flush();
    }
}

/// Decodes a captured log back into transfers (tests and `bench can decode` share it).
pub fn decode_capture(path: &Path) -> std::io::Result<dronecan::DecodedLog> {
    let text = std::fs::read_to_string(path)?;
    // Comment lines are frames DroneCAN does not use; drop them before decoding.
    let filtered: String = text.lines().filter(|l| !l.starts_with('#')).flat_map(|l| [l, "\n"]).collect();
    Ok(dronecan::decode_log(&filtered, dronecan::DEFAULT_TRANSFER_TIMEOUT_NS))
}
