//! A `candump -L` log as `eatrctl can-decode` reads it: bytes, line by line, decoded with the
//! built-in config's bus layout into JSON objects.
#![no_main]

use eatr_drivers::can::candump::{decode_log, Decoder};
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;

fn decoder() -> &'static Decoder {
    static DECODER: OnceLock<Decoder> = OnceLock::new();
    DECODER.get_or_init(|| {
        let config = eatr_rt_config::Config::load(None).expect("built-in config");
        Decoder::new(&config, &[]).expect("decoder")
    })
}

fuzz_target!(|bytes: &[u8]| {
    let mut log = std::io::Cursor::new(bytes);
    let _ = decode_log(decoder(), &mut log, &mut std::io::sink());
});
