//! Any bytes given to the model loader give a model or an error, never a
//! panic or an abort: the header's JSON (architecture, input shape,
//! normaliser, action setting, parameter length and checksum) is checked
//! before anything is sized from it.
#![no_main]

use libfuzzer_sys::fuzz_target;
use uail::policy::network::NetworkPolicy;

fuzz_target!(|data: &[u8]| {
    // As a whole file, and as a header line after the magic line (so the
    // fuzzer spends its time on the JSON rather than on the first line).
    let _ = NetworkPolicy::from_model_bytes(data);
    let mut file = b"uail-model 2\n".to_vec();
    file.extend_from_slice(data);
    let _ = NetworkPolicy::from_model_bytes(&file);
});
