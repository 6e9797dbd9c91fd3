//! The DroneCAN SITL bus `mcast:N[:IFACE]` (bench-rig/src/can/mcast.rs): our transport between
//! buses and against hand-made datagrams, then third-party peers: pydronecan's mcast driver,
//! AM32's SITL firmware, and `bench esc-sim` unchanged on it. Every test runs inside a network
//! namespace of its own ([`NetNs`]), so multicast never leaves it.

use std::fs::File;
use std::net::UdpSocket;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use bench_rig::can::io::{BusFrame, CanBus, CanIoError, OtherKind, Received, check_interface};
use bench_rig::can::mcast::{self, BadPacket};
use dronecan::CanFrame;
use hil_tests::am32::{self, Am32Esc, EscOptions};
use hil_tests::netns::NetNs;
use hil_tests::{TempDir, bench_exe, repo, skip};

const BUS: &str = "mcast:0:lo";
/// AM32's simulated time against wall time: what this 2-core VM holds (about 0.22×).
const AM32_SPEEDUP: f64 = 0.25;
/// DroneCAN data type IDs.
const NODE_STATUS: u32 = 341;
const ESC_STATUS: u32 = 1034;
const ALLOCATION: u32 = 1;

fn frame(id: u32, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).expect("frame")
}

/// What `bus` receives within `within`, or until `enough` of it came.
fn collect(bus: &CanBus, within: Duration, mut enough: impl FnMut(&[Received]) -> bool) -> Vec<Received> {
    let until = Instant::now() + within;
    let mut got = Vec::new();
    while !enough(&got) && Instant::now() < until {
        let _ = bus.wait_readable(Duration::from_millis(20));
        while let Some(r) = bus.recv().expect("receive") {
            got.push(r);
        }
    }
    got
}

/// candump's `ID#DATA`, as the Python peer prints frames.
fn text(f: &CanFrame) -> String {
    let data: String = f.data().iter().map(|b| format!("{b:02X}")).collect();
    format!("{:08X}#{data}", f.id())
}

fn extended(got: &[Received]) -> Vec<CanFrame> {
    got.iter()
        .filter_map(|r| match r.frame {
            BusFrame::Extended(f) => Some(f),
            BusFrame::Other { .. } => None,
        })
        .collect()
}

/// A message frame's (data type ID, source node); `None` for services and anonymous frames.
fn message_of(f: &CanFrame) -> Option<(u32, u8)> {
    let (id, node) = (f.id(), (f.id() & 0x7F) as u8);
    (id & 0x80 == 0 && node != 0).then_some(((id >> 8) & 0xFFFF, node))
}

/// A child killed and reaped when the test ends, whichever way.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn bad_uris_are_errors_that_name_the_uri() {
    let Some(ns) = NetNs::new() else { return };
    ns.run(|| {
        for uri in ["mcast:", "mcast:12", "mcast:x", "mcast:0:", "mcast:0:nosuchif", "mcast:0:0.0.0.0"] {
            let e = CanBus::open(uri, false).expect_err(uri);
            let text = e.to_string();
            assert!(matches!(e, CanIoError::BadUri { .. }), "{uri}: {e:?}");
            assert!(text.starts_with(&format!("CAN bus {uri}: ")), "{uri}: {text}");
            assert!(check_interface(uri).is_err(), "{uri}");
        }
        // Without IFACE the bench means lo, whatever the default route is.
        assert_eq!(check_interface("mcast:0").expect("mcast:0 is lo"), 16);
        check_interface("mcast:9:127.0.0.1").expect("by address");
    });
}

#[test]
fn frames_round_trip_and_own_frames_are_dropped_unless_asked() {
    let Some(ns) = NetNs::new() else { return };
    ns.run(|| {
        let a = CanBus::open(BUS, false).expect("a");
        let b = CanBus::open("mcast:0", false).expect("b, on lo by default");
        let all = CanBus::open("mcast:0:127.0.0.1", true).expect("a capture: by address, own frames kept");
        let bus1 = CanBus::open("mcast:1:lo", true).expect("bus 1");
        assert!(!a.is_fd());
        let (fa, fb, fc) =
            (frame(0x1401_550A, &[1, 2, 3, 4, 5, 6, 7, 0xC0]), frame(0x0104_0614, &[]), frame(0x7F, &[9]));
        a.send(&fa).expect("a sends");
        assert_eq!(extended(&collect(&b, Duration::from_secs(5), |g| !g.is_empty())), [fa]);
        b.send(&fb).expect("b sends");
        // a's own fa was looped back to it first, and dropped.
        assert_eq!(extended(&collect(&a, Duration::from_secs(5), |g| !g.is_empty())), [fb]);
        all.send(&fc).expect("the capture sends");
        let captured = collect(&all, Duration::from_secs(5), |g| g.len() >= 3);
        assert_eq!(extended(&captured), [fa, fb, fc], "own frames kept");
        for bus in [&a, &b] {
            assert_eq!(extended(&collect(bus, Duration::from_secs(5), |g| !g.is_empty())), [fc]);
        }
        assert!(collect(&bus1, Duration::from_millis(300), |_| false).is_empty(), "bus 1 is another group");
        // Receive stamps are on the bench's wall clock.
        let now = bench_record::time::utc_now_ns();
        for r in &captured {
            assert!(now.abs_diff(r.wall_ns) < 10_000_000_000, "stamp {} vs now {now}", r.wall_ns);
        }
        assert_eq!(a.bad_packets() + b.bad_packets() + all.bad_packets(), 0);
    });
}

/// A frame read late carries the kernel's arrival time (SO_TIMESTAMPNS), not the read's.
#[test]
fn receive_stamps_are_the_kernels_arrival_times() {
    let Some(ns) = NetNs::new() else { return };
    ns.run(|| {
        let (tx, rx) = (CanBus::open("mcast:2:lo", false).expect("tx"), CanBus::open("mcast:2:lo", false).expect("rx"));
        // The kernel turns its receive stamps on in deferred work after the first socket asks;
        // until then it stamps at the read. A few tries, each frame read 300 ms after it came.
        let mut ages = Vec::new();
        for i in 0..5u8 {
            tx.send(&frame(0x1401_550A, &[i])).expect("send");
            std::thread::sleep(Duration::from_millis(300));
            let got = collect(&rx, Duration::from_secs(5), |g| !g.is_empty());
            assert_eq!(extended(&got), [frame(0x1401_550A, &[i])]);
            ages.push(bench_record::time::utc_now_ns().saturating_sub(got[0].wall_ns));
            if ages[ages.len() - 1] >= 250_000_000 {
                return;
            }
        }
        panic!("stamps {ages:?} ns before now: the read time, not the arrival");
    });
}

/// AM32's first Allocation request, byte for byte as its `sys_can_transmit` sent it (captured
/// on this bus with `--uid esc0`): magic, CRC, flags 0, ID 0x1837E100 | EFF, then the data.
const AM32_ALLOCATION: [u8; 18] =
    [0x34, 0x29, 0x54, 0x48, 0, 0, 0x00, 0xE1, 0x37, 0x98, 0x01, 0x8A, 0x31, 0xE1, 0x7E, 0x67, 0x2A, 0xC0];

#[test]
fn bad_datagrams_are_counted_not_delivered() {
    let Some(ns) = NetNs::new() else { return };
    ns.run(|| {
        let rx = CanBus::open(BUS, false).expect("rx");
        let raw = UdpSocket::bind("127.0.0.1:0").expect("raw socket");
        raw.connect("239.65.82.0:57732").expect("to the group");
        let mut bad_crc = AM32_ALLOCATION;
        bad_crc[12] ^= 1;
        let mut bad_magic = AM32_ALLOCATION;
        bad_magic[0] = 0x35;
        // 9 data bytes without the CAN FD flag, its CRC right.
        let mut long = AM32_ALLOCATION.to_vec();
        long.push(0);
        let crc = mcast::crc16_ccitt(&long[4..]).to_le_bytes();
        long[2..4].copy_from_slice(&crc);
        // AM32's start-up self-test probe is the short one.
        for pkt in [&[0xDE, 0xAD, 0xBE, 0xEF][..], &bad_crc, &bad_magic, &long, &AM32_ALLOCATION] {
            raw.send(pkt).expect("raw send");
        }
        let got = collect(&rx, Duration::from_secs(5), |g| g.len() >= 5);
        let kinds: Vec<BusFrame> = got.iter().map(|r| r.frame).collect();
        let bad = |b| BusFrame::Other { id: 0, len: 0, kind: OtherKind::BadPacket(b) };
        let allocation = frame(0x1837_E100, &AM32_ALLOCATION[10..]);
        let want = [bad(BadPacket::Short), bad(BadPacket::Crc), bad(BadPacket::Magic), bad(BadPacket::Length)];
        assert_eq!(kinds, [&want[..], &[BusFrame::Extended(allocation)]].concat());
        assert_eq!(rx.bad_packets(), 4);
    });
}

/// NodeStatus from pydronecan's node 42 reaches us with its ID and data, and our frame
/// reaches it: pydronecan's mcast driver (tests/python/mcast_peer.py) against ours.
#[test]
fn pydronecan_mcast_peer_and_our_bus_hear_each_other() {
    let Some(ns) = NetNs::new() else { return };
    let probe = ns.command("python3").args(["-c", "import dronecan"]).output();
    if !probe.is_ok_and(|o| o.status.success()) {
        skip("python3 with dronecan is missing (tools/test installs tools/py-requirements.txt into target/py-venv)");
        return;
    }
    let dir = TempDir::new("mcast-py");
    ns.run(|| {
        let bus = CanBus::open(BUS, false).expect("bus");
        // A NodeStatus from node 10: uptime 9, vendor code 0x0506, single frame, transfer 0.
        let ours = frame(0x1401_550A, &[9, 0, 0, 0, 0, 6, 5, 0xC0]);
        let expect = text(&ours);
        let log = dir.path().join("peer.out");
        let script = repo().join("tests/python/mcast_peer.py");
        let mut c = ns.command("python3");
        c.arg(script).args(["--uri", BUS, "--node-id", "42", "--expect", &expect, "--timeout", "30"]);
        c.stdout(File::create(&log).expect("log")).stderr(File::create(dir.path().join("peer.err")).expect("log"));
        let mut py = Killed(c.spawn().expect("python3 starts"));
        let peer_said = || {
            let err = std::fs::read_to_string(dir.path().join("peer.err")).unwrap_or_default();
            format!("{}\n{err}", std::fs::read_to_string(&log).unwrap_or_default())
        };
        let got = collect(&bus, Duration::from_secs(30), |g| extended(g).iter().any(|f| message_of(f).is_some()));
        let status =
            *extended(&got).first().unwrap_or_else(|| panic!("nothing from pydronecan in 30 s:\n{}", peer_said()));
        assert_eq!(message_of(&status), Some((NODE_STATUS, 42)), "{status}");
        let d = status.data();
        assert_eq!(
            (d.len(), d[5], d[6], d[7] & 0xC0),
            (8, 0x34, 0x12, 0xC0),
            "vendor code 0x1234, one frame: {status}"
        );
        let until = Instant::now() + Duration::from_secs(30);
        let exit = loop {
            if let Some(s) = py.0.try_wait().expect("wait") {
                break s;
            }
            assert!(Instant::now() < until, "pydronecan never got {expect}:\n{}", peer_said());
            bus.send(&ours).expect("send");
            std::thread::sleep(Duration::from_millis(100));
        };
        let out = peer_said();
        assert!(exit.success(), "{exit}:\n{out}");
        assert!(out.contains(&format!("got {expect}")), "{out}");
        assert!(out.lines().any(|l| l == format!("sent {}", text(&status))), "{status} is not a frame it sent:\n{out}");
    });
}

/// AM32's SITL, with a fresh EEPROM and no --node-id, asks for a node ID: anonymous Allocation
/// requests carrying the unique ID it derives from `--uid esc0`, with valid CRCs, on our bus.
#[test]
fn am32_sitl_asks_for_a_node_id_on_our_bus() {
    let Some(ns) = NetNs::new() else { return };
    let Some(elf) = am32::build() else { return };
    let dir = TempDir::new("mcast-am32");
    ns.run(|| {
        let bus = CanBus::open(BUS, false).expect("bus");
        let o = EscOptions { node_id: None, speedup: Some(AM32_SPEEDUP) };
        let mut esc = Am32Esc::start(&ns, &elf, dir.path(), 0, &o);
        // Its first request comes about 1 s of its own time after boot.
        let within = Duration::from_secs_f64(10.0 / AM32_SPEEDUP);
        let got = collect(&bus, within, |g| !extended(g).is_empty());
        let frames = extended(&got);
        assert!(!frames.is_empty(), "no frame from AM32 in {within:?}; its log:\n{}", esc.log());
        let uid = am32::unique_id("esc0");
        for f in &frames {
            let (id, d) = (f.id(), f.data());
            assert_eq!((id & 0x7F, id & 0x80), (0, 0), "anonymous message: {f}");
            assert_eq!((id >> 8) & 0x3, ALLOCATION, "Allocation's low data type bits: {f}");
            // First stage: node ID 0 (any), first_part_of_unique_id, its first 6 bytes, a tail.
            assert_eq!(d.len(), 8, "{f}");
            assert_eq!((d[0], &d[1..7], d[7] & 0xC0), (0x01, &uid[..6], 0xC0), "{f}");
        }
        // The only bad datagrams are its start-up self-test probes (4 bytes, no magic).
        for r in &got {
            if let BusFrame::Other { kind, .. } = r.frame {
                assert_eq!(kind, OtherKind::BadPacket(BadPacket::Short), "{:?}", r.frame);
            }
        }
        assert!(esc.running(), "AM32 exited; its log:\n{}", esc.log());
        assert!(esc.log().contains("SITL: CAN on mcast:0:lo"), "{}", esc.log());
    });
}

/// `bench esc-sim` on the SITL bus, through CanBus unchanged: its ESC's NodeStatus and Status.
#[test]
fn bench_esc_sim_runs_on_mcast() {
    let Some(ns) = NetNs::new() else { return };
    let dir = TempDir::new("mcast-esc-sim");
    ns.run(|| {
        let bus = CanBus::open(BUS, false).expect("bus");
        let mut c = ns.command(bench_exe());
        c.args(["esc-sim", "--iface", BUS, "--escs", "1", "--node-id-base", "20", "--status-hz", "20"]);
        let err = dir.path().join("esc-sim.err");
        c.stdout(Stdio::null()).stderr(File::create(&err).expect("log"));
        let _sim = Killed(c.spawn().expect("bench esc-sim starts"));
        let seen = |g: &[Received]| {
            let m: Vec<_> = extended(g).iter().filter_map(message_of).collect();
            m.contains(&(NODE_STATUS, 20)) && m.contains(&(ESC_STATUS, 20))
        };
        let got = collect(&bus, Duration::from_secs(20), seen);
        let log = std::fs::read_to_string(&err).unwrap_or_default();
        assert!(seen(&got), "no NodeStatus and esc Status from node 20: {:?}\n{log}", extended(&got));
    });
}
