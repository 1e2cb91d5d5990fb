//! The ROS 2 messages a bag source reads and `export-ros2` writes, as serde types for
//! `cdr-encoding`, with their `ros2msg` definitions (the MCAP schema data a reader such as
//! `mcap-ros2-support` needs to decode them without a ROS installation).
//!
//! Image payloads borrow from the message buffer ([`Bytes`]): a 1 MB image is neither parsed
//! element by element nor copied before it is converted into the frame.
//!
//! # Wire format
//! A ROS 2 MCAP message is a 4-byte CDR encapsulation header (`00 01 00 00` for little-endian
//! plain CDR, `00 00 00 00` for big-endian) followed by the CDR body; alignment counts from the
//! start of the body. Other encapsulations (XCDR2, parameter lists) are refused by
//! [`decode`]. Only the leading fields a source needs are declared for `nav_msgs/Odometry`:
//! CDR is read front to back and the rest of the buffer is ignored.

use byteorder::{BigEndian, LittleEndian};
use serde::{Deserialize, Serialize};

/// `sensor_msgs/msg/Image`.
pub const IMAGE: &str = "sensor_msgs/msg/Image";
/// `sensor_msgs/msg/CompressedImage`.
pub const COMPRESSED_IMAGE: &str = "sensor_msgs/msg/CompressedImage";
/// `sensor_msgs/msg/CameraInfo`.
pub const CAMERA_INFO: &str = "sensor_msgs/msg/CameraInfo";
/// `tf2_msgs/msg/TFMessage`.
pub const TF_MESSAGE: &str = "tf2_msgs/msg/TFMessage";
/// `geometry_msgs/msg/PoseStamped`.
pub const POSE_STAMPED: &str = "geometry_msgs/msg/PoseStamped";
/// `nav_msgs/msg/Odometry`.
pub const ODOMETRY: &str = "nav_msgs/msg/Odometry";
/// `std_msgs/msg/String` (Vigil's simulation object table travels as one).
pub const STRING: &str = "std_msgs/msg/String";

/// The schema name without the `/msg/` infix some converters drop (`sensor_msgs/Image`).
pub fn canonical_schema(name: &str) -> String {
    match name.split_once('/') {
        Some((pkg, ty)) if !ty.contains('/') => format!("{pkg}/msg/{ty}"),
        _ => name.to_owned(),
    }
}

/// A byte sequence (`uint8[]`), borrowed when decoding and written in one piece when encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Bytes<'a>(pub &'a [u8]);

impl Serialize for Bytes<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(self.0)
    }
}

impl<'de: 'a, 'a> Deserialize<'de> for Bytes<'a> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        <&'de [u8]>::deserialize(d).map(Bytes)
    }
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Time {
    /// Seconds (signed in ROS 2).
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch; `None` for negative or malformed stamps.
    pub fn to_ns(self) -> Option<u64> {
        if self.sec < 0 || self.nanosec >= 1_000_000_000 {
            return None;
        }
        Some(self.sec as u64 * 1_000_000_000 + u64::from(self.nanosec))
    }

    /// The stamp of `ns` nanoseconds since the epoch; `None` past 2038 (`sec` is an `i32`).
    pub fn from_ns(ns: u64) -> Option<Self> {
        let sec = i32::try_from(ns / 1_000_000_000).ok()?;
        Some(Self { sec, nanosec: (ns % 1_000_000_000) as u32 })
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Header {
    /// Capture time.
    pub stamp: Time,
    /// The coordinate frame of the data.
    pub frame_id: String,
}

/// `sensor_msgs/msg/Image`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Image<'a> {
    /// Stamp and optical frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding (`rgb8`, `16UC1`, ...).
    pub encoding: String,
    /// Whether multi-byte samples are big-endian.
    pub is_bigendian: u8,
    /// Bytes per row.
    pub step: u32,
    /// Pixels, `step * height` bytes.
    #[serde(borrow)]
    pub data: Bytes<'a>,
}

/// `sensor_msgs/msg/CompressedImage`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage<'a> {
    /// Stamp and optical frame.
    pub header: Header,
    /// `jpeg`, `png`, or image_transport's `"<encoding>; <codec> compressed <encoding>"` /
    /// `"16UC1; compressedDepth png"`.
    pub format: String,
    /// The compressed image.
    #[serde(borrow)]
    pub data: Bytes<'a>,
}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct RegionOfInterest {
    /// Left column.
    pub x_offset: u32,
    /// Top row.
    pub y_offset: u32,
    /// Rows (0 = full image).
    pub height: u32,
    /// Columns (0 = full image).
    pub width: u32,
    /// Whether the region is rectified.
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Stamp and optical frame.
    pub header: Header,
    /// Calibrated image rows.
    pub height: u32,
    /// Calibrated image columns.
    pub width: u32,
    /// `plumb_bob`, `rational_polynomial`, `equidistant`, ...
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Intrinsics of the raw image, row-major 3×3.
    pub k: [f64; 9],
    /// Rectification rotation, row-major 3×3.
    pub r: [f64; 9],
    /// Projection of the rectified image, row-major 3×4.
    pub p: [f64; 12],
    /// Horizontal binning (0 or 1 = none).
    pub binning_x: u32,
    /// Vertical binning.
    pub binning_y: u32,
    /// Region of interest.
    pub roi: RegionOfInterest,
}

/// `geometry_msgs/msg/Vector3` and `geometry_msgs/msg/Point` (same layout).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

/// `geometry_msgs/msg/Transform` and `geometry_msgs/msg/WorldFromCamera` (same layout).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Transform {
    /// Translation (`position` of a pose).
    pub translation: Vector3,
    /// Rotation (`orientation` of a pose).
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`: `parent_from_child`, parent = `header.frame_id`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    /// Stamp and parent frame.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// The child frame's pose in the parent frame.
    pub transform: Transform,
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    /// Stamp and the frame the pose is expressed in.
    pub header: Header,
    /// The pose.
    pub pose: Transform,
}

/// The leading fields of `nav_msgs/msg/Odometry` (header, child frame, `pose.pose`); the
/// covariances and the twist that follow are not read.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct OdometryPose {
    /// Stamp and the frame the pose is expressed in (`odom`).
    pub header: Header,
    /// The frame whose pose it is (`base_link`).
    pub child_frame_id: String,
    /// `pose.pose`.
    pub pose: Transform,
}

/// `std_msgs/msg/String`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StringMsg {
    /// The text.
    pub data: String,
}

/// Why a message did not decode.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    /// Fewer than the 4 bytes of the encapsulation header.
    #[error("message of {0} bytes has no CDR encapsulation header")]
    Short(usize),
    /// Not plain CDR.
    #[error(
        "CDR encapsulation {0:#06x} is not supported (plain CDR only: 0x0000 big-endian, 0x0001 \
         little-endian; XCDR2 and parameter lists are not)"
    )]
    Encapsulation(u16),
    /// The body does not match the type.
    #[error("malformed CDR: {0}")]
    Body(#[from] cdr_encoding::Error),
}

/// Decodes a ROS 2 message (encapsulation header + CDR body).
pub fn decode<'a, T: Deserialize<'a>>(data: &'a [u8]) -> Result<T, CdrError> {
    let (head, body) = data.split_at_checked(4).ok_or(CdrError::Short(data.len()))?;
    match u16::from_be_bytes([head[0], head[1]]) {
        0x0000 => Ok(cdr_encoding::from_bytes::<T, BigEndian>(body)?.0),
        0x0001 => Ok(cdr_encoding::from_bytes::<T, LittleEndian>(body)?.0),
        other => Err(CdrError::Encapsulation(other)),
    }
}

/// Encodes a ROS 2 message as little-endian plain CDR with its encapsulation header.
pub fn encode<T: Serialize>(msg: &T, size_hint: usize) -> Result<Vec<u8>, CdrError> {
    let body = cdr_encoding::to_vec_with_size_hint::<T, LittleEndian>(msg, size_hint)?;
    let mut out = Vec::with_capacity(body.len() + 4);
    out.extend_from_slice(&[0, 1, 0, 0]);
    out.extend_from_slice(&body);
    Ok(out)
}

const SEP: &str = "================================================================================\n";

fn with_deps(main: &str, deps: &[(&str, &str)]) -> String {
    let mut s = main.to_owned();
    for (name, text) in deps {
        s.push_str(SEP);
        s.push_str("MSG: ");
        s.push_str(name);
        s.push('\n');
        s.push_str(text);
    }
    s
}

const TIME_DEF: (&str, &str) = ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n");
const HEADER_DEF: (&str, &str) = ("std_msgs/Header", "builtin_interfaces/Time stamp\nstring frame_id\n");

/// The `ros2msg` schema text of `schema` (one of the constants above that export writes).
pub fn definition(schema: &str) -> Option<String> {
    Some(match schema {
        IMAGE => with_deps(
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n\
             uint32 step\nuint8[] data\n",
            &[HEADER_DEF, TIME_DEF],
        ),
        COMPRESSED_IMAGE => {
            with_deps("std_msgs/Header header\nstring format\nuint8[] data\n", &[HEADER_DEF, TIME_DEF])
        }
        CAMERA_INFO => with_deps(
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\n\
             float64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\n\
             RegionOfInterest roi\n",
            &[
                HEADER_DEF,
                TIME_DEF,
                (
                    "sensor_msgs/RegionOfInterest",
                    "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n",
                ),
            ],
        ),
        TF_MESSAGE => with_deps(
            "geometry_msgs/TransformStamped[] transforms\n",
            &[
                (
                    "geometry_msgs/TransformStamped",
                    "std_msgs/Header header\nstring child_frame_id\nTransform transform\n",
                ),
                HEADER_DEF,
                TIME_DEF,
                ("geometry_msgs/Transform", "Vector3 translation\nQuaternion rotation\n"),
                ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n"),
                ("geometry_msgs/Quaternion", "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"),
            ],
        ),
        STRING => "string data\n".to_owned(),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_round_trip_borrows_the_pixels() {
        let pixels = [1u8, 2, 3, 4, 5, 6];
        let img = Image {
            header: Header { stamp: Time { sec: 5, nanosec: 7 }, frame_id: "cam".into() },
            height: 1,
            width: 2,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: 6,
            data: Bytes(&pixels),
        };
        let wire = encode(&img, 64).unwrap();
        assert_eq!(&wire[..4], &[0, 1, 0, 0]);
        let back: Image<'_> = decode(&wire).unwrap();
        assert_eq!(back, img);
        // The pixels are a slice of the wire buffer, not a copy.
        let at = wire.len() - pixels.len();
        assert_eq!(back.data.0.as_ptr(), wire[at..].as_ptr());
    }

    /// A `std_msgs/Header` as the ROS 2 middleware writes it (little-endian), byte by byte.
    #[test]
    fn header_matches_the_wire_layout() {
        let wire = [
            0, 1, 0, 0, // encapsulation
            10, 0, 0, 0, // sec
            20, 0, 0, 0, // nanosec
            4, 0, 0, 0, b'm', b'a', b'p', 0, // frame_id with its terminator
        ];
        let h: Header = decode(&wire).unwrap();
        assert_eq!(h, Header { stamp: Time { sec: 10, nanosec: 20 }, frame_id: "map".into() });
        // Big-endian.
        let be = [0, 0, 0, 0, 0, 0, 0, 10, 0, 0, 0, 20, 0, 0, 0, 1, 0];
        let h: Header = decode(&be).unwrap();
        assert_eq!(h.stamp, Time { sec: 10, nanosec: 20 });
    }

    #[test]
    fn bad_buffers_are_errors() {
        assert!(matches!(decode::<Header>(&[0, 1]), Err(CdrError::Short(2))));
        assert!(matches!(decode::<Header>(&[0, 7, 0, 0, 1]), Err(CdrError::Encapsulation(7))));
        let e = decode::<Image<'_>>(&[0, 1, 0, 0, 1, 2, 3]).unwrap_err();
        assert!(e.to_string().starts_with("malformed CDR"), "{e}");
        // A sequence length past the end of the buffer.
        let wire = [0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0xff, 0xff, 0xff, 0x7f];
        assert!(decode::<CompressedImage<'_>>(&wire).is_err());
    }

    #[test]
    fn odometry_prefix_ignores_the_covariances() {
        #[derive(Serialize)]
        struct Full {
            header: Header,
            child_frame_id: String,
            pose: Transform,
            covariance: Vec<f64>,
        }
        let full = Full {
            header: Header { stamp: Time { sec: 1, nanosec: 0 }, frame_id: "odom".into() },
            child_frame_id: "base_link".into(),
            pose: Transform {
                translation: Vector3 { x: 1.0, y: 2.0, z: 3.0 },
                rotation: Quaternion { w: 1.0, ..Quaternion::default() },
            },
            covariance: vec![0.5; 36],
        };
        let o: OdometryPose = decode(&encode(&full, 512).unwrap()).unwrap();
        assert_eq!((o.child_frame_id.as_str(), o.pose.translation.y), ("base_link", 2.0));
    }

    mod prop {
        use proptest::prelude::*;

        use super::super::*;

        proptest! {
            /// Whatever a damaged bag holds, decoding returns an error or a value: never a panic
            /// (nor an allocation the buffer cannot back).
            #[test]
            fn arbitrary_bytes_never_panic(data in proptest::collection::vec(any::<u8>(), 0..256)) {
                let mut wire = vec![0u8, 1, 0, 0];
                wire.extend_from_slice(&data);
                let _ = decode::<Image<'_>>(&wire);
                let _ = decode::<CompressedImage<'_>>(&wire);
                let _ = decode::<CameraInfo>(&wire);
                let _ = decode::<TfMessage>(&wire);
                let _ = decode::<OdometryPose>(&wire);
                let _ = decode::<Header>(&data);
            }

            #[test]
            fn transforms_round_trip(
                sec in 0i32..i32::MAX,
                nanosec in 0u32..1_000_000_000,
                frames in proptest::collection::vec("[a-z_/]{0,12}", 1..4),
                v in proptest::array::uniform7(-1e6f64..1e6),
            ) {
                let t = Transform {
                    translation: Vector3 { x: v[0], y: v[1], z: v[2] },
                    rotation: Quaternion { x: v[3], y: v[4], z: v[5], w: v[6] },
                };
                let msg = TfMessage {
                    transforms: frames
                        .iter()
                        .map(|f| TransformStamped {
                            header: Header { stamp: Time { sec, nanosec }, frame_id: f.clone() },
                            child_frame_id: format!("{f}_child"),
                            transform: t,
                        })
                        .collect(),
                };
                let back: TfMessage = decode(&encode(&msg, 256).unwrap()).unwrap();
                prop_assert_eq!(back, msg);
            }
        }
    }

    #[test]
    fn stamps() {
        assert_eq!(Time { sec: 2, nanosec: 5 }.to_ns(), Some(2_000_000_005));
        assert_eq!(Time { sec: -1, nanosec: 5 }.to_ns(), None);
        assert_eq!(Time { sec: 1, nanosec: 1_000_000_000 }.to_ns(), None);
        assert_eq!(Time::from_ns(2_000_000_005), Some(Time { sec: 2, nanosec: 5 }));
        assert_eq!(Time::from_ns(u64::MAX), None);
        assert_eq!(canonical_schema("sensor_msgs/Image"), IMAGE);
        assert_eq!(canonical_schema(IMAGE), IMAGE);
    }
}
