//! Cyphal/UDRAL on the ESC bus (`[can] protocol = "cyphal"`): the link's side of it
//! ([`side::CyphalSide`]); the codec is the `cyphal` crate.

pub mod decode;
pub mod node_bus;
pub mod side;
pub mod tools;

pub use side::CyphalSide;
