//! One frame for each kind of lie, published into the real agent process: each is rejected
//! with its own reason and counted, good frames around them still pass, and the agent lives.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use iceoryx2::prelude::*;
use ipc_types::services::Ipc;
use ipc_types::{FrameHeader, FrameLayout, ServiceNames};
use sensors::publish::FramePublisher;
use tests::{start_agent, status_when, unique_prefix};

const W: u32 = 64;
const H: u32 = 48;

fn good(frame_id: u64) -> (FrameHeader, Vec<u8>) {
    let layout = FrameLayout { width_px: W, height_px: H };
    let mut h = FrameHeader {
        frame_id,
        stream_id: 0xfeed,
        fx_px: 50.0,
        fy_px: 50.0,
        cx_px: 31.5,
        cy_px: 23.5,
        world_from_camera_translation_m: [frame_id as f64, 0.0, 1.2],
        ..FrameHeader::default()
    };
    layout.apply(&mut h);
    let payload: Vec<u8> = (0..layout.payload_len()).map(|i| (i * 7 + frame_id as usize) as u8).collect();
    h.payload_crc32 = crc32fast::hash(&payload);
    (h, payload)
}

#[test]
fn each_kind_of_lie_is_rejected_and_counted() {
    let prefix = unique_prefix("lies");
    let (mut agent, client) = start_agent(&prefix, &[]);
    let node = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<Ipc>().unwrap();
    let names = ServiceNames::new(&prefix).unwrap();
    let layout = FrameLayout { width_px: W, height_px: H };
    let mut publisher = FramePublisher::new(&node, &names, layout, 0xfeed, 0).unwrap();

    let mut frames: Vec<(FrameHeader, Vec<u8>, Option<&str>)> = Vec::new();
    let mut id = 0u64;
    let mut next = |f: &dyn Fn(&mut FrameHeader, &mut Vec<u8>), reason: Option<&'static str>| {
        let (mut h, mut p) = good(id);
        id += 1;
        f(&mut h, &mut p);
        frames.push((h, p, reason));
    };
    next(&|_, _| {}, None);
    next(&|h, _| h.layout_version = ipc_types::LAYOUT_VERSION + 1, Some("layout_version"));
    next(&|h, _| h.color_format = 9, Some("color_format"));
    next(&|h, _| h.depth_format = 9, Some("depth_format"));
    next(&|h, _| h.height_px = 0, Some("dimensions"));
    next(&|h, _| h.depth_len_bytes -= 2, Some("length_mismatch"));
    next(&|_, p| p.truncate(p.len() / 2), Some("region_out_of_bounds"));
    next(&|h, _| h.depth_offset_bytes = u64::MAX - 3, Some("region_out_of_bounds"));
    next(&|h, _| h.depth_offset_bytes = 16, Some("region_overlap"));
    next(&|h, _| h.world_from_camera_translation_m[1] = f64::NAN, Some("non_finite_pose"));
    next(&|h, _| h.world_from_camera_quat_xyzw = [0.1, 0.0, 0.0, 1.0], Some("non_unit_quaternion"));
    next(&|h, _| h.fy_px = 0.0, Some("intrinsics"));
    next(&|h, _| h.depth_m_per_unit = f64::NAN, Some("depth_scale"));
    next(&|_, p| p[100] ^= 0x40, Some("checksum"));
    next(&|_, _| {}, None);
    // A replayed old frame id of the same stream.
    next(&|h, _| h.frame_id = 3, Some("stale_frame_id"));
    next(&|_, _| {}, None);

    for (h, p, _) in &frames {
        publisher.publish_raw(*h, p).unwrap();
        // Stay well inside the subscriber buffer so nothing is lost to overflow.
        std::thread::sleep(Duration::from_millis(15));
    }
    let total = frames.len() as u64;
    let s = status_when(&client, Duration::from_secs(10), |s| s.frames_received >= total);
    assert_eq!(s.frames_received, total, "{s:?}");
    let good_count = frames.iter().filter(|f| f.2.is_none()).count() as u64;
    assert_eq!(s.frames_accepted, good_count);
    for (h, _, reason) in &frames {
        if let Some(r) = reason {
            let want = frames.iter().filter(|f| f.2 == Some(*r)).count() as u64;
            assert_eq!(s.rejected(r), want, "reason {r} (frame {})", h.frame_id);
        }
    }
    assert_eq!(s.rejected_total(), total - good_count);
    assert!(agent.running());
}
