//! A weights file: its safetensors header and tensors, the network configuration in its
//! metadata and the checks a pre-start reads it with (no network is built: the ranges allow
//! legitimately large ones).
#![no_main]

use eatr_policy::net::file::WeightsFile;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let path = std::path::Path::new("fuzz.safetensors");
    let _ =
        WeightsFile::read_network_from(path, &mut std::io::Cursor::new(bytes), bytes.len() as u64);
    if let Ok(file) = WeightsFile::from_bytes(path, bytes, &candle_core::Device::Cpu) {
        if let Some(network) = &file.network {
            let _ = network.problems();
        }
    }
});
