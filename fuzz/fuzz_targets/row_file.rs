//! Any bytes as an in-place row file (the safetensors file a run reads a block at a time)
//! give rows or an error: never a panic or an allocation the file does not back.
#![no_main]

use libfuzzer_sys::fuzz_target;
use suffice::data::RowFile;

mod common;

fuzz_target!(|data: &[u8]| {
    let path = common::scratch("row_file").join("rows.safetensors");
    if std::fs::write(&path, data).is_ok() {
        if let Ok(file) = RowFile::open(&path) {
            let _ = file.head(4);
            let _ = file.load();
        }
    }
});
