//! Recordings and a live view of kitpick runs for Foxglove: what the mission
//! saw and did, on Foxglove's well-known schemas, written into an MCAP file
//! (`--record FILE.mcap`) and/or served over Foxglove's WebSocket protocol
//! (`--live ADDR`) while the run goes. Both come from the Foxglove SDK; this
//! crate only maps kitpick's types onto its messages.
//!
//! # Topics
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/tf` | `foxglove.FrameTransforms` | `odom` → `base` → `hand`; `base` → body cameras, `hand` → `hand_camera`, `hand_depth`; `odom` → racks, trolley → slots, detected markers |
//! | `/camera/<camera>/image` | `foxglove.RawImage` (`mono8`) | every greyscale image the mission used |
//! | `/camera/<camera>/calibration` | `foxglove.CameraCalibration` | its intrinsics (pinhole, rectified) |
//! | `/camera/hand/depth` | `foxglove.PointCloud` | every full depth frame it localized on, in `hand_depth` |
//! | `/localization/planes` | `foxglove.PointCloud` | the segmented surfaces, coloured by role |
//! | `/localization/scene` | `foxglove.SceneUpdate` | the container front's corners, the grasp axes, the planes' roles |
//! | `/localization/grasp` | `foxglove.PoseInFrame` | the estimated grasp pose, in `base` |
//! | `/localization/error` | JSON | translation (mm) and orientation (°) error against ground truth (simulation) |
//! | `/truth/grasp` | `foxglove.PoseInFrame` | the true grasp pose, in `base` (simulation) |
//! | `/base/path` | `foxglove.PosesInFrame` | the path the base drove since the last plan, in `odom` (every second and at each plan) |
//! | `/base/plan` | `foxglove.PosesInFrame` | the planned path, in `odom` |
//! | `/site` | `foxglove.SceneUpdate` | racks, trolley and slots from the site map |
//! | `/safety/<camera>/depth` | `foxglove.RawImage` (`16UC1`, mm) | the depth image in which a person was seen |
//! | `/safety/<camera>/calibration` | `foxglove.CameraCalibration` | its intrinsics |
//! | `/safety/<camera>/person` | `foxglove.ImageAnnotations` | the person's box and distance |
//! | `/safety/distance` | JSON | nearest person (m), whether the robot had to stop, why |
//! | `/journal` | `foxglove.Log` | every journal record, with its sequence number and hash |
//!
//! Timestamps are on the robot clock (seconds since its epoch as Unix
//! nanoseconds); a message's log time never runs backwards.

mod convert;
mod observer;
mod render;

pub use observer::MissionRecorder;
pub use render::RenderRecorder;

use foxglove::messages::{FrameTransform, FrameTransforms, Timestamp};
use foxglove::{Channel, Context, McapWriterHandle, RawChannel, Schema, WebSocketServerHandle};
use std::cell::{Cell, RefCell};
use std::collections::HashMap;
use std::fs::File;
use std::io::BufWriter;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;

pub use convert::{frame_transform, pose_msg};

/// What can go wrong setting up or closing a recording or live view.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The MCAP file could not be created.
    #[error("cannot create the recording {path}: {source}")]
    Create {
        /// The file.
        path: PathBuf,
        /// Why.
        source: foxglove::FoxgloveError,
    },
    /// The MCAP file could not be finished.
    #[error("cannot finish the recording {path}: {source}")]
    Close {
        /// The file.
        path: PathBuf,
        /// Why.
        source: foxglove::FoxgloveError,
    },
    /// The live view could not listen.
    #[error("cannot serve the live view on {addr}: {source}")]
    Serve {
        /// The address.
        addr: SocketAddr,
        /// Why.
        source: foxglove::FoxgloveError,
    },
}

/// Where a run's messages go: an MCAP file, a live WebSocket server, or both.
pub struct Sinks {
    ctx: Arc<Context>,
    mcap: Option<(PathBuf, McapWriterHandle<BufWriter<File>>)>,
    server: Option<WebSocketServerHandle>,
    /// Latest log time given (nanoseconds), so no topic's log time runs backwards.
    clock_ns: Cell<u64>,
    json: RefCell<HashMap<String, Arc<RawChannel>>>,
}

/// Robot clock seconds as nanoseconds (negative or non-finite times as 0).
pub fn nanos(stamp_s: f64) -> u64 {
    if stamp_s.is_finite() && stamp_s > 0.0 {
        (stamp_s * 1e9).round() as u64
    } else {
        0
    }
}

/// A message timestamp from robot clock seconds.
pub fn timestamp(stamp_s: f64) -> Timestamp {
    let ns = nanos(stamp_s);
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

impl Sinks {
    /// Opens the sinks: `record` writes an MCAP file (zstd chunks), `live`
    /// starts a Foxglove WebSocket server (its own threads; a slow or absent
    /// viewer loses old messages, never holds the run up).
    pub fn open(record: Option<&Path>, live: Option<SocketAddr>) -> Result<Self, RecordError> {
        let ctx = Context::new();
        let mcap = match record {
            Some(p) => {
                let opts = foxglove::McapWriteOptions::default()
                    .compression(Some(foxglove::McapCompression::Zstd))
                    .chunk_size(Some(4 * 1024 * 1024));
                let h = ctx
                    .mcap_writer_with_options(opts)
                    .create_new_buffered_file(p)
                    .map_err(|source| RecordError::Create {
                        path: p.to_path_buf(),
                        source,
                    })?;
                Some((p.to_path_buf(), h))
            }
            None => None,
        };
        let server = match live {
            Some(addr) => Some(
                ctx.websocket_server()
                    .name("kitpick")
                    .bind(addr.ip().to_string(), addr.port())
                    .start_blocking()
                    .map_err(|source| RecordError::Serve { addr, source })?,
            ),
            None => None,
        };
        Ok(Self {
            ctx,
            mcap,
            server,
            clock_ns: Cell::new(0),
            json: RefCell::new(HashMap::new()),
        })
    }

    /// The live view's port (the one chosen when asked for port 0).
    pub fn live_port(&self) -> Option<u16> {
        self.server.as_ref().map(WebSocketServerHandle::port)
    }

    /// A channel of a well-known schema on `topic`.
    pub fn channel<T: foxglove::Encode>(&self, topic: &str) -> Channel<T> {
        self.ctx.channel_builder(topic).build()
    }

    /// The log time for a message stamped `stamp_s`: the robot clock, held
    /// at the latest time already given so no topic runs backwards.
    pub fn log_time(&self, stamp_s: f64) -> u64 {
        let t = self.clock_ns.get().max(nanos(stamp_s));
        self.clock_ns.set(t);
        t
    }

    /// Logs `msg` on `ch` at robot time `stamp_s`.
    pub fn log<T: foxglove::Encode>(&self, ch: &Channel<T>, msg: &T, stamp_s: f64) {
        let t = self.log_time(stamp_s);
        ch.log_with_time(msg, t);
    }

    /// Logs a JSON value on `topic` (a JSON-schema'd channel named `schema`).
    pub fn log_json(
        &self,
        topic: &str,
        schema: &'static str,
        value: &serde_json::Value,
        stamp_s: f64,
    ) {
        let t = self.log_time(stamp_s);
        let mut json = self.json.borrow_mut();
        let ch = json.entry(topic.to_string()).or_insert_with(|| {
            self.ctx
                .channel_builder(topic)
                .message_encoding("json")
                .schema(Schema::new(
                    schema,
                    "jsonschema",
                    b"{\"type\":\"object\"}".to_vec(),
                ))
                .build_raw()
                .expect("a new topic")
        });
        let bytes = serde_json::to_vec(value).unwrap_or_default();
        ch.log_with_meta(&bytes, foxglove::PartialMetadata::with_log_time(t));
    }

    /// Publishes transforms on `/tf`.
    pub fn tf(&self, ch: &Channel<FrameTransforms>, transforms: Vec<FrameTransform>, stamp_s: f64) {
        if transforms.is_empty() {
            return;
        }
        self.log(ch, &FrameTransforms { transforms }, stamp_s);
    }

    /// Whether anyone receives `topic` now (the file always does; a live viewer when subscribed).
    pub fn wants<T: foxglove::Encode>(ch: &Channel<T>) -> bool {
        ch.has_sinks()
    }

    /// Finishes the file and stops the server.
    pub fn close(self) -> Result<(), RecordError> {
        if let Some(s) = self.server {
            // The server's own runtime finishes the shutdown; nothing of the run waits for it.
            s.stop().detach_all();
        }
        if let Some((path, h)) = self.mcap {
            h.close()
                .map_err(|source| RecordError::Close { path, source })?;
        }
        Ok(())
    }
}
