//! Which vector instructions the kernels may use, detected once per process, and
//! [`multiversioned!`](crate::multiversioned) to compile one portable kernel body for
//! each level.
//!
//! Every kernel body is written with fixed-width lanes and no fused multiply-add (Rust
//! never contracts `a * b + c`), so each level computes the same bits: the choice only
//! changes speed, never results.

use std::sync::OnceLock;

/// The vector instructions of this CPU that the kernels use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    /// AVX-512F with AVX2 and FMA.
    Avx512,
    /// AVX2 with FMA.
    Avx2,
    /// Whatever the compilation target guarantees.
    Portable,
}

impl Level {
    /// The name printed beside benchmark figures.
    pub fn name(self) -> &'static str {
        match self {
            Self::Avx512 => "avx512f+fma",
            Self::Avx2 => "avx2+fma",
            Self::Portable => "portable",
        }
    }
}

/// This CPU's level, detected on the first call.
pub fn level() -> Level {
    static DETECTED: OnceLock<Level> = OnceLock::new();
    *DETECTED.get_or_init(detect)
}

#[cfg(target_arch = "x86_64")]
fn detect() -> Level {
    let avx2 = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
    if avx2 && is_x86_feature_detected!("avx512f") {
        Level::Avx512
    } else if avx2 {
        Level::Avx2
    } else {
        Level::Portable
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn detect() -> Level {
    Level::Portable
}

/// Defines `fn $name(args) -> R` that runs `$body(args)` compiled for the CPU's
/// [`level`]: `$body` must be `#[inline(always)]` so that each copy is compiled with that
/// level's instructions.
#[macro_export]
macro_rules! multiversioned {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident : $ty:ty),* $(,)?) $(-> $ret:ty)? => $body:path) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                fn avx512($($arg: $ty),*) $(-> $ret)? {
                    $body($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn avx2($($arg: $ty),*) $(-> $ret)? {
                    $body($($arg),*)
                }
                match $crate::simd::level() {
                    // SAFETY: the CPU has these features (detected at run time), the
                    // only requirement of a `target_feature` function.
                    $crate::simd::Level::Avx512 => return unsafe { avx512($($arg),*) },
                    // SAFETY: as above.
                    $crate::simd::Level::Avx2 => return unsafe { avx2($($arg),*) },
                    $crate::simd::Level::Portable => {}
                }
            }
            $body($($arg),*)
        }
    };
}
