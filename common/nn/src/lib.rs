//! The Q-network both processes run: its PyTorch-layout parameter vector, the forward
//! pass, and the SIMD kernels (one per instruction-set level) the trainer's passes use.

pub mod kernels;
pub mod linalg;
pub mod qnet;
pub mod simd;

pub use qnet::{Activations, Head, LayerLayout, NetError, NetShape, QNetwork};
