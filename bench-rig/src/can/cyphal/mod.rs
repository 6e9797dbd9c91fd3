//! Cyphal/UDRAL on the ESC bus (`[can] protocol = "cyphal"`): the link's side of it
//! ([`side::CyphalSide`]); the codec is the `cyphal` crate.

pub mod side;

pub use side::CyphalSide;
