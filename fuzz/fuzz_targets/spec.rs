//! Any bytes given to the spec loader give a spec or an error, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use suffice::spec::{Experiment, Registry};

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(exp) = Experiment::parse(text, std::path::Path::new("fuzz.toml"), &Registry::default()) {
            let _ = exp.to_toml();
        }
    }
});
