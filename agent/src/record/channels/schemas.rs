//! The schemas of a run log's channels: which Foxglove protobuf schema or Vigil JSON schema
//! each uses, and the name, encoding and bytes of the MCAP schema record written for it.

use foxglove::Encode;
use foxglove::messages as fg;
use serde_json::json;

/// The schema a channel uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SchemaKind {
    /// `foxglove.CompressedImage`.
    CompressedImage,
    /// `foxglove.RawImage`.
    RawImage,
    /// `foxglove.CameraCalibration`.
    CameraCalibration,
    /// `foxglove.FrameTransform`.
    FrameTransform,
    /// `foxglove.PointCloud`.
    PointCloud,
    /// `foxglove.SceneUpdate`.
    SceneUpdate,
    /// `foxglove.Log`.
    Log,
    /// JSON with the named jsonschema.
    Json(JsonSchema),
}

/// The JSON schemas of Vigil's own channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum JsonSchema {
    /// `vigil.Keyframe`.
    Keyframe,
    /// `vigil.Detection`.
    Detection,
    /// `vigil.Verdict`.
    Verdict,
    /// `vigil.VlmExchange`.
    VlmExchange,
    /// `vigil.AgentStatus`.
    AgentStatus,
}

impl JsonSchema {
    fn name(self) -> &'static str {
        match self {
            JsonSchema::Keyframe => "vigil.Keyframe",
            JsonSchema::Detection => "vigil.Detection",
            JsonSchema::Verdict => "vigil.Verdict",
            JsonSchema::VlmExchange => "vigil.VlmExchange",
            JsonSchema::AgentStatus => "vigil.AgentStatus",
        }
    }

    fn schema(self) -> serde_json::Value {
        let int = json!({"type": "integer"});
        let num = json!({"type": "number"});
        let string = json!({"type": "string"});
        let vec3 = json!({"type": "array", "items": num, "minItems": 3, "maxItems": 3});
        let props = match self {
            JsonSchema::Keyframe => json!({
                "stream_id": int, "frame_id": int, "stamp_ns": int, "keyframe_index": int,
                "width_px": int, "height_px": int, "depth_m_per_unit": num, "depth_decimation": int, "depth_m_per_unit_bits": int,
                "intrinsics": {"type": "object", "properties":
                    {"fx_px": num, "fy_px": num, "cx_px": num, "cy_px": num}},
                "world_from_camera": {"type": "object", "properties": {"translation_m": vec3,
                    "quat_xyzw": {"type": "array", "items": num, "minItems": 4, "maxItems": 4}}},
                "has_color": {"type": "boolean"}
            }),
            JsonSchema::Detection => json!({
                "seq": int, "frame_id": int, "stream_id": int, "run_id": int, "query_set_version": int,
                "stamp_ns": int, "layout_version": int, "mask_format": int, "mask_width_px": int,
                "mask_height_px": int, "mask_count": int, "masks_bytes": int,
                "queries": {"type": "array", "items": string},
                "pixels_above_half": {"type": "array", "items": int},
                "outcome": {"type": "object"}
            }),
            JsonSchema::Verdict => json!({
                "cluster_id": int, "query": string, "likelihood": num,
                "state": {"type": "string", "enum": ["Candidate", "Changed", "Unchanged", "Unverified"]},
                "prefilter_score": {"type": ["number", "null"]},
                "prefilter": {"type": "string", "enum": ["", "new", "present", "unknown"]},
                "decided_by": {"type": "string", "enum": ["prefilter", "local", "vlm", "none"]},
                "local_likelihood": {"type": ["number", "null"]},
                "vlm_votes": {"type": "array", "items": int, "minItems": 2, "maxItems": 2},
                "reason": string,
                "new_assessment": {"type": "boolean"}
            }),
            JsonSchema::VlmExchange => json!({
                "cluster_id": {"type": ["integer", "null"]}, "model": string, "url": string,
                "prompt": string, "answer": string, "latency_s": num, "ok": {"type": "boolean"},
                "error": {"type": ["string", "null"]}
            }),
            JsonSchema::AgentStatus => json!({
                "version": string, "service_prefix": string, "uptime_s": num,
                "frames_received": int, "frames_accepted": int, "keyframes": int,
                "bounded": {"type": "array"}, "counters": {"type": "array"},
                "clusters": {"type": "array"}, "clusters_total": int
            }),
        };
        json!({"$schema": "http://json-schema.org/draft-07/schema#", "title": self.name(),
               "type": "object", "properties": props})
    }
}

impl SchemaKind {
    /// Name, encoding and data of the schema record; the message encoding of its channels.
    pub fn schema(self) -> (String, &'static str, Vec<u8>, &'static str) {
        fn proto<T: Encode>() -> (String, &'static str, Vec<u8>, &'static str) {
            match T::get_schema() {
                Some(s) => (s.name, "protobuf", s.data.into_owned(), "protobuf"),
                None => (String::new(), "", Vec::new(), "protobuf"),
            }
        }
        match self {
            SchemaKind::CompressedImage => proto::<fg::CompressedImage>(),
            SchemaKind::RawImage => proto::<fg::RawImage>(),
            SchemaKind::CameraCalibration => proto::<fg::CameraCalibration>(),
            SchemaKind::FrameTransform => proto::<fg::FrameTransform>(),
            SchemaKind::PointCloud => proto::<fg::PointCloud>(),
            SchemaKind::SceneUpdate => proto::<fg::SceneUpdate>(),
            SchemaKind::Log => proto::<fg::Log>(),
            SchemaKind::Json(j) => {
                (j.name().to_owned(), "jsonschema", j.schema().to_string().into_bytes(), "json")
            }
        }
    }
}
