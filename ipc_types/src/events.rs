//! `ChangeEvent`: what the patrol runtime receives on the `events` service.

use iceoryx2::prelude::ZeroCopySend;

use crate::LAYOUT_VERSION;
use crate::queries::MAX_QUERY_BYTES;
use crate::text::{decode_fixed, encode_fixed};

/// Verification state of a cluster (an object hypothesis).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
#[repr(u32)]
pub enum ChangeState {
    /// Seen in this run, not yet compared with the baseline.
    Candidate = 1,
    /// Judged new since the baseline.
    Changed = 2,
    /// Judged present in the baseline too.
    Unchanged = 3,
    /// Could not be verified (no baseline view, VLM unreachable, no answer); never dropped.
    Unverified = 4,
}

impl ChangeState {
    /// Decodes the wire value; `None` for unknown values.
    pub fn from_u32(v: u32) -> Option<Self> {
        match v {
            1 => Some(Self::Candidate),
            2 => Some(Self::Changed),
            3 => Some(Self::Unchanged),
            4 => Some(Self::Unverified),
            _ => None,
        }
    }
}

/// One change event about one cluster.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vigil_ChangeEvent")]
#[repr(C)]
pub struct ChangeEvent {
    /// Must equal [`LAYOUT_VERSION`].
    pub layout_version: u32,
    /// [`ChangeState`] as u32.
    pub state: u32,
    /// Cluster id, stable across updates within a run.
    pub cluster_id: u64,
    /// Run the cluster belongs to.
    pub run_id: u64,
    /// Time of the decision, nanoseconds since the Unix epoch.
    pub stamp_ns: u64,
    /// Cluster centroid in the world frame, metres.
    pub centroid_world_m: [f64; 3],
    /// Axis-aligned extent (size along world x, y, z), metres.
    pub extent_m: [f64; 3],
    /// Change likelihood 0..=1 (true votes / answered views); NaN while unknown.
    pub likelihood: f32,
    /// Index of the query in its query set.
    pub query_index: u32,
    /// The query text, zero-padded UTF-8.
    pub query: [u8; MAX_QUERY_BYTES],
}

const _: () = assert!(core::mem::size_of::<ChangeEvent>() == 88 + MAX_QUERY_BYTES);
const _: () = assert!(core::mem::align_of::<ChangeEvent>() == 8);

impl Default for ChangeEvent {
    fn default() -> Self {
        Self {
            layout_version: LAYOUT_VERSION,
            state: ChangeState::Candidate as u32,
            cluster_id: 0,
            run_id: 0,
            stamp_ns: 0,
            centroid_world_m: [0.0; 3],
            extent_m: [0.0; 3],
            likelihood: f32::NAN,
            query_index: 0,
            query: [0; MAX_QUERY_BYTES],
        }
    }
}

impl ChangeEvent {
    /// Sets the query text, truncating at a character boundary if it is too long.
    pub fn set_query(&mut self, text: &str) {
        let mut end = text.len().min(MAX_QUERY_BYTES);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        self.query = encode_fixed(&text[..end]).unwrap_or([0; MAX_QUERY_BYTES]);
    }
    /// The query text, `None` if not UTF-8.
    pub fn query_text(&self) -> Option<&str> {
        decode_fixed(&self.query)
    }
    /// The state, `None` if the wire value is unknown.
    pub fn change_state(&self) -> Option<ChangeState> {
        ChangeState::from_u32(self.state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let mut e = ChangeEvent {
            cluster_id: 3,
            state: ChangeState::Changed as u32,
            likelihood: 0.8,
            ..Default::default()
        };
        e.set_query("électronique portable très longue requête qui dépasse soixante-quatre octets");
        let f = e;
        assert_eq!(f.change_state(), Some(ChangeState::Changed));
        assert!(f.query_text().is_some());
        assert!(f.query_text().unwrap_or_default().len() <= MAX_QUERY_BYTES);
        assert_eq!(ChangeState::from_u32(99), None);
        for s in
            [ChangeState::Candidate, ChangeState::Changed, ChangeState::Unchanged, ChangeState::Unverified]
        {
            assert_eq!(ChangeState::from_u32(s as u32), Some(s));
        }
    }
}
