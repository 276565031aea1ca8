//! The header of a `.npy` array, read before the array itself.
//!
//! An `.npy` file starts with `\x93NUMPY`, a version, a header length and a
//! Python dict literal such as `{'descr': '<f4', 'fortran_order': False,
//! 'shape': (200, 3), }`. The episode reader parses it first and checks the
//! dtype and shape against the manifest, so a header claiming a huge shape is
//! an error before anything is allocated for it.

/// Longest header accepted (numpy writes a few hundred bytes).
pub const MAX_HEADER_BYTES: usize = 64 * 1024;

/// Most dimensions accepted.
const MAX_DIMS: usize = 32;

/// What an `.npy` header declares.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NpyHeader {
    /// The dtype, e.g. `<f4`.
    pub descr: String,
    /// Whether the data are in Fortran (column-major) order.
    pub fortran_order: bool,
    /// The shape.
    pub shape: Vec<u64>,
    /// Where the data start, from the beginning of the file.
    pub data_offset: usize,
}

impl NpyHeader {
    /// Number of elements, `None` on overflow.
    pub fn elements(&self) -> Option<u64> {
        self.shape.iter().try_fold(1u64, |n, &d| n.checked_mul(d))
    }
}

/// Parses the header at the start of `bytes` (the whole file, or at least
/// its first `MAX_HEADER_BYTES` + 12 bytes); the error says what is wrong.
pub fn parse_npy_header(bytes: &[u8]) -> Result<NpyHeader, String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not an .npy array (bad magic)".into());
    }
    let major = bytes[6];
    let (len, start) = match major {
        1 => (usize::from(u16::from_le_bytes([bytes[8], bytes[9]])), 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err("truncated .npy header".into());
            }
            let len = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
            (usize::try_from(len).unwrap_or(usize::MAX), 12)
        }
        other => return Err(format!(".npy version {other} is not supported")),
    };
    if len > MAX_HEADER_BYTES {
        return Err(format!(
            ".npy header of {len} bytes is longer than the {MAX_HEADER_BYTES} allowed"
        ));
    }
    let end = start + len;
    let text = bytes
        .get(start..end)
        .ok_or_else(|| format!(".npy header claims {len} bytes but the data end first"))?;
    let text = std::str::from_utf8(text).map_err(|_| ".npy header is not text".to_string())?;
    let descr = string_value(text, "descr")?;
    let fortran_order = match raw_value(text, "fortran_order")? {
        v if v.starts_with("False") => false,
        v if v.starts_with("True") => true,
        _ => return Err("`fortran_order` in the .npy header is not True or False".into()),
    };
    let shape = shape_value(text)?;
    Ok(NpyHeader {
        descr,
        fortran_order,
        shape,
        data_offset: end,
    })
}

/// The text right after `'key':` (spaces skipped).
fn raw_value<'a>(text: &'a str, key: &str) -> Result<&'a str, String> {
    for quote in ['\'', '"'] {
        let pattern = format!("{quote}{key}{quote}");
        if let Some(at) = text.find(&pattern) {
            let rest = text[at + pattern.len()..].trim_start();
            let rest = rest
                .strip_prefix(':')
                .ok_or_else(|| format!("`{key}` in the .npy header has no value"))?;
            return Ok(rest.trim_start());
        }
    }
    Err(format!("the .npy header has no `{key}`"))
}

fn string_value(text: &str, key: &str) -> Result<String, String> {
    let rest = raw_value(text, key)?;
    let quote = rest
        .chars()
        .next()
        .filter(|c| *c == '\'' || *c == '"')
        .ok_or_else(|| format!("`{key}` in the .npy header is not a string"))?;
    let body = &rest[1..];
    let close = body
        .find(quote)
        .ok_or_else(|| format!("`{key}` in the .npy header is not closed"))?;
    Ok(body[..close].to_string())
}

fn shape_value(text: &str) -> Result<Vec<u64>, String> {
    let rest = raw_value(text, "shape")?;
    let body = rest
        .strip_prefix('(')
        .ok_or("`shape` in the .npy header is not a tuple")?;
    let close = body
        .find(')')
        .ok_or("`shape` in the .npy header is not closed")?;
    let mut shape = Vec::new();
    for part in body[..close].split(',') {
        let part = part.trim();
        if part.is_empty() {
            continue;
        }
        let dim: u64 = part
            .parse()
            .map_err(|_| format!("`shape` entry `{part}` in the .npy header is not a size"))?;
        shape.push(dim);
        if shape.len() > MAX_DIMS {
            return Err(format!("`shape` has more than {MAX_DIMS} dimensions"));
        }
    }
    Ok(shape)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(header: &str) -> Vec<u8> {
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
        bytes.extend_from_slice(header.as_bytes());
        bytes
    }

    #[test]
    fn reads_numpy_headers_and_rejects_bad_ones() {
        let h = parse_npy_header(&npy(
            "{'descr': '<f4', 'fortran_order': False, 'shape': (200, 3), }\n",
        ))
        .unwrap();
        assert_eq!(h.descr, "<f4");
        assert!(!h.fortran_order);
        assert_eq!(h.shape, [200, 3]);
        assert_eq!(h.elements(), Some(600));
        let scalar = parse_npy_header(&npy(
            "{'descr': '|u1', 'fortran_order': True, 'shape': (7,), }",
        ))
        .unwrap();
        assert_eq!(scalar.shape, [7]);
        let huge = parse_npy_header(&npy(
            "{'descr': '<f4', 'fortran_order': False, 'shape': (18446744073709551615, 2), }",
        ))
        .unwrap();
        assert_eq!(huge.elements(), None);
        for bad in [
            "{'descr': '<f4', 'fortran_order': False, 'shape': (-1, 3), }",
            "{'descr': '<f4', 'fortran_order': False, 'shape': (1e9, 3), }",
            "{'descr': '<f4', 'fortran_order': maybe, 'shape': (1, 3), }",
            "{'descr': '<f4', 'fortran_order': False}",
            "{'descr': <f4, 'fortran_order': False, 'shape': (1,)}",
        ] {
            assert!(parse_npy_header(&npy(bad)).is_err(), "{bad}");
        }
        assert!(parse_npy_header(b"\x93NUMPY\x01\x00\xff\xff{").is_err());
        assert!(parse_npy_header(b"PK\x03\x04").is_err());
        let mut long = b"\x93NUMPY\x02\x00".to_vec();
        long.extend_from_slice(&u32::MAX.to_le_bytes());
        assert!(parse_npy_header(&long).unwrap_err().contains("longer than"));
    }
}
