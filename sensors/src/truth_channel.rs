//! Simulation-only side channel from `vigil-sensor` to `vigil-sim-detector`: the per-pixel
//! object ids and the true pose of every frame (`<prefix>/sim/truth`), and the run's object
//! table as JSON (`<prefix>/sim/objects`, history 1 so a late detector still gets it).
//!
//! A real detector sees only the frames; the simulated one needs to know what each pixel shows
//! to imitate an open-vocabulary detector's hits and misses. Keeping this on its own services
//! leaves the production `frames` protocol untouched.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use ipc_types::services::{Ipc, ServiceError};
use ipc_types::{FrameLayout, ServiceNameError, ServiceNames};

use crate::classes::ObjectTable;
use crate::source::{FrameTruth, WorldFromCamera};

/// Version of [`SimTruthHeader`]'s layout.
pub const SIM_TRUTH_LAYOUT_VERSION: u32 = 1;
/// Largest object-table JSON, bytes.
pub const MAX_OBJECT_TABLE_BYTES: usize = 1 << 20;
/// Truth messages a subscriber queues (the detector keeps its own bounded ring of frames).
pub const TRUTH_SUBSCRIBER_BUFFER: usize = 8;

/// Header of one truth message; the payload is `width*height` u16 little-endian object ids.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vigil_SimTruthHeader")]
#[repr(C)]
pub struct SimTruthHeader {
    /// Must equal [`SIM_TRUTH_LAYOUT_VERSION`].
    pub layout_version: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Frame id of the frame this truth belongs to.
    pub frame_id: u64,
    /// Stream id of that frame.
    pub stream_id: u64,
    /// Version of the object table the ids refer to (increases when the table changes).
    pub object_table_version: u64,
    /// Id image width, pixels.
    pub width_px: u32,
    /// Id image height, pixels.
    pub height_px: u32,
    /// True camera centre in the world, metres.
    pub true_world_from_camera_translation_m: [f64; 3],
    /// True camera rotation, unit quaternion `x, y, z, w`.
    pub true_world_from_camera_quat_xyzw: [f64; 4],
}

const _: () = assert!(core::mem::size_of::<SimTruthHeader>() == 96);

impl Default for SimTruthHeader {
    fn default() -> Self {
        Self {
            layout_version: SIM_TRUTH_LAYOUT_VERSION,
            reserved: 0,
            frame_id: 0,
            stream_id: 0,
            object_table_version: 0,
            width_px: 0,
            height_px: 0,
            true_world_from_camera_translation_m: [0.0; 3],
            true_world_from_camera_quat_xyzw: [0.0, 0.0, 0.0, 1.0],
        }
    }
}

/// Header of the object-table message: the table's version; payload is its JSON.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("vigil_SimObjectsHeader")]
#[repr(C)]
pub struct SimObjectsHeader {
    /// Version, matching [`SimTruthHeader::object_table_version`].
    pub version: u64,
}

/// Errors of the truth channel.
#[derive(Debug, thiserror::Error)]
pub enum TruthError {
    /// Bad name.
    #[error(transparent)]
    Name(#[from] ServiceNameError),
    /// Service could not be opened.
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// An iceoryx2 port operation failed.
    #[error("iceoryx2 {0}")]
    Iceoryx(String),
    /// The id image does not match the layout.
    #[error("id image of {got} pixels, layout has {want}")]
    Size {
        /// Pixels given.
        got: usize,
        /// Pixels expected.
        want: usize,
    },
    /// Object table could not be encoded/decoded or is too large.
    #[error("object table: {0}")]
    Table(String),
}

fn names_of(names: &ServiceNames) -> Result<(ServiceName, ServiceName), TruthError> {
    let mk = |leaf: &str| {
        let full = format!("{}/sim/{leaf}", names.prefix());
        ServiceName::new(&full).map_err(|_| TruthError::Name(ServiceNameError::Rejected(full)))
    };
    Ok((mk("truth")?, mk("objects")?))
}

type TruthService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [u8], SimTruthHeader>;
type ObjectsService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [u8], SimObjectsHeader>;

fn services(node: &Node<Ipc>, names: &ServiceNames) -> Result<(TruthService, ObjectsService), TruthError> {
    let (truth, objects) = names_of(names)?;
    let iox = |what: &str, e: &dyn std::fmt::Debug| TruthError::Iceoryx(format!("{what}: {e:?}"));
    let t = node
        .service_builder(&truth)
        .publish_subscribe::<[u8]>()
        .user_header::<SimTruthHeader>()
        .max_publishers(2)
        .max_subscribers(2)
        .subscriber_max_buffer_size(TRUTH_SUBSCRIBER_BUFFER)
        .subscriber_max_borrowed_samples(2)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| iox("sim/truth service", &e))?;
    let o = node
        .service_builder(&objects)
        .publish_subscribe::<[u8]>()
        .user_header::<SimObjectsHeader>()
        .max_publishers(2)
        .max_subscribers(2)
        .subscriber_max_buffer_size(2)
        .subscriber_max_borrowed_samples(1)
        .history_size(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| iox("sim/objects service", &e))?;
    Ok((t, o))
}

/// Sensor side.
pub struct TruthPublisher {
    truth: Publisher<Ipc, [u8], SimTruthHeader>,
    objects: Publisher<Ipc, [u8], SimObjectsHeader>,
    layout: FrameLayout,
    table_version: u64,
}

impl TruthPublisher {
    /// Opens both services for frames of `layout`.
    pub fn new(node: &Node<Ipc>, names: &ServiceNames, layout: FrameLayout) -> Result<Self, TruthError> {
        let (t, o) = services(node, names)?;
        let pixels = layout.width_px as usize * layout.height_px as usize;
        let truth = t
            .publisher_builder()
            .initial_max_slice_len(pixels * 2)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| TruthError::Iceoryx(format!("truth publisher: {e:?}")))?;
        let objects = o
            .publisher_builder()
            .initial_max_slice_len(4096)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| TruthError::Iceoryx(format!("objects publisher: {e:?}")))?;
        Ok(Self { truth, objects, layout, table_version: 0 })
    }

    /// Publishes a (new) object table; later truth messages refer to its version.
    pub fn publish_objects(&mut self, table: &ObjectTable) -> Result<u64, TruthError> {
        let json = serde_json::to_vec(table).map_err(|e| TruthError::Table(e.to_string()))?;
        if json.len() > MAX_OBJECT_TABLE_BYTES {
            return Err(TruthError::Table(format!("{} bytes exceeds {MAX_OBJECT_TABLE_BYTES}", json.len())));
        }
        self.table_version += 1;
        let mut sample = self
            .objects
            .loan_slice_uninit(json.len())
            .map_err(|e| TruthError::Iceoryx(format!("objects loan: {e:?}")))?
            .write_from_slice(&json);
        sample.user_header_mut().version = self.table_version;
        sample.send().map_err(|e| TruthError::Iceoryx(format!("objects send: {e:?}")))?;
        Ok(self.table_version)
    }

    /// Publishes the truth of one frame.
    pub fn publish(
        &mut self,
        frame_id: u64,
        stream_id: u64,
        truth: &FrameTruth<'_>,
    ) -> Result<(), TruthError> {
        let want = self.layout.width_px as usize * self.layout.height_px as usize;
        if truth.object_ids.len() != want {
            return Err(TruthError::Size { got: truth.object_ids.len(), want });
        }
        let ids = truth.object_ids;
        let mut sample = self
            .truth
            .loan_slice_uninit(want * 2)
            .map_err(|e| TruthError::Iceoryx(format!("truth loan: {e:?}")))?
            .write_from_fn(|i| {
                let b = ids[i / 2].to_le_bytes();
                b[i % 2]
            });
        *sample.user_header_mut() = SimTruthHeader {
            frame_id,
            stream_id,
            object_table_version: self.table_version,
            width_px: self.layout.width_px,
            height_px: self.layout.height_px,
            true_world_from_camera_translation_m: truth.world_from_camera.translation_m(),
            true_world_from_camera_quat_xyzw: truth.world_from_camera.quat_xyzw(),
            ..SimTruthHeader::default()
        };
        sample.send().map_err(|e| TruthError::Iceoryx(format!("truth send: {e:?}")))?;
        // iceoryx2 hands a late subscriber the history (the object table) only when the
        // publisher next updates its connections: a detector (re)started mid-stream would
        // otherwise never get the table and answer no keyframe.
        if let Err(e) = self.objects.update_connections() {
            tracing::debug!("object table connection update failed: {e:?}");
        }
        Ok(())
    }
}

/// One received truth message, copied out of shared memory.
#[derive(Debug, Clone, PartialEq)]
pub struct ReceivedTruth {
    /// The header.
    pub header: SimTruthHeader,
    /// Object id per pixel.
    pub object_ids: Vec<u16>,
}

impl ReceivedTruth {
    /// The true pose.
    pub fn true_pose(&self) -> WorldFromCamera {
        WorldFromCamera::from_parts(
            self.header.true_world_from_camera_translation_m,
            self.header.true_world_from_camera_quat_xyzw,
        )
    }
}

/// Detector side.
pub struct TruthSubscriber {
    truth: Subscriber<Ipc, [u8], SimTruthHeader>,
    objects: Subscriber<Ipc, [u8], SimObjectsHeader>,
}

impl TruthSubscriber {
    /// Opens both services.
    pub fn new(node: &Node<Ipc>, names: &ServiceNames) -> Result<Self, TruthError> {
        let (t, o) = services(node, names)?;
        let truth = t
            .subscriber_builder()
            .buffer_size(TRUTH_SUBSCRIBER_BUFFER)
            .create()
            .map_err(|e| TruthError::Iceoryx(format!("truth subscriber: {e:?}")))?;
        let objects = o
            .subscriber_builder()
            .buffer_size(2)
            .create()
            .map_err(|e| TruthError::Iceoryx(format!("objects subscriber: {e:?}")))?;
        Ok(Self { truth, objects })
    }

    /// The newest object table published since the last call, with its version.
    pub fn receive_objects(&self) -> Result<Option<(u64, ObjectTable)>, TruthError> {
        let mut newest = None;
        while let Some(s) =
            self.objects.receive().map_err(|e| TruthError::Iceoryx(format!("objects receive: {e:?}")))?
        {
            let table: ObjectTable =
                serde_json::from_slice(s.payload()).map_err(|e| TruthError::Table(e.to_string()))?;
            newest = Some((s.user_header().version, table));
        }
        Ok(newest)
    }

    /// The next truth message, validated against its header; `Ok(None)` when none waits.
    pub fn receive(&self) -> Result<Option<ReceivedTruth>, TruthError> {
        let Some(s) =
            self.truth.receive().map_err(|e| TruthError::Iceoryx(format!("truth receive: {e:?}")))?
        else {
            return Ok(None);
        };
        let header = *s.user_header();
        let want = header.width_px as usize * header.height_px as usize;
        if header.layout_version != SIM_TRUTH_LAYOUT_VERSION || s.payload().len() != want * 2 {
            return Err(TruthError::Size { got: s.payload().len() / 2, want });
        }
        let object_ids = s.payload().chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect();
        Ok(Some(ReceivedTruth { header, object_ids }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::classes::{ChangeKind, ObjectClass, ObjectInfo};

    #[test]
    fn round_trip_in_process() {
        let node =
            NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<Ipc>().unwrap();
        let names = ServiceNames::new(&format!("vigil/test-truth-{}", std::process::id())).unwrap();
        let layout = FrameLayout { width_px: 8, height_px: 4 };
        let sub = TruthSubscriber::new(&node, &names).unwrap();
        let mut publ = TruthPublisher::new(&node, &names, layout).unwrap();
        let table = ObjectTable {
            objects: vec![ObjectInfo {
                id: 1,
                name: "mug-1".into(),
                class: ObjectClass::Mug,
                depicts: None,
                centre_world_m: [0.0; 3],
                extent_m: [0.1; 3],
                yaw_rad: 0.0,
                change: ChangeKind::Added,
            }],
        };
        assert_eq!(publ.publish_objects(&table).unwrap(), 1);
        let ids: Vec<u16> = (0..32).map(|i| i as u16 * 1000).collect();
        let pose = WorldFromCamera::from_parts([1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0]);
        publ.publish(5, 9, &FrameTruth { object_ids: &ids, world_from_camera: pose }).unwrap();
        let (v, t) = sub.receive_objects().unwrap().unwrap();
        assert_eq!((v, t), (1, table));
        let got = sub.receive().unwrap().unwrap();
        assert_eq!(got.object_ids, ids);
        assert_eq!(got.header.frame_id, 5);
        assert_eq!(got.true_pose(), pose);
        assert!(publ.publish(6, 9, &FrameTruth { object_ids: &ids[..3], world_from_camera: pose }).is_err());
    }
}
