//! Any bytes as the `metrics.csv` a resumed run reads back give its rows up to a step or
//! an error: never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use suffice::solver::CsvLog;

mod common;

fuzz_target!(|data: &[u8]| {
    let path = common::scratch("log").join("metrics.csv");
    if std::fs::write(&path, data).is_ok() {
        let _ = CsvLog::new(&path).resume_from(7);
    }
});
