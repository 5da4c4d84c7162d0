//! A config file: parsed and validated as `eatrd check-config` does, and the executor's
//! parameters made from one that passes.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let Ok(text) = std::str::from_utf8(bytes) else {
        return;
    };
    if let Ok(config) = eatr_rt_config::Config::from_toml_str(text, "fuzz.toml") {
        let params = eatr_executor::ExecutorParams::from_config(&config);
        let _ = eatr_executor::ExecutorCore::new(&params);
    }
});
