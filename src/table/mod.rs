//! The Anorad linear table: protocol, simulated controller, serial driver.

pub mod clock;
pub mod connect;
pub mod driver;
pub mod link;
pub mod protocol;
pub mod server;
pub mod sim;
pub mod transport;
pub mod units;
