//! What the hand-written CPU kernels ([`super::packed_linear`], [`super::attention`]) share:
//! the run-time AVX-512 check and the lane masks for partial vectors.

/// Selects the CPU kernels: `auto` (the default: AVX-512 kernels where the CPU has them) or
/// `candle` (candle's own ops everywhere — to rule the kernels out when chasing a numerical
/// difference; slower).
pub const KERNELS_ENV: &str = "EATR_POLICY_KERNELS";

/// Whether the AVX-512 kernels run: the CPU has AVX-512F (checked at run time: the build
/// targets plain x86-64, so one binary serves machines with and without it) and
/// [`KERNELS_ENV`] does not say `candle`. Decided once per process.
pub fn avx512_available() -> bool {
    static CHOICE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *CHOICE.get_or_init(|| {
        let requested = std::env::var(KERNELS_ENV).unwrap_or_default();
        match requested.as_str() {
            "" | "auto" => cpu_has_avx512(),
            "candle" => false,
            other => {
                eprintln!("{KERNELS_ENV}={other:?} is neither `auto` nor `candle`; using `auto`");
                cpu_has_avx512()
            }
        }
    })
}

/// Which kernels [`avx512_available`] chose, for logs and status.
pub fn kernels_name() -> &'static str {
    if avx512_available() {
        "avx512"
    } else {
        "candle"
    }
}

fn cpu_has_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// f32 lanes of an AVX-512 register.
#[cfg(target_arch = "x86_64")]
pub(crate) const LANES: usize = 16;

/// The mask of the first `valid` lanes (all 16 when `valid >= 16`).
#[cfg(target_arch = "x86_64")]
pub(crate) fn lane_mask(valid: usize) -> std::arch::x86_64::__mmask16 {
    if valid >= LANES {
        0xffff
    } else {
        ((1u32 << valid) - 1) as std::arch::x86_64::__mmask16
    }
}

/// `max |a - b|` over every element (unit tests of the kernels against candle).
#[cfg(test)]
pub(crate) fn max_abs_diff(a: &candle_core::Tensor, b: &candle_core::Tensor) -> f32 {
    (a - b)
        .and_then(|d| d.abs())
        .and_then(|d| d.flatten_all())
        .and_then(|d| d.max(0))
        .and_then(|d| d.to_scalar::<f32>())
        .expect("two tensors of one shape")
}
