//! The schemas of a run log's channels: which Foxglove protobuf schema or Vigil JSON schema
//! each uses, and the name, encoding and bytes of the MCAP schema record written for it. The
//! JSON Schemas are derived (schemars) from the structs the messages serialise, never written
//! beside them.

use foxglove::Encode;
use foxglove::messages as fg;
use schemars::generate::SchemaSettings;

use super::messages::{DetectionMessage, KeyframeMessage};
use crate::record::item::{Verdict, VlmExchange};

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

    /// The channel's JSON Schema (draft-07, subschemas inlined: viewers that do not follow
    /// `$ref` still see every field), derived from the struct its messages serialise.
    fn schema(self) -> serde_json::Value {
        let generator = SchemaSettings::draft07().with(|s| s.inline_subschemas = true).into_generator();
        let mut schema = match self {
            JsonSchema::Keyframe => generator.into_root_schema_for::<KeyframeMessage>(),
            JsonSchema::Detection => generator.into_root_schema_for::<DetectionMessage<'static>>(),
            JsonSchema::Verdict => generator.into_root_schema_for::<Verdict>(),
            JsonSchema::VlmExchange => generator.into_root_schema_for::<VlmExchange>(),
            JsonSchema::AgentStatus => generator.into_root_schema_for::<ipc_types::AgentStatus>(),
        };
        schema.insert("title".into(), self.name().into());
        schema.to_value()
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

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;

    /// Where `value` has a field or a type its schema does not describe (the jsonschema
    /// package validates real logs in `tests/interop/mcap_check.py`; this catches a struct and
    /// its serialisation drifting apart without Python).
    fn undescribed(schema: &Value, value: &Value, path: &str, out: &mut Vec<String>) {
        let types: Vec<&str> = match &schema["type"] {
            Value::String(t) => vec![t.as_str()],
            Value::Array(ts) => ts.iter().filter_map(Value::as_str).collect(),
            _ => vec![],
        };
        let kind = match value {
            Value::Null => "null",
            Value::Bool(_) => "boolean",
            Value::Number(n) if n.is_f64() => "number",
            Value::Number(_) => "integer",
            Value::String(_) => "string",
            Value::Array(_) => "array",
            Value::Object(_) => "object",
        };
        if !types.is_empty() && !types.iter().any(|t| *t == kind || (*t == "number" && kind == "integer")) {
            out.push(format!("{path}: {kind}, schema says {types:?}"));
        }
        match value {
            Value::Object(fields) => {
                for (k, v) in fields {
                    match schema["properties"].get(k) {
                        Some(s) => undescribed(s, v, &format!("{path}/{k}"), out),
                        None => out.push(format!("{path}/{k}: not in the schema")),
                    }
                }
            }
            Value::Array(items) => {
                for (i, v) in items.iter().enumerate() {
                    let item = match &schema["items"] {
                        Value::Array(tuple) => tuple.get(i).cloned().unwrap_or(Value::Null),
                        s => s.clone(),
                    };
                    undescribed(&item, v, &format!("{path}/{i}"), out);
                }
            }
            _ => {}
        }
    }

    fn check(schema: JsonSchema, message: &impl serde::Serialize) {
        let doc = schema.schema();
        assert_eq!(doc["title"], schema.name());
        assert_eq!(doc["$schema"], "http://json-schema.org/draft-07/schema#");
        assert!(!doc.to_string().contains("$ref"), "subschemas inlined for viewers that do not follow $ref");
        let value = serde_json::to_value(message).expect("serialisable");
        let mut out = Vec::new();
        undescribed(&doc, &value, "", &mut out);
        assert!(out.is_empty(), "{}: {out:?}", schema.name());
        let required: Vec<&str> =
            doc["required"].as_array().unwrap().iter().filter_map(Value::as_str).collect();
        assert!(required.iter().all(|r| value.get(r).is_some()), "{}: {required:?}", schema.name());
    }

    #[test]
    fn every_field_a_vigil_message_carries_is_in_its_derived_schema() {
        use super::super::messages::{IntrinsicsMessage, OutcomeMessage, PoseMessage};
        check(
            JsonSchema::Keyframe,
            &KeyframeMessage {
                stream_id: 1,
                frame_id: 2,
                stamp_ns: 3,
                keyframe_index: 0,
                width_px: 640,
                height_px: 480,
                depth_m_per_unit: 0.001,
                depth_decimation: 2,
                depth_m_per_unit_bits: 0.001f64.to_bits(),
                intrinsics: IntrinsicsMessage { fx_px: 500.0, fy_px: 500.0, cx_px: 319.5, cy_px: 239.5 },
                world_from_camera: PoseMessage { translation_m: [0.0; 3], quat_xyzw: [0.0, 0.0, 0.0, 1.0] },
                has_color: true,
            },
        );
        let queries = vec!["box".to_owned()];
        for outcome in [
            OutcomeMessage { fused: true, points: Some(12), reason: None },
            OutcomeMessage { fused: false, points: None, reason: Some("unmatched") },
        ] {
            check(
                JsonSchema::Detection,
                &DetectionMessage {
                    seq: 1,
                    frame_id: 2,
                    stream_id: 1,
                    run_id: 9,
                    query_set_version: 3,
                    stamp_ns: 4,
                    layout_version: 1,
                    mask_format: 0,
                    mask_width_px: 8,
                    mask_height_px: 8,
                    mask_count: 1,
                    mask_floor: 127,
                    masks_bytes: 64,
                    queries: &queries,
                    pixels_above_half: vec![5],
                    outcome,
                },
            );
        }
        check(
            JsonSchema::Verdict,
            &Verdict {
                cluster_id: 4,
                query: "box".into(),
                likelihood: 0.75,
                state: ipc_types::ChangeState::Changed,
                prefilter_score: None,
                prefilter: "new".into(),
                decided_by: "vlm".into(),
                local_likelihood: Some(0.5),
                vlm_votes: [2, 3],
                reason: String::new(),
                new_assessment: true,
            },
        );
        check(
            JsonSchema::VlmExchange,
            &VlmExchange {
                cluster_id: Some(4),
                model: "m".into(),
                url: "http://127.0.0.1:1".into(),
                prompt: "p".into(),
                answer: String::new(),
                latency_s: 0.5,
                ok: false,
                error: Some("timeout".into()),
            },
        );
    }
}
