//! A task file for the sequencer.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    if let Ok(text) = std::str::from_utf8(bytes) {
        let _ = eatr_rt_config::task::TaskFile::from_toml_str(text, "fuzz.toml");
    }
});
