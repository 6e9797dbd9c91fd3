//! The DroneCAN SITL bus `mcast:N[:IFACE]`: CAN frames in UDP multicast datagrams, wire
//! compatible with libcanard's `drivers/mcast`, ArduPilot SITL, pydronecan's mcast driver and
//! AM32's SITL (`Src/DroneCAN/sys_can_SITL.c`).
//!
//! Group 239.65.82.N, port 57732. A datagram is a 10-byte header, all little endian (magic
//! 0x2934, CRC-16/CCITT-FALSE over the rest, flags, libcanard's frame ID with its
//! EFF/RTR/ERR flag bits), then the data: the DLC is the datagram length less 10.
//!
//! Unlike AM32, `mcast:N` without an interface means `lo`: the bench never lets multicast
//! reach the default route's interface by accident.

use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::os::fd::{AsFd, AsRawFd, BorrowedFd};
use std::sync::atomic::{AtomicU64, Ordering};

use dronecan::CanFrame;
use nix::sys::socket::{ControlMessageOwned, MsgFlags, SockaddrIn, recvmsg, setsockopt, sockopt};
use socket2::{Domain, Protocol, SockAddr, Socket, Type};

pub use hil_harness::config::can::{DEFAULT_IFACE, Iface, McastUri, is_mcast, parse_uri};

use super::io::{BusFrame, OtherKind};

pub const PORT: u16 = 57732;
pub const MAGIC: u16 = 0x2934;
pub const FLAG_CANFD: u16 = 0x0001;
pub const HEADER_LEN: usize = 10;
/// libcanard's frame ID flags (`CANARD_CAN_FRAME_EFF`, `_RTR`, `_ERR`).
pub const FRAME_EFF: u32 = 1 << 31;
pub const FRAME_RTR: u32 = 1 << 30;
pub const FRAME_ERR: u32 = 1 << 29;
const EXT_ID_MASK: u32 = 0x1FFF_FFFF;
/// A CAN FD frame's data at most; anything longer is not a frame.
const MAX_DATA: usize = 64;
/// Why a datagram on the group is not a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BadPacket {
    /// Shorter than the 10-byte header.
    Short,
    Magic,
    Crc,
    /// More data than a CAN FD frame, or more than 8 bytes without the CAN FD flag.
    Length,
}

/// The IPv4 address of the interface `uri` names: where the send socket binds and where the
/// receive socket joins the group.
pub fn interface_addr(uri: &McastUri) -> Result<Ipv4Addr, String> {
    let name = match &uri.iface {
        Iface::Addr(a) => return Ok(*a),
        Iface::Name(n) => n,
    };
    let addrs = nix::ifaddrs::getifaddrs().map_err(|e| format!("listing the interfaces: {e}"))?;
    let mut exists = false;
    for a in addrs.filter(|a| &a.interface_name == name) {
        exists = true;
        if let Some(v4) = a.address.as_ref().and_then(|s| s.as_sockaddr_in()) {
            return Ok(v4.ip());
        }
    }
    Err(if exists {
        format!("interface {name} has no IPv4 address")
    } else {
        format!("no interface {name} (in this network namespace)")
    })
}

/// CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, not reflected), as the peers compute it.
pub fn crc16_ccitt(data: &[u8]) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &b in data {
        crc ^= u16::from(b) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 { (crc << 1) ^ 0x1021 } else { crc << 1 };
        }
    }
    crc
}

/// The datagram of a classic extended frame; returns its length in `buf`.
pub fn encode(frame: &CanFrame, buf: &mut [u8; HEADER_LEN + 8]) -> usize {
    let n = HEADER_LEN + frame.data().len();
    buf[0..2].copy_from_slice(&MAGIC.to_le_bytes());
    buf[4..6].copy_from_slice(&0u16.to_le_bytes());
    buf[6..10].copy_from_slice(&(frame.id() | FRAME_EFF).to_le_bytes());
    buf[HEADER_LEN..n].copy_from_slice(frame.data());
    let crc = crc16_ccitt(&buf[4..n]);
    buf[2..4].copy_from_slice(&crc.to_le_bytes());
    n
}

/// The frame in datagram `pkt`, or why it is none.
pub fn decode(pkt: &[u8]) -> Result<BusFrame, BadPacket> {
    if pkt.len() < HEADER_LEN {
        return Err(BadPacket::Short);
    }
    let u16_at = |i: usize| u16::from_le_bytes([pkt[i], pkt[i + 1]]);
    if u16_at(0) != MAGIC {
        return Err(BadPacket::Magic);
    }
    if u16_at(2) != crc16_ccitt(&pkt[4..]) {
        return Err(BadPacket::Crc);
    }
    let (flags, id) = (u16_at(4), u32::from_le_bytes([pkt[6], pkt[7], pkt[8], pkt[9]]));
    let data = &pkt[HEADER_LEN..];
    let fd = flags & FLAG_CANFD != 0;
    if data.len() > MAX_DATA || (!fd && data.len() > 8) {
        return Err(BadPacket::Length);
    }
    let len = data.len() as u8;
    let other = |id, kind| Ok(BusFrame::Other { id, len, kind });
    if id & FRAME_ERR != 0 {
        other(id & EXT_ID_MASK, OtherKind::Error)
    } else if id & FRAME_RTR != 0 {
        other(id & EXT_ID_MASK, OtherKind::Remote)
    } else if fd {
        other(id & EXT_ID_MASK, OtherKind::Fd)
    } else if id & FRAME_EFF == 0 {
        other(id & 0x7FF, OtherKind::Standard)
    } else {
        match CanFrame::new(id & EXT_ID_MASK, data) {
            Ok(f) => Ok(BusFrame::Extended(f)),
            Err(_) => other(id & EXT_ID_MASK, OtherKind::Standard),
        }
    }
}

/// One datagram off the group: a frame or a bad packet, with its receive time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Datagram {
    pub frame: Result<BusFrame, BadPacket>,
    /// Kernel receive time (SO_TIMESTAMPNS), else the time it was read; ns since the epoch.
    pub wall_ns: u64,
}

/// The two sockets of one `mcast:N[:IFACE]` bus, non-blocking.
#[derive(Debug)]
pub struct McastSocket {
    rx: UdpSocket,
    tx: UdpSocket,
    /// Our send socket's address: datagrams from it are our own, looped back.
    tx_addr: SocketAddrV4,
    own_frames: bool,
    bad_packets: AtomicU64,
}

/// The cmsghdr's alignment for the receive-time control message.
#[repr(C, align(8))]
struct CmsgBuf([u8; 64]);

impl McastSocket {
    /// Receive socket bound to the group and port (SO_REUSEADDR: every node on the machine
    /// binds the same), member on the interface; send socket bound to the interface's address,
    /// IP_MULTICAST_IF there, connected to the group. `own_frames`: keep our own looped-back
    /// datagrams (a complete capture), as SocketCAN's recv_own_msgs. `addr`: the interface's
    /// address ([`interface_addr`]).
    pub fn open(uri: &McastUri, addr: Ipv4Addr, own_frames: bool) -> Result<Self, (&'static str, std::io::Error)> {
        let group = SocketAddrV4::new(uri.group(), PORT);
        let udp = |op| Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP)).map_err(|e| (op, e));
        let rx = udp("open the receive socket")?;
        rx.set_reuse_address(true).map_err(|e| ("SO_REUSEADDR", e))?;
        rx.bind(&SockAddr::from(group)).map_err(|e| ("bind to the group", e))?;
        rx.join_multicast_v4(group.ip(), &addr).map_err(|e| ("join the group", e))?;
        rx.set_nonblocking(true).map_err(|e| ("set non-blocking", e))?;
        // A missing stamp falls back to the read time; no error for a kernel without it.
        let _ = setsockopt(&rx, sockopt::ReceiveTimestampns, &true);
        let tx = udp("open the send socket")?;
        tx.bind(&SockAddr::from(SocketAddrV4::new(addr, 0))).map_err(|e| ("bind to the interface", e))?;
        tx.set_multicast_if_v4(&addr).map_err(|e| ("IP_MULTICAST_IF", e))?;
        // Other nodes on this machine hear us only through the loopback.
        tx.set_multicast_loop_v4(true).map_err(|e| ("IP_MULTICAST_LOOP", e))?;
        tx.connect(&SockAddr::from(group)).map_err(|e| ("connect to the group", e))?;
        tx.set_nonblocking(true).map_err(|e| ("set non-blocking", e))?;
        let (rx, tx) = (UdpSocket::from(rx), UdpSocket::from(tx));
        let tx_addr = match tx.local_addr().map_err(|e| ("read the send address", e))? {
            SocketAddr::V4(a) => a,
            SocketAddr::V6(a) => return Err(("read the send address", std::io::Error::other(format!("IPv6 {a}")))),
        };
        Ok(McastSocket { rx, tx, tx_addr, own_frames, bad_packets: AtomicU64::new(0) })
    }

    /// Sends `frame`'s datagram; `WouldBlock` and ENOBUFS are the caller's "queue full".
    pub fn send(&self, frame: &CanFrame) -> std::io::Result<()> {
        let mut buf = [0u8; HEADER_LEN + 8];
        let n = encode(frame, &mut buf);
        self.tx.send(&buf[..n]).map(|_| ())
    }

    /// The next datagram not our own (unless asked), `None` when none is queued.
    pub fn recv(&self) -> std::io::Result<Option<Datagram>> {
        loop {
            // One byte more than the longest frame, so that a longer datagram shows as such.
            let mut buf = [0u8; HEADER_LEN + MAX_DATA + 1];
            let mut cmsg = CmsgBuf([0; 64]);
            let mut iov = [std::io::IoSliceMut::new(&mut buf)];
            let r = recvmsg::<SockaddrIn>(self.rx.as_raw_fd(), &mut iov, Some(&mut cmsg.0), MsgFlags::MSG_DONTWAIT);
            let msg = match r {
                Ok(m) => m,
                Err(nix::errno::Errno::EAGAIN | nix::errno::Errno::EINTR) => return Ok(None),
                Err(e) => return Err(e.into()),
            };
            let from = msg.address.map(SocketAddrV4::from);
            if !self.own_frames && from == Some(self.tx_addr) {
                continue;
            }
            let stamp = msg.cmsgs().ok().and_then(|mut c| {
                c.find_map(|m| match m {
                    ControlMessageOwned::ScmTimestampns(t) => Some(t),
                    _ => None,
                })
            });
            let wall_ns = stamp.map_or_else(bench_record::time::utc_now_ns, |t| {
                u64::try_from(t.tv_sec()).unwrap_or(0) * 1_000_000_000 + u64::try_from(t.tv_nsec()).unwrap_or(0)
            });
            let n = msg.bytes;
            let frame = if n > HEADER_LEN + MAX_DATA { Err(BadPacket::Length) } else { decode(&buf[..n]) };
            if frame.is_err() {
                self.bad_packets.fetch_add(1, Ordering::Relaxed);
            }
            return Ok(Some(Datagram { frame, wall_ns }));
        }
    }

    /// Datagrams on the group that were not frames, since open.
    pub fn bad_packets(&self) -> u64 {
        self.bad_packets.load(Ordering::Relaxed)
    }

    /// The send socket's address (what our own datagrams come from).
    pub fn tx_addr(&self) -> SocketAddrV4 {
        self.tx_addr
    }

    /// The receive socket: readable when a datagram is queued.
    pub fn as_fd(&self) -> BorrowedFd<'_> {
        self.rx.as_fd()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_is_ccitt_false() {
        assert_eq!(crc16_ccitt(b"123456789"), 0x29B1);
        assert_eq!(crc16_ccitt(&[]), 0xFFFF);
    }

    /// The bytes AM32's sys_can_transmit would send: magic, CRC over flags + ID + data,
    /// flags 0, the ID with CANARD_CAN_FRAME_EFF.
    #[test]
    fn encode_matches_the_peers_layout_and_decodes_back() {
        let f = CanFrame::new(0x1E_0155, &[1, 2, 3, 0xC0]).expect("frame");
        let mut buf = [0; HEADER_LEN + 8];
        let n = encode(&f, &mut buf);
        assert_eq!(n, 14);
        assert_eq!(&buf[..2], &[0x34, 0x29]);
        assert_eq!(&buf[4..10], &[0, 0, 0x55, 0x01, 0x1E, 0x80]);
        assert_eq!(u16::from_le_bytes([buf[2], buf[3]]), crc16_ccitt(&buf[4..n]));
        assert_eq!(decode(&buf[..n]), Ok(BusFrame::Extended(f)));
    }

    fn packet(flags: u16, id: u32, data: &[u8]) -> Vec<u8> {
        let mut body = [flags.to_le_bytes().as_slice(), &id.to_le_bytes(), data].concat();
        let crc = crc16_ccitt(&body);
        let mut p = [MAGIC.to_le_bytes(), crc.to_le_bytes()].concat();
        p.append(&mut body);
        p
    }

    #[test]
    fn flag_bits_and_bad_packets() {
        let other = |id, len, kind| Ok(BusFrame::Other { id, len, kind });
        assert_eq!(decode(&packet(0, 0x123, &[1])), other(0x123, 1, OtherKind::Standard));
        assert_eq!(decode(&packet(0, FRAME_EFF | FRAME_RTR | 5, &[])), other(5, 0, OtherKind::Remote));
        assert_eq!(decode(&packet(0, FRAME_EFF | FRAME_ERR | 5, &[])), other(5, 0, OtherKind::Error));
        assert_eq!(decode(&packet(FLAG_CANFD, FRAME_EFF | 7, &[0; 12])), other(7, 12, OtherKind::Fd));
        let empty = CanFrame::new(7, &[]).expect("frame");
        assert_eq!(decode(&packet(0, FRAME_EFF | 7, &[])), Ok(BusFrame::Extended(empty)));
        assert_eq!(decode(&packet(0, FRAME_EFF | 7, &[0; 9])), Err(BadPacket::Length));
        assert_eq!(decode(&packet(FLAG_CANFD, FRAME_EFF | 7, &[0; 65])), Err(BadPacket::Length));
        assert_eq!(decode(&[0xde, 0xad, 0xbe, 0xef]), Err(BadPacket::Short));
        let mut p = packet(0, FRAME_EFF | 7, &[1, 2]);
        p[11] ^= 1;
        assert_eq!(decode(&p), Err(BadPacket::Crc));
        p[0] = 0;
        assert_eq!(decode(&p), Err(BadPacket::Magic));
        // Every prefix of every length: an error or a frame, never a panic.
        let p = packet(0, FRAME_EFF | 7, &[1, 2, 3, 4, 5, 6, 7, 8]);
        for n in 0..p.len() {
            let _ = decode(&p[..n]);
        }
    }
}
