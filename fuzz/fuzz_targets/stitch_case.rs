//! An `eatrctl stitch` case: JSON, range-checked, run through the executor's own stitcher and
//! safety chain.
#![no_main]

use eatr_executor::case::StitchCase;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    if let Ok(case) = serde_json::from_slice::<StitchCase>(bytes) {
        if let Ok(outcome) = case.run() {
            let _ = serde_json::to_string(&outcome);
        }
    }
});
