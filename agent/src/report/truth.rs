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
//! - the object table of a synthetic world (`vigil-sensor truth --out FILE`): the report
//!   then labels each cluster of the log itself, by [the rule](changed_object).
//!
//! Cluster ids are unique per query within a run, hence the `(query, id)` key. A file over
//! [`MAX_TRUTH_BYTES`] or with a row that names no cluster is refused with the row's index.
//!
//! **The ground-truth rule** — one rule, used by `vigil-bench change`, `vigil demo` and this
//! report: a cluster is a *true change* when the centroid of its voxels lies inside the box of
//! an object **added** since the baseline, grown by [`CENTROID_MARGIN_M`] on every side; the
//! smallest such object is *its object*. Its *localisation* is the 3D IoU of its axis-aligned
//! box (`min_m`, `max_m`) with its object's axis-aligned box (the hull of the object's yawed
//! box): 1 for a box that is the object's, about 1/3 for a box 3× the object's volume around
//! it. Objects that moved slightly, furniture that shifted and light that changed are not
//! changes; a removed object leaves no cluster in the patrol to label.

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

/// Margin of the ground-truth rule, metres: a centroid this far outside an added object's
/// box still lies on it (the fused surface of a small object sits on its box's faces).
pub const CENTROID_MARGIN_M: f64 = 0.05;

/// An object of a synthetic world's ground truth (the fields the rule reads).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
pub struct TruthObject {
    /// Stable name (e.g. `mug-3`).
    pub name: String,
    /// Centre of its box, world metres.
    pub centre_world_m: [f64; 3],
    /// Size of its box along its own axes, metres.
    pub extent_m: [f64; 3],
    /// Rotation of the box about world z, radians.
    pub yaw_rad: f64,
    /// Relation to the baseline (`added`, `unchanged`, `removed`, `moved_slightly`, …).
    pub change: String,
}

impl TruthObject {
    /// Whether `p` lies in the box grown by `margin` on every side.
    pub fn contains(&self, p: &[f64; 3], margin: f64) -> bool {
        let d = [p[0] - self.centre_world_m[0], p[1] - self.centre_world_m[1], p[2] - self.centre_world_m[2]];
        let (s, c) = self.yaw_rad.sin_cos();
        let local = [c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]];
        (0..3).all(|i| local[i].abs() <= self.extent_m[i] / 2.0 + margin)
    }

    /// The axis-aligned hull of the (yawed) box: (min, max), world metres.
    pub fn aabb(&self) -> ([f64; 3], [f64; 3]) {
        let (s, c) = self.yaw_rad.sin_cos();
        let [ex, ey, ez] = self.extent_m.map(|e| e / 2.0);
        let hx = (c * ex).abs() + (s * ey).abs();
        let hy = (s * ex).abs() + (c * ey).abs();
        let o = self.centre_world_m;
        ([o[0] - hx, o[1] - hy, o[2] - ez], [o[0] + hx, o[1] + hy, o[2] + ez])
    }

    /// Volume of its box, cubic metres.
    pub fn volume(&self) -> f64 {
        self.extent_m.iter().product()
    }
}

/// **The ground-truth rule** (module docs): the object a cluster with this centroid is a true
/// change of — the smallest added object whose box, grown by [`CENTROID_MARGIN_M`], holds
/// it — or `None` (not a change).
pub fn changed_object<'a>(objects: &'a [TruthObject], centroid_m: &[f64; 3]) -> Option<&'a TruthObject> {
    objects
        .iter()
        .filter(|o| o.change == "added" && o.contains(centroid_m, CENTROID_MARGIN_M))
        .min_by(|a, b| a.volume().total_cmp(&b.volume()))
}

/// 3D IoU of two axis-aligned boxes given as (min, max); 0 for empty or disjoint boxes.
pub fn box_iou(a: ([f64; 3], [f64; 3]), b: ([f64; 3], [f64; 3])) -> f64 {
    let vol = |lo: [f64; 3], hi: [f64; 3]| (0..3).map(|i| (hi[i] - lo[i]).max(0.0)).product::<f64>();
    let lo = [a.0[0].max(b.0[0]), a.0[1].max(b.0[1]), a.0[2].max(b.0[2])];
    let hi = [a.1[0].min(b.1[0]), a.1[1].min(b.1[1]), a.1[2].min(b.1[2])];
    let inter = vol(lo, hi);
    let union = vol(a.0, a.1) + vol(b.0, b.1) - inter;
    if union > 0.0 && inter.is_finite() { inter / union } else { 0.0 }
}

/// The objects of a `vigil-sensor truth` file (`{"objects": {"objects": [...]}}`, or the table
/// `{"objects": [...]}` itself); `None` for JSON of another shape.
pub fn truth_objects(v: &serde_json::Value) -> Option<Vec<TruthObject>> {
    let list = match &v["objects"] {
        serde_json::Value::Array(_) => &v["objects"],
        o => &o["objects"],
    };
    list.is_array().then(|| serde_json::from_value(list.clone()).ok()).flatten()
}

/// Labels by (query, cluster id), or the world's objects to label clusters by the rule.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Truth {
    labels: HashMap<(String, u64), bool>,
    objects: Vec<TruthObject>,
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

    /// Parses any of the three forms from JSON.
    pub fn from_json(v: &serde_json::Value) -> Result<Self, String> {
        if let Some(objects) = truth_objects(v) {
            return Ok(Self { labels: HashMap::new(), objects });
        }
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
            _ => {
                return Err(
                    "expected an array of cluster rows, an object of labels or a world's object table".into(),
                );
            }
        }
        Ok(Self { labels, objects: Vec::new() })
    }

    /// The label of a cluster, if the truth has one: from the labels, or by the rule from its
    /// centroid when the truth is a world's object table.
    pub fn label(&self, query: &str, cluster_id: u64, centroid_m: Option<[f64; 3]>) -> Option<bool> {
        if !self.objects.is_empty() {
            return centroid_m.map(|c| changed_object(&self.objects, &c).is_some());
        }
        self.labels.get(&(query.to_owned(), cluster_id)).copied()
    }

    /// Every labelled cluster.
    pub fn keys(&self) -> impl Iterator<Item = &(String, u64)> {
        self.labels.keys()
    }

    /// Number of labels (0 for an object table: it labels whatever clusters it is given).
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    /// No labels and no objects.
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty() && self.objects.is_empty()
    }

    /// The world's objects, when the truth is an object table.
    pub fn objects(&self) -> &[TruthObject] {
        &self.objects
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn object(name: &str, centre: [f64; 3], extent: [f64; 3], yaw: f64, change: &str) -> TruthObject {
        TruthObject {
            name: name.into(),
            centre_world_m: centre,
            extent_m: extent,
            yaw_rad: yaw,
            change: change.into(),
        }
    }

    #[test]
    fn the_rule_takes_the_smallest_added_object_under_the_centroid() {
        let objects = vec![
            object("desk", [1.0, 1.0, 0.4], [1.6, 0.8, 0.8], 0.0, "unchanged"),
            object("box", [1.0, 1.0, 0.9], [0.4, 0.4, 0.2], 0.0, "added"),
            object("mug", [1.1, 1.0, 0.85], [0.08, 0.08, 0.1], 0.0, "added"),
            object("cup", [2.0, 2.0, 0.85], [0.08, 0.08, 0.1], 0.0, "moved_slightly"),
        ];
        assert_eq!(changed_object(&objects, &[1.1, 1.0, 0.85]).map(|o| o.name.as_str()), Some("mug"));
        assert_eq!(changed_object(&objects, &[0.9, 1.0, 0.9]).map(|o| o.name.as_str()), Some("box"));
        // 4 cm outside the box's face: within the margin; 6 cm: not.
        assert!(changed_object(&objects, &[1.24, 1.0, 0.9]).is_some());
        assert!(changed_object(&objects, &[1.26, 1.0, 0.9]).is_none());
        assert!(changed_object(&objects, &[2.0, 2.0, 0.85]).is_none(), "a slight move is no change");
        assert!(changed_object(&objects, &[0.5, 1.0, 0.4]).is_none());
        // Yawed 90°: the box's x extent lies along y.
        let long = object("rail", [0.0, 0.0, 0.0], [2.0, 0.2, 0.2], std::f64::consts::FRAC_PI_2, "added");
        assert!(long.contains(&[0.0, 0.9, 0.0], 0.0) && !long.contains(&[0.9, 0.0, 0.0], 0.0));
        let (lo, hi) = long.aabb();
        for i in 0..3 {
            assert!(
                (lo[i] - [-0.1, -1.0, -0.1][i]).abs() < 1e-9 && (hi[i] - [0.1, 1.0, 0.1][i]).abs() < 1e-9
            );
        }
    }

    #[test]
    fn box_iou_is_one_for_the_object_and_a_third_for_three_times_it() {
        let unit = ([0.0; 3], [1.0; 3]);
        assert!((box_iou(unit, unit) - 1.0).abs() < 1e-12);
        assert!((box_iou(unit, ([0.0; 3], [3.0, 1.0, 1.0])) - 1.0 / 3.0).abs() < 1e-12);
        assert!((box_iou(unit, ([0.5, 0.0, 0.0], [1.5, 1.0, 1.0])) - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(box_iou(unit, ([2.0; 3], [3.0; 3])), 0.0);
        assert_eq!(box_iou(([0.0; 3], [0.0; 3]), ([0.0; 3], [0.0; 3])), 0.0, "empty boxes");
        assert_eq!(box_iou(unit, ([f64::NAN; 3], [1.0; 3])), 0.0);
    }

    #[test]
    fn a_world_object_table_labels_clusters_by_the_rule() {
        // As `vigil-sensor truth` writes it (the fields the rule does not read are ignored).
        let t = Truth::from_json(&json!({"env": "office", "objects": {"objects": [
            {"id": 7, "name": "bottle-1", "class": "trash", "depicts": null,
             "centre_world_m": [1.0, 2.0, 0.1], "extent_m": [0.1, 0.1, 0.2], "yaw_rad": 0.0, "change": "added"},
            {"id": 8, "name": "chair-1", "class": "furniture", "depicts": null,
             "centre_world_m": [3.0, 2.0, 0.5], "extent_m": [0.5, 0.5, 1.0], "yaw_rad": 0.3, "change": "shifted"}
        ]}}))
        .unwrap();
        assert_eq!(t.objects().len(), 2);
        assert_eq!(t.label("trash", 1, Some([1.02, 2.0, 0.12])), Some(true));
        assert_eq!(t.label("trash", 2, Some([3.0, 2.0, 0.5])), Some(false));
        assert_eq!(t.label("trash", 3, None), None, "no centroid in the log: no label");
    }

    #[test]
    fn demo_table_and_labels_object() {
        let t = Truth::from_json(&json!([
            {"query": "trash", "cluster_id": 3, "truth_added_object": "bottle"},
            {"query": "trash", "cluster_id": 4, "truth_added_object": null},
            {"query": "small items", "cluster_id": 3, "changed": true},
        ]))
        .unwrap();
        assert_eq!(t.label("trash", 3, None), Some(true));
        assert_eq!(t.label("trash", 4, None), Some(false));
        assert_eq!(t.label("small items", 3, None), Some(true));
        assert_eq!(t.label("small items", 4, None), None);
        let t = Truth::from_json(&json!({"general clutter/7": false, "a/b/2": true})).unwrap();
        assert_eq!(t.label("general clutter", 7, None), Some(false));
        assert_eq!(t.label("a/b", 2, None), Some(true), "the id is after the last slash");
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
