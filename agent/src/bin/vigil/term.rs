//! What the CLI writes to the operator's terminal. Text that came from the agent or the network
//! (query texts, site and run names, messages, cluster fields, log names, error bodies) goes
//! through [`esc`], which replaces every character that is not printable with a visible escape
//! (`\u{1b}`, the form the agent's own refusals use): control characters (C0 with NUL, BEL and
//! ESC, DEL, C1), format characters (bidirectional overrides, zero-width marks, the BOM), line
//! and paragraph separators, private-use and non-characters. A hostile string can then neither
//! retitle, clear or rewrite the screen nor disguise itself; the operator sees what it holds.
//!
//! `--json` output goes through [`json`]: serde_json escapes C0 and nothing else, so DEL, C1 and
//! the other non-printables are escaped (`\u007f`) here; the document's value is unchanged.

use std::borrow::Cow;
use std::fmt::Write as _;

use ipc_types::text::escape_char;
use serde::Serialize;

/// Format characters (Unicode Cf) and separators (Zl, Zp): invisible, yet they reorder, hide or
/// break the text around them.
const INVISIBLE: &[(u32, u32)] = &[
    (0x00AD, 0x00AD),
    (0x0600, 0x0605),
    (0x061C, 0x061C),
    (0x06DD, 0x06DD),
    (0x070F, 0x070F),
    (0x0890, 0x0891),
    (0x08E2, 0x08E2),
    (0x180E, 0x180E),
    (0x200B, 0x200F),
    (0x2028, 0x202E),
    (0x2060, 0x2064),
    (0x2066, 0x206F),
    (0xFEFF, 0xFEFF),
    (0xFFF9, 0xFFFB),
    (0x110BD, 0x110BD),
    (0x110CD, 0x110CD),
    (0x13430, 0x1343F),
    (0x1BCA0, 0x1BCA3),
    (0x1D173, 0x1D17A),
    (0xE0001, 0xE0001),
    (0xE0020, 0xE007F),
];

/// Whether `c` may go to a terminal as it is.
pub fn printable(c: char) -> bool {
    let u = u32::from(c);
    let private_use = (0xE000..=0xF8FF).contains(&u) || u >= 0xF0000;
    let non_character = (0xFDD0..=0xFDEF).contains(&u) || u & 0xFFFE == 0xFFFE;
    !(c.is_control() || private_use || non_character || INVISIBLE.iter().any(|&(a, b)| (a..=b).contains(&u)))
}

/// `s` with every non-printable character replaced by its escape (`\u{1b}`); borrowed when
/// there is none.
pub fn esc(s: &str) -> Cow<'_, str> {
    if s.chars().all(printable) {
        return Cow::Borrowed(s);
    }
    let mut out = String::with_capacity(s.len() + 8);
    for c in s.chars() {
        if printable(c) {
            out.push(c);
        } else {
            out.push_str(&escape_char(c));
        }
    }
    Cow::Owned(out)
}

/// `v` as JSON (indented when `pretty`) with every non-printable character in its strings
/// written as a JSON escape. serde_json leaves only its own line breaks and spaces outside
/// strings and escapes C0 inside them, so any other non-printable it emits is inside a string
/// and may be replaced by `\uXXXX`.
pub fn json<T: Serialize + ?Sized>(v: &T, pretty: bool) -> serde_json::Result<String> {
    let text = if pretty { serde_json::to_string_pretty(v)? } else { serde_json::to_string(v)? };
    if text.chars().all(|c| c == '\n' || printable(c)) {
        return Ok(text);
    }
    let mut out = String::with_capacity(text.len() + 16);
    for c in text.chars() {
        if c == '\n' || printable(c) {
            out.push(c);
        } else {
            let mut units = [0u16; 2];
            for u in c.encode_utf16(&mut units) {
                let _ = write!(out, "\\u{u:04x}");
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const HOSTILE: &str = "\u{1b}]0;PWNED\u{7}\u{1b}[2J";

    #[test]
    fn escapes_what_a_terminal_would_obey() {
        assert_eq!(esc(HOSTILE), "\\u{1b}]0;PWNED\\u{7}\\u{1b}[2J");
        assert_eq!(esc("tr\0ash\u{7f}\u{9b}"), "tr\\u{0}ash\\u{7f}\\u{9b}");
        assert_eq!(esc("a\nb\tc\rd"), "a\\u{a}b\\u{9}c\\u{d}d");
        // Trojan-source reordering, zero-width space, BOM, separators, private use.
        assert_eq!(
            esc("x\u{202e}y\u{200b}\u{feff}\u{2028}\u{e000}"),
            "x\\u{202e}y\\u{200b}\\u{feff}\\u{2028}\\u{e000}"
        );
        // Printable text is left alone (and not copied).
        for fine in ["small items", "café", "Spülmaschine", "杯子", "a\\u{1b}b", "emoji 🗑"] {
            assert!(matches!(esc(fine), Cow::Borrowed(s) if s == fine), "{fine}");
        }
    }

    #[test]
    fn json_keeps_its_value_and_escapes_the_rest() {
        let v = serde_json::json!({ "queries": [HOSTILE, "del\u{7f}", "csi\u{9b}", "rtl\u{202e}", "far\u{e0041}"] });
        for pretty in [false, true] {
            let text = json(&v, pretty).unwrap();
            assert!(text.chars().all(|c| c == '\n' || printable(c)), "{text:?}");
            assert!(
                text.contains("\\u001b") && text.contains("\\u007f") && text.contains("\\u009b"),
                "{text}"
            );
            assert!(text.contains("\\udb40\\udc41"), "astral code points as surrogate pairs: {text}");
            let back: serde_json::Value = serde_json::from_str(&text).unwrap();
            assert_eq!(back, v);
        }
    }
}
