//! Benchmarks run by `learner bench`: the kernels in isolation, and the shared inputs the
//! criterion benches of `dqn-benches` time as well.

pub mod copy;
pub mod fixtures;
pub mod kernels;
pub mod peak;
