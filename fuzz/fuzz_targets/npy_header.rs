//! Any bytes given to the `.npy` header parser give a header or an error,
//! never a panic; a parsed header's element count never overflows silently.
#![no_main]

use libfuzzer_sys::fuzz_target;
use uail::dataset::parse_npy_header;

fuzz_target!(|data: &[u8]| {
    if let Ok(header) = parse_npy_header(data) {
        assert!(header.data_offset <= data.len());
        let _ = header.elements();
    }
});
