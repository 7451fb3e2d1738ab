//! Any bytes as a checkpoint give its weights, how its run ended and its validation
//! state, or an error naming the file: never a panic or an allocation the file does not
//! back.
#![no_main]

use candle_core::{DType, Device};
use libfuzzer_sys::fuzz_target;
use suffice::solver::checkpoint::{self, Fingerprint};

mod common;

fuzz_target!(|data: &[u8]| {
    let path = common::scratch("checkpoint").join("checkpoint.safetensors");
    if std::fs::write(&path, data).is_err() {
        return;
    }
    let varmap = candle_nn::VarMap::new();
    let vb = candle_nn::VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let _ = vb.get((2, 3), "net.l0.weight");
    let _ = checkpoint::load_weights(&path, &varmap, &Fingerprint::new());
    let _ = checkpoint::stored_end(&path, &Fingerprint::new());
});
