//! `QuerySet`: the active open-vocabulary text queries ("small items", "trash", …).
//!
//! Published on the `queries` service with history, so a detector that starts late still
//! gets the current set. Fixed capacity: [`MAX_QUERIES`] texts of at most [`MAX_QUERY_BYTES`]
//! UTF-8 bytes each, none of them a control character (a query text ends up on operators'
//! terminals and in detector prompts; NUL would also cut it short in the fixed buffer).

use iceoryx2::prelude::ZeroCopySend;

use crate::LAYOUT_VERSION;
use crate::text::{decode_fixed, encode_fixed, escape_char};

/// Most queries active at once.
pub const MAX_QUERIES: usize = 16;
/// Longest query text, UTF-8 bytes.
pub const MAX_QUERY_BYTES: usize = 64;

/// Why a list of texts cannot become a query set.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum QuerySetError {
    /// More than [`MAX_QUERIES`] texts.
    #[error("{0} queries given, at most {MAX_QUERIES} allowed")]
    TooMany(usize),
    /// A text is longer than [`MAX_QUERY_BYTES`].
    #[error("query {0:?} is longer than {MAX_QUERY_BYTES} bytes")]
    TooLong(String),
    /// A text is empty or only whitespace.
    #[error("empty query text")]
    Empty,
    /// The same text twice.
    #[error("duplicate query {0:?}")]
    Duplicate(String),
    /// A text holds a control character (Unicode category Cc: C0 with NUL, ESC and BEL, DEL,
    /// C1).
    #[error("query {query:?} holds the control character {code}; control characters are not allowed")]
    Control {
        /// The query text.
        query: String,
        /// The first control character in it, escaped: `\u{1b}`.
        code: String,
    },
}

/// The active query set, versioned.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vigil_QuerySet")]
#[repr(C)]
pub struct QuerySet {
    /// Must equal [`LAYOUT_VERSION`].
    pub layout_version: u32,
    /// Number of valid entries in `texts`.
    pub count: u32,
    /// Increases by one each time the set changes; detections name the version they answer.
    pub version: u64,
    /// Zero-padded UTF-8 query texts; entries past `count` are all zero.
    pub texts: [[u8; MAX_QUERY_BYTES]; MAX_QUERIES],
}

const _: () = assert!(core::mem::size_of::<QuerySet>() == 16 + MAX_QUERIES * MAX_QUERY_BYTES);
const _: () = assert!(core::mem::align_of::<QuerySet>() == 8);

impl Default for QuerySet {
    fn default() -> Self {
        Self {
            layout_version: LAYOUT_VERSION,
            count: 0,
            version: 0,
            texts: [[0; MAX_QUERY_BYTES]; MAX_QUERIES],
        }
    }
}

impl QuerySet {
    /// Builds a set from texts (trimmed), checking capacity, emptiness, control characters and
    /// duplicates.
    pub fn new<S: AsRef<str>>(version: u64, texts: &[S]) -> Result<Self, QuerySetError> {
        if texts.len() > MAX_QUERIES {
            return Err(QuerySetError::TooMany(texts.len()));
        }
        let mut set = Self { version, ..Self::default() };
        for (i, t) in texts.iter().enumerate() {
            let t = t.as_ref().trim();
            if t.is_empty() {
                return Err(QuerySetError::Empty);
            }
            if let Some(c) = t.chars().find(|c| c.is_control()) {
                return Err(QuerySetError::Control { query: t.to_owned(), code: escape_char(c) });
            }
            if texts[..i].iter().any(|o| o.as_ref().trim() == t) {
                return Err(QuerySetError::Duplicate(t.to_owned()));
            }
            set.texts[i] = encode_fixed(t).ok_or_else(|| QuerySetError::TooLong(t.to_owned()))?;
        }
        set.count = texts.len() as u32;
        Ok(set)
    }

    /// The query texts in order. Entries that are not valid UTF-8 (a foreign writer) are skipped
    /// by `get` returning `None`; use [`QuerySet::len`] for the declared count.
    pub fn get(&self, index: usize) -> Option<&str> {
        if index >= self.len() {
            return None;
        }
        decode_fixed(&self.texts[index])
    }

    /// Declared number of queries, clamped to the capacity.
    pub fn len(&self) -> usize {
        (self.count as usize).min(MAX_QUERIES)
    }

    /// True when no query is active.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The texts as owned strings (invalid entries become empty strings).
    pub fn to_vec(&self) -> Vec<String> {
        (0..self.len()).map(|i| self.get(i).unwrap_or_default().to_owned()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn rejects_bad_sets() {
        assert_eq!(QuerySet::new(1, &[""]), Err(QuerySetError::Empty));
        assert!(matches!(QuerySet::new(1, &["a", "a"]), Err(QuerySetError::Duplicate(_))));
        let long = "x".repeat(MAX_QUERY_BYTES + 1);
        assert!(matches!(QuerySet::new(1, &[long]), Err(QuerySetError::TooLong(_))));
        let many: Vec<String> = (0..=MAX_QUERIES).map(|i| i.to_string()).collect();
        assert_eq!(QuerySet::new(1, &many), Err(QuerySetError::TooMany(MAX_QUERIES + 1)));
    }

    #[test]
    fn rejects_control_characters() {
        let hostile = "\u{1b}]0;PWNED\u{7}\u{1b}[2J";
        for (text, code) in [
            ("x\u{1b}]0;PWNED\u{7}\u{1b}[2J", "\\u{1b}"),
            ("bell\u{7}", "\\u{7}"),
            ("tr\0ash", "\\u{0}"),
            ("del\u{7f}", "\\u{7f}"),
            ("csi\u{9b}2J", "\\u{9b}"),
            ("two\nlines", "\\u{a}"),
            ("tab\there", "\\u{9}"),
        ] {
            let e = QuerySet::new(1, &["trash", text]).unwrap_err();
            assert!(matches!(&e, QuerySetError::Control { code: c, .. } if c == code), "{text:?}: {e:?}");
            let m = e.to_string();
            assert!(m.contains(code) && !m.chars().any(char::is_control), "{m}");
        }
        assert!(QuerySet::new(1, &[hostile]).is_err());
        // Printable non-ASCII is fine.
        assert!(QuerySet::new(1, &["café", "Spülmaschine", "杯子"]).is_ok());
    }

    proptest! {
        #[test]
        fn round_trip(
            texts in proptest::collection::btree_set("[a-z][a-z ]{0,20}[a-z]", 0..MAX_QUERIES),
            version in any::<u64>(),
        ) {
            // Letters at both ends: already trimmed, and the set makes them unique.
            let texts: Vec<String> = texts.into_iter().collect();
            let set = QuerySet::new(version, &texts).unwrap();
            let copy = set;
            prop_assert_eq!(copy.version, version);
            prop_assert_eq!(copy.to_vec(), texts);
        }
    }
}
