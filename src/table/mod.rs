//! The Anorad linear table: protocol, simulated controller, serial driver.

pub mod protocol;
pub mod sim;
pub mod units;
