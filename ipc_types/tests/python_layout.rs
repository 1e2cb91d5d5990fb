//! Layout guard between the Rust shared-memory types and their ctypes mirror in
//! `deploy/detector/vigil_layout.py` (the Python detector adapter).
//!
//! Parses the Python file's `_fields_` lists, lays them out with C rules and compares every
//! field's name, order, offset and size, the struct size and the iceoryx2 type name with the Rust
//! struct; compares the Python constants (layout version, formats, capacities, sizes, each
//! service's quality of service) with Rust's. A change on one side only fails here; the Python
//! module additionally asserts its ctypes sizes at import.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;

use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory;
use ipc_types::services::{self, Ipc};
use ipc_types::{DetectionHeader, FrameHeader, KeyframeNotice, QuerySet, ServiceNames};

const PY: &str = include_str!("../../deploy/detector/vigil_layout.py");

/// A field as the Python side declares it: name, offset, size (bytes).
type Field = (String, usize, usize);

#[derive(Debug, Default)]
struct PyStruct {
    fields: Vec<Field>,
    size: usize,
    align: usize,
    type_name: String,
}

fn ctype_size(t: &str) -> usize {
    match t {
        "ctypes.c_uint8" | "ctypes.c_int8" => 1,
        "ctypes.c_uint16" | "ctypes.c_int16" => 2,
        "ctypes.c_uint32" | "ctypes.c_int32" | "ctypes.c_float" => 4,
        "ctypes.c_uint64" | "ctypes.c_int64" | "ctypes.c_double" => 8,
        other => panic!("vigil_layout.py uses a ctypes type this guard does not know: {other}"),
    }
}

/// `ctypes.c_double * 3` or `ctypes.c_uint8 * 64 * 16` -> (size, alignment).
fn field_type(t: &str) -> (usize, usize) {
    let mut parts = t.split('*').map(str::trim);
    let base = ctype_size(parts.next().unwrap());
    let count: usize = parts.map(|n| n.parse::<usize>().expect("array length")).product();
    (base * count, base)
}

/// The ctypes structures of the Python file, laid out with C rules.
fn parse_python() -> (BTreeMap<String, PyStruct>, BTreeMap<String, String>) {
    let mut structs = BTreeMap::new();
    let mut consts = BTreeMap::new();
    let mut current: Option<(String, PyStruct, usize)> = None;
    let mut in_fields = false;
    let mut want_type_name = false;
    let finish = |cur: Option<(String, PyStruct, usize)>, structs: &mut BTreeMap<String, PyStruct>| {
        if let Some((name, mut s, end)) = cur {
            s.size = end.div_ceil(s.align) * s.align;
            structs.insert(name, s);
        }
    };
    for line in PY.lines() {
        let t = line.trim();
        if let Some(rest) = line.strip_prefix("class ") {
            finish(current.take(), &mut structs);
            if let Some(name) = rest.strip_suffix("(ctypes.Structure):") {
                current = Some((name.to_owned(), PyStruct { align: 1, ..PyStruct::default() }, 0));
            }
            continue;
        }
        if !line.starts_with(' ') && !t.is_empty() && !t.starts_with('#') && !t.starts_with(')') {
            // Module level again: the class (if any) ended.
            finish(current.take(), &mut structs);
            if let Some((k, v)) = t.split_once(" = ")
                && k.chars().all(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || c == '_')
            {
                consts.insert(k.to_owned(), v.to_owned());
            }
            continue;
        }
        let Some((_, s, end)) = current.as_mut() else { continue };
        if t.starts_with("_fields_ = [") {
            in_fields = true;
        } else if in_fields && t == "]" {
            in_fields = false;
        } else if in_fields {
            let inner = t.trim_start_matches('(').trim_end_matches(',').trim_end_matches(')');
            let (name, ty) = inner.split_once(',').expect("(\"name\", type)");
            let name = name.trim().trim_matches('"').to_owned();
            let (size, align) = field_type(ty.trim());
            let offset = end.div_ceil(align) * align;
            s.fields.push((name, offset, size));
            *end = offset + size;
            s.align = s.align.max(align);
        } else if t.starts_with("def type_name()") {
            want_type_name = true;
        } else if want_type_name && let Some(v) = t.strip_prefix("return ") {
            s.type_name = v.trim_matches('"').to_owned();
            want_type_name = false;
        }
    }
    finish(current, &mut structs);
    (structs, consts)
}

macro_rules! rust_fields {
    ($t:ty, $($f:ident),+ $(,)?) => {{
        let v = <$t>::default();
        vec![$((stringify!($f).to_owned(), core::mem::offset_of!($t, $f), core::mem::size_of_val(&v.$f))),+]
    }};
}

fn check<T: ZeroCopySend>(name: &str, py: &BTreeMap<String, PyStruct>, rust: Vec<Field>) {
    let p = py.get(name).unwrap_or_else(|| panic!("vigil_layout.py has no ctypes class {name}"));
    assert_eq!(p.fields, rust, "{name}: Python fields (name, offset, size) differ from Rust");
    let listed: usize = rust.iter().map(|f| f.2).sum();
    assert_eq!(listed, size_of::<T>(), "{name}: a Rust field is missing from this guard's list");
    assert_eq!(p.size, size_of::<T>(), "{name}: size");
    assert_eq!(p.align, align_of::<T>(), "{name}: alignment");
    // SAFETY: type_name returns a static string.
    assert_eq!(p.type_name, unsafe { <T as ZeroCopySend>::type_name() }, "{name}: iceoryx2 type name");
}

#[test]
fn python_structs_match_rust() {
    let (py, _) = parse_python();
    check::<FrameHeader>(
        "FrameHeader",
        &py,
        rust_fields!(
            FrameHeader,
            layout_version,
            color_format,
            frame_id,
            stream_id,
            run_id,
            stamp_ns,
            width_px,
            height_px,
            depth_format,
            payload_crc32,
            depth_m_per_unit,
            fx_px,
            fy_px,
            cx_px,
            cy_px,
            world_from_camera_translation_m,
            world_from_camera_quat_xyzw,
            color_offset_bytes,
            color_len_bytes,
            depth_offset_bytes,
            depth_len_bytes,
        ),
    );
    check::<DetectionHeader>(
        "DetectionHeader",
        &py,
        rust_fields!(
            DetectionHeader,
            layout_version,
            mask_format,
            frame_id,
            stream_id,
            run_id,
            query_set_version,
            stamp_ns,
            mask_width_px,
            mask_height_px,
            mask_count,
            reserved,
        ),
    );
    check::<KeyframeNotice>(
        "KeyframeNotice",
        &py,
        rust_fields!(
            KeyframeNotice,
            layout_version,
            payload_crc32,
            frame_id,
            stream_id,
            run_id,
            stamp_ns,
            keyframe_index,
            world_from_camera_translation_m,
            world_from_camera_quat_xyzw,
        ),
    );
    check::<QuerySet>("QuerySet", &py, rust_fields!(QuerySet, layout_version, count, version, texts));
}

fn constant(consts: &BTreeMap<String, String>, name: &str) -> usize {
    consts
        .get(name)
        .unwrap_or_else(|| panic!("vigil_layout.py has no constant {name}"))
        .parse()
        .unwrap_or_else(|e| panic!("{name}: {e}"))
}

#[test]
fn python_constants_match_rust() {
    let (_, c) = parse_python();
    assert_eq!(constant(&c, "LAYOUT_VERSION"), ipc_types::LAYOUT_VERSION as usize);
    assert_eq!(constant(&c, "COLOR_FORMAT_RGB8"), ipc_types::COLOR_FORMAT_RGB8 as usize);
    assert_eq!(constant(&c, "DEPTH_FORMAT_U16"), ipc_types::DEPTH_FORMAT_U16 as usize);
    assert_eq!(constant(&c, "MASK_FORMAT_U8_LIKELIHOOD"), ipc_types::MASK_FORMAT_U8_LIKELIHOOD as usize);
    assert_eq!(constant(&c, "MAX_QUERIES"), ipc_types::MAX_QUERIES);
    assert_eq!(constant(&c, "MAX_QUERY_BYTES"), ipc_types::MAX_QUERY_BYTES);
    assert_eq!(constant(&c, "FRAME_HEADER_SIZE"), size_of::<FrameHeader>());
    assert_eq!(constant(&c, "DETECTION_HEADER_SIZE"), size_of::<DetectionHeader>());
    assert_eq!(constant(&c, "KEYFRAME_NOTICE_SIZE"), size_of::<KeyframeNotice>());
    assert_eq!(constant(&c, "QUERY_SET_SIZE"), size_of::<QuerySet>());
}

/// The Python side opens each service with these knobs; compare them with what the Rust
/// functions create (a mismatch makes one side's open fail or change the service's sizing).
#[test]
fn python_service_settings_match_rust() {
    let (_, c) = parse_python();
    let node = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<Ipc>().unwrap();
    let names = ServiceNames::new(&format!("vigil/test-pylayout-{}", std::process::id())).unwrap();
    let expect = |prefix: &str, cfg: &iceoryx2::service::static_config::publish_subscribe::StaticConfig| {
        let k = |leaf: &str| constant(&c, &format!("{prefix}_{leaf}"));
        assert_eq!(cfg.max_publishers(), k("MAX_PUBLISHERS"), "{prefix} max publishers");
        assert_eq!(cfg.max_subscribers(), k("MAX_SUBSCRIBERS"), "{prefix} max subscribers");
        assert_eq!(cfg.subscriber_max_buffer_size(), k("SUBSCRIBER_BUFFER"), "{prefix} buffer");
        assert_eq!(cfg.subscriber_max_borrowed_samples(), k("MAX_BORROWED"), "{prefix} borrowed");
        let history = c.get(&format!("{prefix}_HISTORY")).map_or(0, |v| v.parse().unwrap());
        assert_eq!(cfg.history_size(), history, "{prefix} history");
        assert!(cfg.has_safe_overflow(), "{prefix}: the Python side enables safe overflow");
    };
    expect("FRAMES", services::frames_service(&node, &names).unwrap().static_config());
    expect("DETECTIONS", services::detections_service(&node, &names).unwrap().static_config());
    expect("KEYFRAMES", services::keyframes_service(&node, &names).unwrap().static_config());
    expect("QUERIES", services::queries_service(&node, &names).unwrap().static_config());
    let expect_event = |prefix: &str, cfg: &iceoryx2::service::static_config::event::StaticConfig| {
        let k = |leaf: &str| constant(&c, &format!("{prefix}_{leaf}"));
        assert_eq!(cfg.max_notifiers(), k("MAX_NOTIFIERS"), "{prefix} max notifiers");
        assert_eq!(cfg.max_listeners(), k("MAX_LISTENERS"), "{prefix} max listeners");
    };
    expect_event("FRAMES_READY", services::frames_ready_service(&node, &names).unwrap().static_config());
    expect_event(
        "KEYFRAMES_READY",
        services::keyframes_ready_service(&node, &names).unwrap().static_config(),
    );
    expect_event(
        "DETECTIONS_READY",
        services::detections_ready_service(&node, &names).unwrap().static_config(),
    );
}
