//! The ranges of the tools' numeric arguments, checked in one place when they are parsed (as
//! clap value parsers): a value outside its range is refused with the range before anything
//! runs — a timeout that would wait for ever, a rate whose period wraps a timer, a count of
//! steps that never ends.
//!
//! ```
//! assert_eq!(eatr_tools::args::duration_s("2.5"), Ok(2.5));
//! assert!(eatr_tools::args::duration_s("1e300").unwrap_err().contains("at most 86400 s"));
//! ```

/// A day, s: the longest wait or run any argument asks for.
pub const DAY_S: f64 = 86_400.0;
/// Longest wait for an answer, ms (`--timeout-ms`).
pub const MAX_TIMEOUT_MS: u64 = 600_000;

fn finite(text: &str) -> Result<f64, String> {
    let value: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("{text:?} is not a number"))?;
    if value.is_finite() {
        Ok(value)
    } else {
        Err(format!("{text} is not a finite number"))
    }
}

fn within(text: &str, lo: f64, lo_open: bool, hi: f64, unit: &str) -> Result<f64, String> {
    let value = finite(text)?;
    let low_ok = if lo_open { value > lo } else { value >= lo };
    if low_ok && value <= hi {
        Ok(value)
    } else {
        let unit = if unit.is_empty() {
            String::new()
        } else {
            format!(" {unit}")
        };
        if lo_open {
            Err(format!(
                "must be more than {lo} and at most {hi}{unit}, got {text}"
            ))
        } else {
            Err(format!("must be in {lo}..={hi}{unit}, got {text}"))
        }
    }
}

/// A duration, s: more than 0, at most a day (`--duration`, `--timeout-s`).
pub fn duration_s(text: &str) -> Result<f64, String> {
    within(text, 0.0, true, DAY_S, "s")
}

/// A delay, s: 0 to a day (`--settle-s`, `--dwell-s`, `--time-s`).
pub fn delay_s(text: &str) -> Result<f64, String> {
    within(text, 0.0, false, DAY_S, "s")
}

/// A simulated compute time, ms: 0 to a minute (`--latency-ms`).
pub fn latency_ms(text: &str) -> Result<f64, String> {
    within(text, 0.0, false, 60_000.0, "ms")
}

/// A rate, Hz: 0 (no thinning) to 100 kHz (`--camera-rate-hz`).
pub fn rate_hz(text: &str) -> Result<f64, String> {
    within(text, 0.0, false, 100_000.0, "Hz")
}

/// How old an input may be and still count as fresh, ms: more than 0, at most 10 s
/// (`dataset build --max-view-age-ms`).
pub fn age_ms(text: &str) -> Result<f64, String> {
    within(text, 0.0, true, 10_000.0, "ms")
}

/// A probability: 0 to 1 (`--drop`, `--corrupt`).
pub fn probability(text: &str) -> Result<f64, String> {
    within(text, 0.0, false, 1.0, "")
}

/// A joint angle given on the command line, rad: within ±100 (no joint turns further).
pub fn angle_rad(text: &str) -> Result<f64, String> {
    within(text, -100.0, false, 100.0, "rad")
}

/// A wait for an answer, ms: 1 to 10 minutes (`--timeout-ms`).
pub fn timeout_ms(text: &str) -> Result<u64, String> {
    let value: u64 = text
        .trim()
        .parse()
        .map_err(|_| format!("{text:?} is not a whole number of ms"))?;
    if (1..=MAX_TIMEOUT_MS).contains(&value) {
        Ok(value)
    } else {
        Err(format!("must be in 1..={MAX_TIMEOUT_MS} ms, got {value}"))
    }
}

/// A count in `lo..=hi` (`--steps`, `--warmup`, `--max-tokens`).
fn count(text: &str, lo: usize, hi: usize) -> Result<usize, String> {
    let value: usize = text
        .trim()
        .parse()
        .map_err(|_| format!("{text:?} is not a whole number"))?;
    if (lo..=hi).contains(&value) {
        Ok(value)
    } else {
        Err(format!("must be in {lo}..={hi}, got {value}"))
    }
}

/// Policy steps timed by a bench: 1 to a million.
pub fn steps(text: &str) -> Result<usize, String> {
    count(text, 1, 1_000_000)
}

/// Warm-up steps: 0 to a hundred thousand.
pub fn warmup_steps(text: &str) -> Result<usize, String> {
    count(text, 0, 100_000)
}

/// Text tokens an encoder may take: 2 ([CLS] and [SEP]) to 512.
pub fn max_tokens(text: &str) -> Result<usize, String> {
    count(text, 2, 512)
}

/// Demonstration episodes one `eatrctl demo` records: 1 to a hundred thousand.
pub fn episodes(text: &str) -> Result<usize, String> {
    count(text, 1, 100_000)
}

/// Trials of one `eatrctl sim eval`: 1 to ten thousand (`eatr_sim::eval::MAX_TRIALS`).
pub fn trials(text: &str) -> Result<usize, String> {
    count(text, 1, 10_000)
}

/// A period in runs (`demo --occluded-every`): 0 (never) to a hundred thousand.
pub fn every_runs(text: &str) -> Result<usize, String> {
    count(text, 0, 100_000)
}

/// Parallel jobs (`--jobs`): 1 to 64.
pub fn jobs(text: &str) -> Result<usize, String> {
    count(text, 1, 64)
}

/// Training steps of one run: 1 to a hundred million.
pub fn train_steps(text: &str) -> Result<usize, String> {
    count(text, 1, 100_000_000)
}

/// Samples per training batch: 1 to 4096.
pub fn batch(text: &str) -> Result<usize, String> {
    count(text, 1, 4096)
}

/// A step interval (logging, checkpoints): 1 to a hundred million.
pub fn every_steps(text: &str) -> Result<usize, String> {
    count(text, 1, 100_000_000)
}

/// A learning rate: more than 0, at most 1.
pub fn learning_rate(text: &str) -> Result<f64, String> {
    within(text, 0.0, true, 1.0, "")
}

/// A memory budget, GiB: more than 0, at most 1024.
pub fn memory_gib(text: &str) -> Result<f64, String> {
    within(text, 0.0, true, 1024.0, "GiB")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_range_refuses_what_a_loop_cannot_run_and_names_itself() {
        assert_eq!(duration_s("30"), Ok(30.0));
        for bad in ["0", "-1", "1e300", "inf", "NaN", "soon"] {
            assert!(duration_s(bad).is_err(), "{bad}");
        }
        assert_eq!(
            duration_s("0").unwrap_err(),
            "must be more than 0 and at most 86400 s, got 0"
        );
        assert_eq!(delay_s("0"), Ok(0.0));
        assert!(
            rate_hz("1e-300").is_ok(),
            "a tiny rate is a long period, not a wrap"
        );
        assert!(rate_hz("1e300").is_err());
        assert!(probability("1.5").unwrap_err().contains("0..=1"));
        assert!(age_ms("0").unwrap_err().contains("more than 0"));
        assert_eq!(age_ms("300"), Ok(300.0));
        assert!(angle_rad("1e39").is_err());
        assert_eq!(timeout_ms("1000"), Ok(1000));
        assert!(timeout_ms("0").is_err());
        assert!(timeout_ms("18446744073709551615")
            .unwrap_err()
            .contains("1..=600000 ms"));
        assert!(steps("0").is_err() && steps("100000000000").is_err());
        assert_eq!(warmup_steps("0"), Ok(0));
        assert!(max_tokens("1").is_err());
    }
}
