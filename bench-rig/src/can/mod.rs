//! The bench's CAN side: the DroneCAN codec, SocketCAN and SITL-bus (`mcast:N`) I/O, the
//! `can-bridge` role with its safety interlocks, the virtual ESCs of `esc-sim`, `bench esc-test`
//! and `bench can decode`; the thrust stand's load cell (`loadcell`) and its simulator
//! `bench load-cell-sim`.

pub mod bridge;
pub mod cyphal;
pub mod decode;
pub mod esc_sim;
pub mod esc_test;
pub mod interlock;
pub mod io;
pub mod link;
pub mod loadcell;
pub mod loadcell_sim;
pub mod mcast;
pub mod node;
