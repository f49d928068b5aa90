//! The teleop application on top of the core and the UR and tracker crates: the command
//! line (`cli`), the closed-loop simulation (`sim`, `sweep`), the live loop (`live`), the
//! scenarios, logs, plots and QP files. It never does optimization maths; it moves typed
//! values between the outside world and the core.
#![warn(missing_docs)]

pub mod cli;
pub mod interrupt;
pub mod live;
pub mod log_csv;
pub mod numbers;
pub mod pacing;
pub mod plot;
pub mod qp_format;
pub mod qp_gen;
pub mod qp_run;
#[cfg(feature = "ros2")]
pub mod ros2;
pub mod rt;
pub mod scenario;
pub mod session_report;
pub mod sim;
pub mod sweep;
pub mod tracker_arm;
pub mod view;
