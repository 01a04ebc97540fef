//! The process's view of its host: monotonic and CPU clocks, the stop signal, console
//! lines that survive a closed pipe, and how much memory may still be taken.

pub mod cache;
pub mod clock;
pub mod console;
pub mod log;
pub mod memory;
pub mod signal;
