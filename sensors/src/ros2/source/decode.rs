//! Decoding one complete colour–depth pair straight into the caller's buffers: the image
//! encodings, depth passed through when registered or reprojected into the colour camera when
//! not, the simulation ids, and the counting of damaged images (which skips the frame).

use tracing::warn;

use super::{Pair, Ros2Source, should_log};
use crate::ros2::Ros2Error;
use crate::ros2::images::{self, DepthCamera, ImageError};
use crate::ros2::msgs::{self, CompressedImage, Image};

impl Ros2Source {
    fn encoding_error(&self, topic: &str, detail: String) -> Ros2Error {
        Ros2Error::Encoding { path: self.path.clone(), topic: topic.to_owned(), detail }
    }

    /// Decodes a pair into the buffers: `Ok(false)` when an image is damaged (counted).
    pub(super) fn decode(&mut self, p: &Pair, color: &mut [u8], depth: &mut [u8]) -> Result<bool, Ros2Error> {
        let want = (self.layout.width_px, self.layout.height_px);
        let color_topic = self.plan.color.topic.clone();
        let depth_topic = self.plan.depth.topic.clone();
        let c = if self.plan.color.compressed {
            msgs::decode::<CompressedImage<'_>>(&p.color)
                .map(|img| images::compressed_color(&img, want, color))
        } else {
            msgs::decode::<Image<'_>>(&p.color).map(|img| images::raw_color(&img, want, color))
        };
        let d = if self.plan.depth.compressed {
            msgs::decode::<CompressedImage<'_>>(&p.depth)
                .map(|img| images::compressed_depth(&img, &mut self.depth_mm))
        } else {
            msgs::decode::<Image<'_>>(&p.depth)
                .map(|img| images::raw_depth(&img, &mut self.depth_mm).map(|()| (img.width, img.height)))
        };
        let mut damaged = |topic: &str, what: String| {
            self.counters.bad_images += 1;
            if should_log(self.counters.bad_images) {
                warn!(
                    topic,
                    stamp_ns = p.stamp_ns,
                    count = self.counters.bad_images,
                    "image skipped: {what}"
                );
            }
        };
        let depth_size = match (c, d) {
            (Err(e), _) => {
                damaged(&color_topic, e.to_string());
                return Ok(false);
            }
            (_, Err(e)) => {
                damaged(&depth_topic, e.to_string());
                return Ok(false);
            }
            (Ok(Err(ImageError::Unsupported(u))), _) => return Err(self.encoding_error(&color_topic, u)),
            (_, Ok(Err(ImageError::Unsupported(u)))) => return Err(self.encoding_error(&depth_topic, u)),
            (Ok(Err(e)), _) => {
                damaged(&color_topic, e.to_string());
                return Ok(false);
            }
            (_, Ok(Err(e))) => {
                damaged(&depth_topic, e.to_string());
                return Ok(false);
            }
            (Ok(Ok(())), Ok(Ok(size))) => size,
        };
        match &self.plan.unregistered {
            None if depth_size == want => {
                for (o, v) in depth.chunks_exact_mut(2).zip(&self.depth_mm) {
                    o.copy_from_slice(&v.to_le_bytes());
                }
            }
            Some(u) if depth_size == u.size_px => {
                let cam = DepthCamera {
                    size_px: u.size_px,
                    intrinsics: u.intrinsics,
                    color_from_depth: u.color_from_depth,
                };
                images::reproject(&self.depth_mm, &cam, &self.plan.intrinsics, want, &mut self.zbuf, depth);
            }
            _ => {
                let stream = self.plan.unregistered.as_ref().map_or(want, |u| u.size_px);
                damaged(
                    &depth_topic,
                    format!(
                        "image is {}x{} px, the stream is {}x{} px",
                        depth_size.0, depth_size.1, stream.0, stream.1
                    ),
                );
                return Ok(false);
            }
        }
        // Simulation ids: exact size or none.
        let ids_ok = p.ids.as_ref().is_some_and(|ids| {
            msgs::decode::<Image<'_>>(ids).is_ok_and(|img| {
                (img.width, img.height) == want && images::raw_depth(&img, &mut self.depth_mm).is_ok()
            })
        });
        if ids_ok && self.depth_mm.len() == self.truth_ids.len() {
            self.truth_ids.copy_from_slice(&self.depth_mm);
        } else if self.objects.is_some() {
            self.truth_ids.fill(0);
        }
        Ok(true)
    }
}
