//! The std shell around `teleop-core`: command-line tools, I/O formats and (in later
//! modules) the simulation, the UR interface and the tracker link. The shell never does
//! optimization math; it moves typed values between the outside world and the core.
#![warn(missing_docs)]

pub mod cli;
pub mod live;
pub mod log_csv;
pub mod numbers;
pub mod pacing;
pub mod plot;
pub mod qp_format;
pub mod qp_gen;
pub mod qp_run;
pub mod rt;
pub mod scenario;
pub mod sim;
pub mod sweep;
