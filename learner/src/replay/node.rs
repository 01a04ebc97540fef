//! The node the sum and min trees are made of, and that their descent reads.

/// Children per node: one 64-byte cache line of f64.
pub const FANOUT: usize = 8;

/// One node's children, aligned to the cache line they fill.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(64))]
pub struct Node(pub [f64; FANOUT]);
