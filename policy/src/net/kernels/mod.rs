//! The network's hand-written CPU kernels and the one place that decides which of them run.
//!
//! - [`linear`]: `act(x W^T + b)` on weights packed once, at load, into column panels.
//! - [`attention`]: multi-head attention in one pass per head on merged Q/K/V layouts, with
//!   a backward pass (`attention_backward.rs`) that recomputes the weights per query block.
//! - [`linear_train`]: the same product for trainable weights, as one differentiable node.
//! - [`elementwise`]: GELU, softmax, LayerNorm and depthwise convolution that the compiler
//!   vectorises (candle's CPU versions call libm per element).
//!
//! Each kernel has one file per instruction set (`*_avx512.rs`, `*_avx2.rs`, `*_neon.rs`)
//! behind the ISA-neutral packing, shape checks and thread split of its module.
//!
//! Which path runs is [`selected`]: [`KERNELS_ENV`] = `auto` (the default: the widest the
//! CPU has: AVX-512 → AVX2+FMA → candle on x86-64, NEON on aarch64), `candle` (candle's own
//! matmul and attention everywhere, to rule the kernels out when chasing a numerical
//! difference), or one ISA by name (`avx512`, `avx2`, `neon`). Forcing a path this CPU
//! cannot run, or any other value, is an error ([`KernelsError`]), never a silent fallback:
//! whoever set the variable meant to measure or debug that path.

pub mod attention;
pub mod elementwise;
pub mod linear;
pub mod linear_train;

#[cfg(target_arch = "x86_64")]
mod attention_avx2;
#[cfg(target_arch = "x86_64")]
mod attention_avx512;
mod attention_backward;
#[cfg(target_arch = "aarch64")]
mod attention_neon;
#[cfg(target_arch = "x86_64")]
mod linear_avx2;
#[cfg(target_arch = "x86_64")]
mod linear_avx512;
#[cfg(target_arch = "aarch64")]
mod linear_neon;

/// Selects the CPU kernels: `auto`, `candle`, `avx512`, `avx2` or `neon`.
pub const KERNELS_ENV: &str = "EATR_POLICY_KERNELS";

/// A set of kernels the network can run on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum KernelPath {
    /// AVX-512F (x86-64): 16-lane kernels with masked tails.
    Avx512,
    /// AVX2 + FMA (x86-64): 8-lane kernels.
    Avx2,
    /// NEON (aarch64, always present there): 4-lane kernels.
    Neon,
    /// candle's own matmul and attention (any CPU, any device).
    Candle,
}

impl KernelPath {
    /// Every path, widest first (the order `auto` tries them in).
    pub const ALL: [KernelPath; 4] = [
        KernelPath::Avx512,
        KernelPath::Avx2,
        KernelPath::Neon,
        KernelPath::Candle,
    ];

    /// The name [`KERNELS_ENV`] takes and logs show.
    pub fn name(self) -> &'static str {
        match self {
            KernelPath::Avx512 => "avx512",
            KernelPath::Avx2 => "avx2",
            KernelPath::Neon => "neon",
            KernelPath::Candle => "candle",
        }
    }

    /// Whether this CPU can run the path (checked at run time: the x86-64 build targets
    /// plain x86-64, so one binary serves machines with and without AVX2 or AVX-512).
    pub fn runs_here(self) -> bool {
        match self {
            KernelPath::Candle => true,
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx2 => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            // NEON is part of the aarch64 baseline (the Rust target enables it).
            #[cfg(target_arch = "aarch64")]
            KernelPath::Neon => std::arch::is_aarch64_feature_detected!("neon"),
            #[allow(unreachable_patterns)]
            _ => false,
        }
    }

    /// The widest hand-written path this CPU runs, else candle: what `auto` means.
    pub fn best_here() -> KernelPath {
        Self::ALL
            .into_iter()
            .find(|p| p.runs_here())
            .unwrap_or(KernelPath::Candle)
    }

    /// Every path this CPU can run, widest first (the parity test and the kernels' unit
    /// tests cover each of them).
    pub fn runnable_here() -> Vec<KernelPath> {
        Self::ALL.into_iter().filter(|p| p.runs_here()).collect()
    }
}

impl std::fmt::Display for KernelPath {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// [`KERNELS_ENV`] asked for something this process cannot do.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KernelsError {
    #[error("{KERNELS_ENV}={value:?} is not one of auto, candle, avx512, avx2, neon")]
    Unknown { value: String },
    #[error(
        "{KERNELS_ENV}={path}: this CPU cannot run the {path} kernels (it can run: {runnable})"
    )]
    Unsupported {
        path: KernelPath,
        /// The paths it can run, comma-separated.
        runnable: String,
    },
}

/// The path a value of [`KERNELS_ENV`] asks for on this CPU (`None` or empty: `auto`).
pub fn parse(value: Option<&str>) -> Result<KernelPath, KernelsError> {
    let value = value.map(str::trim).unwrap_or("");
    if value.is_empty() || value == "auto" {
        return Ok(KernelPath::best_here());
    }
    let Some(path) = KernelPath::ALL.into_iter().find(|p| p.name() == value) else {
        return Err(KernelsError::Unknown {
            value: value.to_string(),
        });
    };
    if !path.runs_here() {
        let runnable: Vec<&str> = KernelPath::runnable_here()
            .into_iter()
            .map(KernelPath::name)
            .collect();
        return Err(KernelsError::Unsupported {
            path,
            runnable: runnable.join(", "),
        });
    }
    Ok(path)
}

/// The kernels of this process: [`KERNELS_ENV`] read and checked once, at first use (every
/// loader calls this, so a bad value fails the load that first meets it, with this error).
pub fn selected() -> Result<KernelPath, KernelsError> {
    static CHOICE: std::sync::OnceLock<Result<KernelPath, KernelsError>> =
        std::sync::OnceLock::new();
    CHOICE
        .get_or_init(|| {
            let value = std::env::var(KERNELS_ENV);
            match &value {
                Ok(v) => parse(Some(v)),
                Err(std::env::VarError::NotPresent) => parse(None),
                Err(std::env::VarError::NotUnicode(raw)) => Err(KernelsError::Unknown {
                    value: raw.to_string_lossy().into_owned(),
                }),
            }
        })
        .clone()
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

/// The hand-written paths this CPU runs (the kernels' unit tests run each).
#[cfg(test)]
pub(crate) fn simd_paths_here() -> Vec<KernelPath> {
    KernelPath::runnable_here()
        .into_iter()
        .filter(|p| *p != KernelPath::Candle)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_and_empty_pick_the_widest_path_here() {
        assert_eq!(parse(None), Ok(KernelPath::best_here()));
        assert_eq!(parse(Some("")), Ok(KernelPath::best_here()));
        assert_eq!(parse(Some("auto")), Ok(KernelPath::best_here()));
        assert_eq!(parse(Some("candle")), Ok(KernelPath::Candle));
        let best = KernelPath::best_here();
        assert!(best.runs_here());
        #[cfg(target_arch = "aarch64")]
        assert_eq!(best, KernelPath::Neon);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            assert_ne!(best, KernelPath::Candle);
        }
    }

    #[test]
    fn an_unknown_value_is_an_error_naming_it() {
        let err = parse(Some("avx3")).unwrap_err();
        assert_eq!(
            err,
            KernelsError::Unknown {
                value: "avx3".into()
            }
        );
        assert!(
            err.to_string().contains("EATR_POLICY_KERNELS=\"avx3\""),
            "{err}"
        );
        assert!(parse(Some("AVX2")).is_err(), "names are lower case");
    }

    #[test]
    fn forcing_a_path_this_cpu_lacks_is_an_error_naming_what_runs() {
        for path in KernelPath::ALL {
            match parse(Some(path.name())) {
                Ok(p) => assert!(p == path && path.runs_here()),
                Err(err) => {
                    assert!(!path.runs_here());
                    let text = err.to_string();
                    assert!(
                        text.contains("cannot run") && text.contains("candle"),
                        "{text}"
                    );
                }
            }
        }
        // One ISA is always foreign: NEON on x86-64, AVX-512/AVX2 on aarch64.
        #[cfg(target_arch = "x86_64")]
        assert!(matches!(
            parse(Some("neon")),
            Err(KernelsError::Unsupported { .. })
        ));
        #[cfg(target_arch = "aarch64")]
        assert!(matches!(
            parse(Some("avx2")),
            Err(KernelsError::Unsupported { .. })
        ));
    }
}
