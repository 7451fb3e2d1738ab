//! Any bytes given to the CSV and safetensors loaders give a data set or an error.
#![no_main]

use libfuzzer_sys::fuzz_target;
use suffice::data::{Columns, Dataset};

fuzz_target!(|data: &[u8]| {
    let _ = Dataset::parse_safetensors(data, "fuzz.st");
    if let Ok(text) = std::str::from_utf8(data) {
        let cols = Columns::new(["s0", "s1"], ["a0"], ["f0"]);
        if let Ok(d) = Dataset::parse_csv(text, &cols, "fuzz.csv") {
            let _ = Dataset::parse_safetensors(&d.to_safetensors(&Default::default()).unwrap_or_default(), "again");
        }
    }
});
