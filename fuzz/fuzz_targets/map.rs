//! Any text given to the driving simulator's map loader gives a town or an
//! error, never a panic. Valid UTF-8 is parsed as it is; other bytes drive a
//! small generator of well-formed lines (nodes, straight and curved roads,
//! lights, phases) with hostile numbers, so the fuzzer reaches the geometric
//! checks of curved roads, skewed junctions and traffic lights quickly.
#![no_main]

use libfuzzer_sys::fuzz_target;

fn generated(data: &[u8]) -> String {
    let mut text = String::from("name fuzz\n");
    let num = |b: u8| -> String {
        match b % 8 {
            0 => "nan".into(),
            1 => "-1e308".into(),
            2 => format!("{}", f64::from(b) * 7.3 - 900.0),
            _ => format!("{}", (u32::from(b) * 37) % 600),
        }
    };
    for chunk in data.chunks(6) {
        let b = |i: usize| chunk.get(i).copied().unwrap_or(0);
        let id = |i: usize| format!("n{}", b(i) % 12);
        let line = match b(0) % 6 {
            0 | 1 => format!("node {} {} {}", id(1), num(b(2)), num(b(3))),
            2 => format!("road {} {}", id(1), id(2)),
            3 => format!(
                "curve {} {} {} {} {} {} {}",
                id(1),
                id(2),
                num(b(3)),
                num(b(4)),
                num(b(5)),
                num(b(3) ^ b(4)),
                num(b(5) ^ b(1))
            ),
            4 => format!("light {} {} {}", id(1), num(b(2)), num(b(3))),
            _ => format!("phase {} {} {} {}", id(1), id(2), num(b(3)), num(b(4))),
        };
        text.push_str(&line);
        text.push('\n');
    }
    text
}

fuzz_target!(|data: &[u8]| {
    let text = match std::str::from_utf8(data) {
        Ok(text) => text.to_string(),
        Err(_) => generated(data),
    };
    let _ = uail::drive::Town::parse(&text, "fuzz.map");
});
