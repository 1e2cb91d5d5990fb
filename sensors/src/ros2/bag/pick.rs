//! Picking what a source uses from a scanned [`Catalog`]: the colour and depth topics, the
//! camera's `CameraInfo` and intrinsics, the fixed and camera frames, where poses come from, and
//! the depth camera when depth is not registered to colour ([`plan`] → [`Plan`]).

use std::path::Path;

use super::{Catalog, ImageTopic, tf_topic};
use crate::ros2::msgs::{self, CameraInfo};
use crate::ros2::{Ros2Error, Ros2Options, SIM_IDS_TOPIC, images};
use crate::source::Intrinsics;

/// How poses are found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PoseSource {
    /// `/tf` (dynamic, the topics listed) and `/tf_static`.
    Tf,
    /// A pose topic; `/tf` ignored, `/tf_static` still used.
    Topic {
        /// The topic.
        topic: String,
        /// `nav_msgs/msg/Odometry` (else `PoseStamped`).
        odometry: bool,
        /// For `PoseStamped`: the frame whose pose it is.
        child_frame: String,
    },
}

/// The depth camera when depth is not registered to colour.
#[derive(Debug, Clone, PartialEq)]
pub struct Unregistered {
    /// The depth `CameraInfo` topic.
    pub info_topic: String,
    /// The depth image size.
    pub size_px: (u32, u32),
    /// Its intrinsics.
    pub intrinsics: Intrinsics,
    /// `color_from_depth` (static TF; identity for the same frame at another size).
    pub color_from_depth: nalgebra::Isometry3<f64>,
}

/// The topics and frames a source uses, decided from a [`Catalog`] and the options.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Colour topic.
    pub color: ImageTopic,
    /// Depth topic.
    pub depth: ImageTopic,
    /// Colour `CameraInfo` topic.
    pub info_topic: String,
    /// Colour intrinsics.
    pub intrinsics: Intrinsics,
    /// The camera's optical frame.
    pub camera_frame: String,
    /// The fixed frame.
    pub fixed_frame: String,
    /// Where poses come from.
    pub poses: PoseSource,
    /// `None`: depth is registered (same frame, same size).
    pub unregistered: Option<Unregistered>,
    /// Whether the bag carries simulation object ids.
    pub sim_ids: bool,
}

/// Image transport suffixes removed before taking a topic's namespace.
const TRANSPORTS: [&str; 4] = ["/compressed", "/compressedDepth", "/theora", "/zstd"];

/// The namespace of an image topic (`/camera/color/image_raw/compressed` → `/camera/color`).
pub fn namespace(topic: &str) -> &str {
    let mut t = topic;
    for s in TRANSPORTS {
        if let Some(stripped) = t.strip_suffix(s) {
            t = stripped;
            break;
        }
    }
    t.rsplit_once('/').map_or("", |(ns, _)| ns)
}

fn intrinsics_of(
    path: &Path,
    topic: &str,
    info: &CameraInfo,
    size: (u32, u32),
    rectified: bool,
) -> Result<Intrinsics, Ros2Error> {
    let camera =
        |detail: String| Ros2Error::Camera { path: path.to_owned(), detail: format!("{topic}: {detail}") };
    if info.binning_x > 1 || info.binning_y > 1 {
        return Err(camera(format!("binning {}x{} is not supported", info.binning_x, info.binning_y)));
    }
    let roi = info.roi;
    if roi.width != 0 && roi.height != 0 && (roi.width, roi.height) != (info.width, info.height) {
        return Err(camera(format!(
            "a region of interest ({}x{} at {},{}) is not supported",
            roi.width, roi.height, roi.x_offset, roi.y_offset
        )));
    }
    if info.width != 0 && info.height != 0 && (info.width, info.height) != size {
        return Err(camera(format!(
            "calibrated for {}x{} px, the images are {}x{} px",
            info.width, info.height, size.0, size.1
        )));
    }
    let distorted = info.d.iter().any(|d| d.abs() > 1e-12);
    if distorted && !rectified {
        return Err(camera(format!(
            "distortion {:?} {:?} is not zero; Vigil does not undistort: record rectified images \
             (image_proc's image_rect) and pass --ros2-rectified to use the projection matrix P",
            info.distortion_model, info.d
        )));
    }
    let k = if rectified {
        Intrinsics { fx_px: info.p[0], fy_px: info.p[5], cx_px: info.p[2], cy_px: info.p[6] }
    } else {
        Intrinsics { fx_px: info.k[0], fy_px: info.k[4], cx_px: info.k[2], cy_px: info.k[5] }
    };
    let ok =
        [k.fx_px, k.fy_px, k.cx_px, k.cy_px].iter().all(|v| v.is_finite()) && k.fx_px > 0.0 && k.fy_px > 0.0;
    if !ok {
        return Err(camera(format!(
            "intrinsics fx {} fy {} cx {} cy {} (from {}) are not a usable camera",
            k.fx_px,
            k.fy_px,
            k.cx_px,
            k.cy_px,
            if rectified { "P" } else { "K" }
        )));
    }
    Ok(k)
}

fn pick_info<'a>(
    c: &'a Catalog,
    image: &ImageTopic,
    named: Option<&str>,
) -> Result<Option<(&'a str, &'a CameraInfo)>, String> {
    if let Some(t) = named {
        return match c.camera_infos.get_key_value(t) {
            Some((k, v)) => Ok(Some((k.as_str(), v))),
            None => Err(format!(
                "camera-info topic {t} has no sensor_msgs/msg/CameraInfo message (CameraInfo topics: {})",
                c.camera_infos.keys().cloned().collect::<Vec<_>>().join(", ")
            )),
        };
    }
    let ns = namespace(&image.topic);
    if let Some((k, v)) = c.camera_infos.iter().find(|(k, _)| namespace(k) == ns) {
        return Ok(Some((k.as_str(), v)));
    }
    let same_frame: Vec<_> =
        c.camera_infos.iter().filter(|(_, v)| v.header.frame_id == image.frame_id).collect();
    Ok(match same_frame.as_slice() {
        [(k, v)] => Some((k.as_str(), v)),
        _ => None,
    })
}

fn pick_image<'a>(
    c: &'a Catalog,
    named: Option<&str>,
    depth: bool,
    path: &Path,
) -> Result<&'a ImageTopic, Ros2Error> {
    let kind = if depth { "depth" } else { "colour" };
    let topic_err = |detail: String| Ros2Error::Topic { path: path.to_owned(), detail };
    match named {
        Some(t) => match c.images.iter().find(|i| i.topic == t) {
            Some(i) => Ok(i),
            None => Err(topic_err(match c.topics.get(t) {
                Some((schema, enc)) => format!(
                    "{kind} topic {t} is {schema} ({enc}), not sensor_msgs/msg/Image or CompressedImage in CDR"
                ),
                None => format!("{kind} topic {t} is not in the bag (image topics: {})", c.describe_images()),
            })),
        },
        None => c.images.iter().find(|i| i.depth == depth).ok_or_else(|| {
            topic_err(format!(
                "no {kind} image topic found (image topics: {}; all topics: {}); name one with --ros2-{}-topic",
                c.describe_images(),
                c.describe_topics(),
                if depth { "depth" } else { "color" }
            ))
        }),
    }
}

/// Decides the topics and frames (see the module documentation); every refusal says why.
pub fn plan(path: &Path, c: &Catalog, opts: &Ros2Options) -> Result<Plan, Ros2Error> {
    let topic_err = |detail: String| Ros2Error::Topic { path: path.to_owned(), detail };
    let camera_err = |detail: String| Ros2Error::Camera { path: path.to_owned(), detail };
    for t in [&opts.color_topic, &opts.depth_topic].into_iter().flatten() {
        if let Some((_, enc)) = c.topics.get(t)
            && enc != "cdr"
        {
            return Err(topic_err(format!("topic {t} is encoded as {enc:?}, not ROS 2 CDR (a ROS 1 bag?)")));
        }
    }
    let color = pick_image(c, opts.color_topic.as_deref(), false, path)?.clone();
    let depth = pick_image(c, opts.depth_topic.as_deref(), true, path)?.clone();
    if color.depth {
        return Err(Ros2Error::Encoding {
            path: path.to_owned(),
            topic: color.topic,
            detail: format!("encoding {:?} is depth; a colour topic must be colour", color.encoding),
        });
    }
    if !depth.depth {
        return Err(Ros2Error::Encoding {
            path: path.to_owned(),
            topic: depth.topic,
            detail: format!(
                "encoding {:?} is not depth (depth: {}, or 16-bit PNG)",
                depth.encoding,
                images::DEPTH_ENCODINGS.join(", ")
            ),
        });
    }
    if !color.compressed && !images::COLOR_ENCODINGS.contains(&color.encoding.as_str()) {
        return Err(Ros2Error::Encoding {
            path: path.to_owned(),
            topic: color.topic,
            detail: format!(
                "encoding {:?} is not supported (colour: {})",
                color.encoding,
                images::COLOR_ENCODINGS.join(", ")
            ),
        });
    }
    if color.size_px.0 == 0 || color.size_px.1 == 0 {
        return Err(Ros2Error::Encoding {
            path: path.to_owned(),
            topic: color.topic,
            detail: format!("the first image ({:?}) does not decode", color.encoding),
        });
    }
    if u64::from(color.size_px.0) * u64::from(color.size_px.1) > crate::simple::MAX_PIXELS {
        return Err(camera_err(format!(
            "{}: {}x{} px exceeds {} pixels",
            color.topic,
            color.size_px.0,
            color.size_px.1,
            crate::simple::MAX_PIXELS
        )));
    }
    let (info_topic, info) = pick_info(c, &color, opts.camera_info_topic.as_deref())
        .map_err(&topic_err)?
        .ok_or_else(|| {
            topic_err(format!(
                "no sensor_msgs/msg/CameraInfo beside {} (looked for one in {:?}; CameraInfo topics: {}); name it \
                 with --ros2-camera-info-topic",
                color.topic,
                namespace(&color.topic),
                if c.camera_infos.is_empty() {
                    "none".to_owned()
                } else {
                    c.camera_infos.keys().cloned().collect::<Vec<_>>().join(", ")
                }
            ))
        })?;
    let intrinsics = intrinsics_of(path, info_topic, info, color.size_px, opts.rectified)?;
    let camera_frame = match (&opts.camera_frame, color.frame_id.as_str()) {
        (Some(f), _) => f.clone(),
        (None, "") => {
            return Err(camera_err(format!(
                "the colour images of {} have an empty frame_id; name the camera's optical frame with \
                 --ros2-camera-frame",
                color.topic
            )));
        }
        (None, f) => f.to_owned(),
    };

    let registered_frame = depth.frame_id == color.frame_id || depth.frame_id.is_empty();
    let unregistered = if registered_frame && depth.size_px == color.size_px {
        None
    } else {
        let why = if registered_frame {
            format!(
                "depth {} is {}x{} px, colour {} is {}x{} px",
                depth.topic, depth.size_px.0, depth.size_px.1, color.topic, color.size_px.0, color.size_px.1
            )
        } else {
            format!(
                "depth {} is in frame {:?}, colour {} in {:?} (not registered)",
                depth.topic, depth.frame_id, color.topic, color.frame_id
            )
        };
        let (dinfo_topic, dinfo) = match pick_info(c, &depth, opts.depth_info_topic.as_deref())
            .map_err(&topic_err)?
        {
            Some((t, i)) if t != info_topic || registered_frame => (t, i),
            _ => {
                return Err(camera_err(format!(
                    "{why}, and there is no CameraInfo of the depth camera to resample it with; record the \
                     registered depth (e.g. aligned_depth_to_color) or name it with --ros2-depth-info-topic"
                )));
            }
        };
        let dk = intrinsics_of(path, dinfo_topic, dinfo, depth.size_px, opts.rectified)?;
        let color_from_depth = if registered_frame {
            nalgebra::Isometry3::identity()
        } else {
            c.statics.lookup(&color.frame_id, &depth.frame_id, 0).map_err(|e| {
                camera_err(format!(
                    "{why}, and no extrinsic is available: /tf_static has no chain between the two frames ({e}); \
                     record the registered depth (e.g. aligned_depth_to_color) or the camera's static TF"
                ))
            })?
        };
        Some(Unregistered {
            info_topic: dinfo_topic.to_owned(),
            size_px: depth.size_px,
            intrinsics: dk,
            color_from_depth,
        })
    };

    let poses = match &opts.pose_topic {
        Some(t) => {
            let schema = c.topics.get(t).map(|(s, _)| s.as_str());
            let odometry = match schema {
                Some(msgs::ODOMETRY) => true,
                Some(msgs::POSE_STAMPED) => false,
                Some(other) => {
                    return Err(topic_err(format!(
                        "pose topic {t} is {other}, not geometry_msgs/msg/PoseStamped or nav_msgs/msg/Odometry"
                    )));
                }
                None => {
                    return Err(topic_err(format!(
                        "pose topic {t} is not in the bag (topics: {})",
                        c.describe_topics()
                    )));
                }
            };
            PoseSource::Topic {
                topic: t.clone(),
                odometry,
                child_frame: opts.pose_child_frame.clone().unwrap_or_else(|| camera_frame.clone()),
            }
        }
        None => {
            if !c.topics.iter().any(|(t, (s, _))| tf_topic(t, s).is_some()) {
                return Err(topic_err(format!(
                    "no /tf or /tf_static (tf2_msgs/msg/TFMessage) to take poses from, and no --ros2-pose-topic \
                     (topics: {})",
                    c.describe_topics()
                )));
            }
            PoseSource::Tf
        }
    };
    let fixed_frame = match (&opts.fixed_frame, &poses) {
        (Some(f), _) => f.clone(),
        (None, PoseSource::Topic { topic, .. }) => match c.pose_frames.get(topic).filter(|f| !f.is_empty()) {
            Some(f) => f.clone(),
            None => {
                return Err(topic_err(format!(
                    "the poses of {topic} name no frame; pass --ros2-fixed-frame"
                )));
            }
        },
        (None, PoseSource::Tf) => {
            if c.tf_frames.contains("map") {
                "map".to_owned()
            } else if c.tf_frames.contains("odom") {
                "odom".to_owned()
            } else {
                return Err(topic_err(format!(
                    "the TF tree has neither map nor odom (frames: {}); name the fixed frame with --ros2-fixed-frame",
                    c.tf_frames.iter().cloned().collect::<Vec<_>>().join(", ")
                )));
            }
        }
    };
    Ok(Plan {
        color,
        depth,
        info_topic: info_topic.to_owned(),
        intrinsics,
        camera_frame,
        fixed_frame,
        poses,
        unregistered,
        sim_ids: c.topics.contains_key(SIM_IDS_TOPIC),
    })
}
