//! Any text given to the driving simulator's map loader gives a town or an
//! error, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = uail::drive::Town::parse(text, "fuzz.map");
    }
});
