//! Fixed-capacity UTF-8 text fields for shared-memory types (no pointers allowed there), and
//! the escape that error messages use to name a character they refuse.

/// Copies `text` into a zero-padded fixed buffer. Returns `None` when it does not fit.
pub fn encode_fixed<const N: usize>(text: &str) -> Option<[u8; N]> {
    let bytes = text.as_bytes();
    if bytes.len() > N {
        return None;
    }
    let mut out = [0u8; N];
    out[..bytes.len()].copy_from_slice(bytes);
    Some(out)
}

/// Reads a zero-padded fixed buffer back as text; `None` when it is not valid UTF-8.
pub fn decode_fixed(buf: &[u8]) -> Option<&str> {
    let len = buf.iter().position(|b| *b == 0).unwrap_or(buf.len());
    core::str::from_utf8(&buf[..len]).ok()
}

/// A character as a Rust-style escape of its code point: `\u{1b}` for ESC, `\u{0}` for NUL.
/// Messages that name a refused character use it, so they never carry the character itself.
pub fn escape_char(c: char) -> String {
    format!("\\u{{{:x}}}", u32::from(c))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_overflow() {
        let b: [u8; 8] = encode_fixed("trash").unwrap();
        assert_eq!(decode_fixed(&b), Some("trash"));
        assert!(encode_fixed::<4>("clothing").is_none());
        let full: [u8; 4] = encode_fixed("abcd").unwrap();
        assert_eq!(decode_fixed(&full), Some("abcd"));
        assert_eq!(decode_fixed(&[0xff, 0xfe]), None);
    }

    #[test]
    fn escapes_name_the_code_point() {
        assert_eq!(escape_char('\u{1b}'), "\\u{1b}");
        assert_eq!(escape_char('\0'), "\\u{0}");
        assert_eq!(escape_char('\u{202e}'), "\\u{202e}");
    }
}
