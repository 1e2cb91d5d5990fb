//! The one rule for site and run names. A name becomes a directory of the run archive
//! (`<data_dir>/sites/<site>/<run>/`) and travels through the control service, the HTTP API
//! (`agent/openapi.yaml` states the same rule as [`NAME_PATTERN`]) and the CLI, so every one of
//! them checks it with [`validate_name`] instead of a copy of its own.
//!
//! A name is 1..=[`MAX_NAME_LEN`] characters of `[A-Za-z0-9_.-]` and does not start with `.`:
//! one plain path component that is neither hidden nor `.`/`..`.

use crate::text::escape_char;

/// Longest name, characters (all of them ASCII, so bytes too).
pub const MAX_NAME_LEN: usize = 128;

/// [`validate_name`]'s rule as a regular expression (the OpenAPI `pattern` of a site name).
pub const NAME_PATTERN: &str = "^[A-Za-z0-9_-][A-Za-z0-9_.-]{0,127}$";

/// Why a text is not a valid name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NameError {
    /// Nothing given.
    #[error("a name must not be empty")]
    Empty,
    /// More than [`MAX_NAME_LEN`] characters.
    #[error("a name has at most {MAX_NAME_LEN} characters, this one {0}")]
    TooLong(usize),
    /// Starts with `.` (hidden, `.` or `..` as a directory).
    #[error("a name must not start with '.'")]
    LeadingDot,
    /// A character outside `[A-Za-z0-9_.-]`, written as an escape (`\u{1b}`) unless it is a
    /// printable ASCII character.
    #[error("character {0} is not allowed in a name (only A-Z, a-z, 0-9, '_', '.', '-')")]
    BadChar(String),
}

fn allowed(c: char) -> bool {
    c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '-')
}

/// Checks a site or run name against the rule of this module.
pub fn validate_name(name: &str) -> Result<(), NameError> {
    if name.is_empty() {
        return Err(NameError::Empty);
    }
    if let Some(c) = name.chars().find(|&c| !allowed(c)) {
        let shown = if c.is_ascii_graphic() || c == ' ' { format!("'{c}'") } else { escape_char(c) };
        return Err(NameError::BadChar(shown));
    }
    // Only ASCII is left: bytes are characters.
    if name.len() > MAX_NAME_LEN {
        return Err(NameError::TooLong(name.len()));
    }
    if name.starts_with('.') {
        return Err(NameError::LeadingDot);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn the_rule() {
        for good in ["lab", "office-2", "a", "A_b.c-d", "lab-baseline-1712345678901", "-x", "_", "a.."] {
            assert_eq!(validate_name(good), Ok(()), "{good}");
        }
        assert_eq!(validate_name(&"x".repeat(MAX_NAME_LEN)), Ok(()));
        assert_eq!(validate_name(""), Err(NameError::Empty));
        assert_eq!(validate_name("."), Err(NameError::LeadingDot));
        assert_eq!(validate_name(".."), Err(NameError::LeadingDot));
        assert_eq!(validate_name(".hidden"), Err(NameError::LeadingDot));
        assert_eq!(validate_name(&"x".repeat(MAX_NAME_LEN + 1)), Err(NameError::TooLong(129)));
        assert_eq!(validate_name("a/b"), Err(NameError::BadChar("'/'".into())));
        assert_eq!(validate_name("bad site"), Err(NameError::BadChar("' '".into())));
        assert_eq!(validate_name("lab\u{1b}]0;x"), Err(NameError::BadChar("\\u{1b}".into())));
        assert_eq!(validate_name("nul\0"), Err(NameError::BadChar("\\u{0}".into())));
        assert_eq!(validate_name("café"), Err(NameError::BadChar("\\u{e9}".into())));
        let e = validate_name("a\u{7}").unwrap_err().to_string();
        assert!(e.contains("\\u{7}") && !e.contains('\u{7}'), "{e}");
    }

    /// A hand-written matcher of [`NAME_PATTERN`] (no regex crate here): the first character,
    /// then up to 127 more.
    fn matches_pattern(name: &str) -> bool {
        let mut chars = name.chars();
        let first_ok = chars.next().is_some_and(|c| c.is_ascii_alphanumeric() || "_-".contains(c));
        first_ok && name.chars().count() <= 128 && chars.all(allowed)
    }

    /// `matches_pattern` is written from this text: a changed pattern needs a changed matcher.
    #[test]
    fn the_matcher_reads_this_pattern() {
        assert_eq!(NAME_PATTERN, "^[A-Za-z0-9_-][A-Za-z0-9_.-]{0,127}$");
    }

    proptest! {
        #[test]
        fn rule_and_pattern_agree(name in "[A-Za-z0-9_.\\- /\u{0}\u{1b}é]{0,130}") {
            prop_assert_eq!(validate_name(&name).is_ok(), matches_pattern(&name));
        }
    }
}
