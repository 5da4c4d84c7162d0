//! The parts of `eatrctl` other crates use: the ranges of the tools' numeric arguments, the
//! `candump` log decoder (the fuzz targets drive it as `eatrctl can-decode` does), and the
//! report macros [`say!`], [`say_raw!`] and [`esay!`] every tool of this crate prints with.

pub mod args;

/// `println!` for the tools' reports. A reader that went away (`eatrctl status | head -1`, a
/// closed terminal, a stopped `ssh`) gets no more lines, and the tool goes on with what it was
/// doing instead of panicking: a recording is finished and closed, a monitor keeps judging.
#[macro_export]
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout().lock(), $($arg)*);
    }};
}

/// [`say!`] without the line end (`print!`).
#[macro_export]
macro_rules! say_raw {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let mut out = std::io::stdout().lock();
        let _ = write!(out, $($arg)*).and_then(|()| out.flush());
    }};
}

/// [`say!`] for standard error (`eprintln!`).
#[macro_export]
macro_rules! esay {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr().lock(), $($arg)*);
    }};
}
