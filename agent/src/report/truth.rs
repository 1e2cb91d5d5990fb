//! Ground truth for the report: which clusters really changed since the baseline.
//!
//! `vigil report --truth FILE` takes either
//! - the table `vigil demo` writes (`vigil-demo/clusters.json`): an array of rows with
//!   `query`, `cluster_id` and `truth_added_object` (the added object under the cluster, or
//!   `null`); rows may instead carry `"changed": true|false`; or
//! - a labels object `{"<query>/<cluster_id>": true|false, …}` (e.g. from the change
//!   benchmark, where a cluster is changed when at least half its voxels lie in added
//!   objects).
//!
//! Cluster ids are unique per query within a run, hence the `(query, id)` key. A file over
//! [`MAX_TRUTH_BYTES`] or with a row that names no cluster is refused with the row's index.

use std::collections::HashMap;
use std::path::Path;

/// Largest ground-truth file read.
pub const MAX_TRUTH_BYTES: u64 = 64 * 1024 * 1024;

/// Why a ground-truth file is unusable.
#[derive(Debug, thiserror::Error)]
pub enum TruthError {
    /// File system error.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
    /// Larger than [`MAX_TRUTH_BYTES`].
    #[error("{0}: larger than {MAX_TRUTH_BYTES} bytes")]
    TooLarge(String),
    /// Not JSON.
    #[error("{path}: not JSON: {source}")]
    Json {
        /// The file.
        path: String,
        /// The error.
        source: serde_json::Error,
    },
    /// JSON, but neither form.
    #[error("{path}: {what}")]
    Shape {
        /// The file.
        path: String,
        /// What is wrong, where.
        what: String,
    },
}

/// Labels by (query, cluster id).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Truth {
    labels: HashMap<(String, u64), bool>,
}

impl Truth {
    /// Reads a ground-truth file (either form).
    pub fn load(path: &Path) -> Result<Self, TruthError> {
        let p = path.display().to_string();
        let io = |source| TruthError::Io { path: p.clone(), source };
        let len = std::fs::metadata(path).map_err(io)?.len();
        if len > MAX_TRUTH_BYTES {
            return Err(TruthError::TooLarge(p));
        }
        let bytes = std::fs::read(path).map_err(io)?;
        let v: serde_json::Value =
            serde_json::from_slice(&bytes).map_err(|source| TruthError::Json { path: p.clone(), source })?;
        Self::from_json(&v).map_err(|what| TruthError::Shape { path: p, what })
    }

    /// Parses either form from JSON.
    pub fn from_json(v: &serde_json::Value) -> Result<Self, String> {
        let mut labels = HashMap::new();
        match v {
            serde_json::Value::Array(rows) => {
                for (i, r) in rows.iter().enumerate() {
                    let (Some(id), Some(query)) = (r["cluster_id"].as_u64(), r["query"].as_str()) else {
                        return Err(format!(
                            "row {i}: needs \"query\" (string) and \"cluster_id\" (integer)"
                        ));
                    };
                    let changed = match (&r["changed"], &r["truth_added_object"]) {
                        (serde_json::Value::Bool(b), _) => *b,
                        (_, serde_json::Value::String(_)) => true,
                        (_, serde_json::Value::Null) if r.get("truth_added_object").is_some() => false,
                        _ => {
                            return Err(format!(
                                "row {i}: needs \"changed\" (bool) or \"truth_added_object\" (string or null)"
                            ));
                        }
                    };
                    labels.insert((query.to_owned(), id), changed);
                }
            }
            serde_json::Value::Object(map) => {
                for (k, b) in map {
                    let key = k.rsplit_once('/').and_then(|(q, id)| Some((q.to_owned(), id.parse().ok()?)));
                    let (Some(key), Some(b)) = (key, b.as_bool()) else {
                        return Err(format!("key {k:?}: expected \"<query>/<cluster_id>\": true|false"));
                    };
                    labels.insert(key, b);
                }
            }
            _ => return Err("expected an array of cluster rows or an object of labels".into()),
        }
        Ok(Self { labels })
    }

    /// The label of a cluster, if the truth has one.
    pub fn label(&self, query: &str, cluster_id: u64) -> Option<bool> {
        self.labels.get(&(query.to_owned(), cluster_id)).copied()
    }

    /// Every labelled cluster.
    pub fn keys(&self) -> impl Iterator<Item = &(String, u64)> {
        self.labels.keys()
    }

    /// Number of labels.
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    /// No labels at all.
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn demo_table_and_labels_object() {
        let t = Truth::from_json(&json!([
            {"query": "trash", "cluster_id": 3, "truth_added_object": "bottle"},
            {"query": "trash", "cluster_id": 4, "truth_added_object": null},
            {"query": "small items", "cluster_id": 3, "changed": true},
        ]))
        .unwrap();
        assert_eq!(t.label("trash", 3), Some(true));
        assert_eq!(t.label("trash", 4), Some(false));
        assert_eq!(t.label("small items", 3), Some(true));
        assert_eq!(t.label("small items", 4), None);
        let t = Truth::from_json(&json!({"general clutter/7": false, "a/b/2": true})).unwrap();
        assert_eq!(t.label("general clutter", 7), Some(false));
        assert_eq!(t.label("a/b", 2), Some(true), "the id is after the last slash");
        assert_eq!(t.len(), 2);
    }

    #[test]
    fn bad_shapes_are_refused_with_where() {
        let e = Truth::from_json(&json!([{"query": "x"}])).unwrap_err();
        assert!(e.contains("row 0"), "{e}");
        let e = Truth::from_json(&json!([{"query": "x", "cluster_id": 1}])).unwrap_err();
        assert!(e.contains("changed"), "{e}");
        assert!(Truth::from_json(&json!({"x": true})).is_err());
        assert!(Truth::from_json(&json!({"x/1": "yes"})).is_err());
        assert!(Truth::from_json(&json!(3)).is_err());
    }
}
