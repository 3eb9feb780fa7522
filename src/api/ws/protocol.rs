//! The WebSocket wire protocol (docs/websocket.md): JSON text messages for control and results,
//! binary messages for frames behind a 36-byte little-endian header.

use serde::{Deserialize, Serialize};

use crate::api::error::ErrorType;
use crate::api::schema::GroundResponse;
use crate::camera::Intrinsics;

/// First four bytes of every frame message.
pub(crate) const MAGIC: &[u8; 4] = b"ZSGF";
/// Header version this server reads.
pub(crate) const VERSION: u8 = 1;
/// Header length in bytes.
pub(crate) const HEADER_LEN: usize = 36;

/// How the RGB part is encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum RgbEncoding {
    /// JPEG.
    Jpeg,
    /// PNG.
    Png,
    /// Raw interleaved RGB8, width × height × 3 bytes.
    Raw,
}

/// How the depth part is encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum DepthEncoding {
    /// No depth.
    None,
    /// 16-bit PNG.
    Png16,
    /// Raw little-endian u16, width × height × 2 bytes.
    RawU16,
}

/// The order of a raw frame's colour channels: OpenCV and ROS `bgr8` frames are blue first.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum ChannelOrder {
    /// Red, green, blue.
    #[default]
    Rgb,
    /// Blue, green, red.
    Bgr,
}

/// A frame as received: header fields and the still-encoded payloads.
#[derive(Clone, Debug)]
pub(crate) struct Frame {
    /// Client's frame id.
    pub id: u64,
    /// Client's timestamp, microseconds.
    pub timestamp_us: u64,
    /// Width (required for raw encodings).
    pub width: u16,
    /// Height (required for raw encodings).
    pub height: u16,
    /// RGB encoding.
    pub rgb_encoding: RgbEncoding,
    /// Depth encoding.
    pub depth_encoding: DepthEncoding,
    /// RGB bytes.
    pub rgb: Vec<u8>,
    /// Depth bytes (empty for none).
    pub depth: Vec<u8>,
}

/// Why a binary message is not a frame.
#[derive(Debug, PartialEq, Eq, thiserror::Error)]
#[allow(missing_docs)] // each variant's message names its fields
pub(crate) enum FrameError {
    /// Shorter than the header.
    #[error("a frame message needs a {HEADER_LEN}-byte header; got {0} bytes")]
    Short(usize),
    /// Wrong magic.
    #[error("a frame message starts with the bytes \"ZSGF\"")]
    Magic,
    /// Unsupported header version.
    #[error("header version {0} is not supported; this server reads version {VERSION}")]
    Version(u8),
    /// Unknown RGB encoding code.
    #[error("unknown RGB encoding {0}: use 0 (JPEG), 1 (PNG) or 2 (raw RGB8)")]
    RgbEncoding(u8),
    /// Unknown depth encoding code.
    #[error("unknown depth encoding {0}: use 0 (none), 1 (16-bit PNG) or 2 (raw u16 LE)")]
    DepthEncoding(u8),
    /// Lengths in the header disagree with the message.
    #[error("the header announces {rgb} + {depth} payload bytes but the message carries {actual}")]
    Length { rgb: u32, depth: u32, actual: usize },
    /// Raw payload of the wrong size.
    #[error("raw {what} of {width}×{height} needs {need} bytes, got {got}")]
    RawSize { what: &'static str, width: u16, height: u16, need: usize, got: usize },
    /// No RGB payload.
    #[error("the frame has no RGB payload")]
    NoRgb,
}

fn u16_at(b: &[u8], o: usize) -> u16 {
    u16::from_le_bytes([b[o], b[o + 1]])
}
fn u32_at(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]])
}
fn u64_at(b: &[u8], o: usize) -> u64 {
    u64::from_le_bytes(b[o..o + 8].try_into().expect("8 bytes"))
}

/// Parses and checks a binary frame message.
pub(crate) fn parse_frame(b: &[u8]) -> Result<Frame, FrameError> {
    if b.len() < HEADER_LEN {
        return Err(FrameError::Short(b.len()));
    }
    if &b[..4] != MAGIC {
        return Err(FrameError::Magic);
    }
    if b[4] != VERSION {
        return Err(FrameError::Version(b[4]));
    }
    let rgb_encoding = match b[5] {
        0 => RgbEncoding::Jpeg,
        1 => RgbEncoding::Png,
        2 => RgbEncoding::Raw,
        x => return Err(FrameError::RgbEncoding(x)),
    };
    let depth_encoding = match b[6] {
        0 => DepthEncoding::None,
        1 => DepthEncoding::Png16,
        2 => DepthEncoding::RawU16,
        x => return Err(FrameError::DepthEncoding(x)),
    };
    let (id, timestamp_us, width, height) = (u64_at(b, 8), u64_at(b, 16), u16_at(b, 24), u16_at(b, 26));
    let (rgb_len, depth_len) = (u32_at(b, 28), u32_at(b, 32));
    let actual = b.len() - HEADER_LEN;
    if rgb_len as usize + depth_len as usize != actual {
        return Err(FrameError::Length { rgb: rgb_len, depth: depth_len, actual });
    }
    if rgb_len == 0 {
        return Err(FrameError::NoRgb);
    }
    let rgb = b[HEADER_LEN..HEADER_LEN + rgb_len as usize].to_vec();
    let depth = b[HEADER_LEN + rgb_len as usize..].to_vec();
    let px = width as usize * height as usize;
    if rgb_encoding == RgbEncoding::Raw && rgb.len() != px * 3 {
        return Err(FrameError::RawSize { what: "RGB8", width, height, need: px * 3, got: rgb.len() });
    }
    if depth_encoding == DepthEncoding::RawU16 && depth.len() != px * 2 {
        return Err(FrameError::RawSize { what: "u16 depth", width, height, need: px * 2, got: depth.len() });
    }
    if depth_encoding == DepthEncoding::None && !depth.is_empty() {
        return Err(FrameError::Length { rgb: rgb_len, depth: depth_len, actual });
    }
    Ok(Frame { id, timestamp_us, width, height, rgb_encoding, depth_encoding, rgb, depth })
}

/// Builds a frame message (the tests; clients build their own, see examples/stream_client.py).
#[cfg(test)]
pub(crate) fn encode_frame(f: &Frame) -> Vec<u8> {
    let mut b = Vec::with_capacity(HEADER_LEN + f.rgb.len() + f.depth.len());
    b.extend_from_slice(MAGIC);
    b.push(VERSION);
    b.push(match f.rgb_encoding {
        RgbEncoding::Jpeg => 0,
        RgbEncoding::Png => 1,
        RgbEncoding::Raw => 2,
    });
    b.push(match f.depth_encoding {
        DepthEncoding::None => 0,
        DepthEncoding::Png16 => 1,
        DepthEncoding::RawU16 => 2,
    });
    b.push(0);
    b.extend_from_slice(&f.id.to_le_bytes());
    b.extend_from_slice(&f.timestamp_us.to_le_bytes());
    b.extend_from_slice(&f.width.to_le_bytes());
    b.extend_from_slice(&f.height.to_le_bytes());
    b.extend_from_slice(&(f.rgb.len() as u32).to_le_bytes());
    b.extend_from_slice(&(f.depth.len() as u32).to_le_bytes());
    b.extend_from_slice(&f.rgb);
    b.extend_from_slice(&f.depth);
    b
}

/// Grounding mode of a stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum Mode {
    /// Every frame is grounded with the current query (latest frame wins).
    Continuous,
    /// Each query grounds the newest frame once, as in the paper.
    OnQuery,
}

/// A control message from the client. Every field of `config` is optional: absent fields keep
/// their value.
#[derive(Clone, Debug, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub(crate) enum Control {
    /// Change settings.
    Config {
        /// New query.
        #[serde(default)]
        query: Option<String>,
        /// New mode.
        #[serde(default)]
        mode: Option<Mode>,
        /// Boxes per result.
        #[serde(default)]
        top_k: Option<usize>,
        /// Minimum score.
        #[serde(default)]
        min_score: Option<f32>,
        /// Minimum calibrated confidence (default: the model's threshold).
        #[serde(default)]
        min_confidence: Option<f32>,
        /// CLAHE override.
        #[serde(default)]
        clahe: Option<bool>,
        /// What the frames are: auto (the bundle's gate decides), photo or render.
        #[serde(default)]
        frames: Option<crate::config::Frames>,
        /// Depth-frame intrinsics.
        #[serde(default)]
        intrinsics: Option<Intrinsics>,
        /// Or a ROS CameraInfo (`K`, and `width`/`height` to scale it to other frame sizes).
        #[serde(default)]
        camera_info: Option<serde_json::Value>,
        /// Depth units per metre.
        #[serde(default)]
        depth_scale: Option<f32>,
        /// Send the best box's PLY after each result.
        #[serde(default)]
        clouds: Option<bool>,
        /// Give each box with a cloud its mask (COCO run-length) in the results.
        #[serde(default)]
        mask: Option<bool>,
        /// The channel order of raw frames (encoded ones are read as their files say).
        #[serde(default)]
        channel_order: Option<ChannelOrder>,
    },
    /// Set the query and, in on_query mode, ground the newest frame with it.
    Query {
        /// The phrase.
        query: String,
    },
    /// Record the newest frame as a fine-tuning sample with the right box(es).
    Capture {
        /// The phrase (default: the stream's query).
        #[serde(default)]
        query: Option<String>,
        /// The right boxes `[x1, y1, x2, y2]` in the frame's pixels; `[]` when the phrase names
        /// nothing in it.
        boxes: Vec<[f32; 4]>,
    },
}

/// A server message.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub(crate) enum Event {
    /// Sent on connect.
    Hello {
        /// Protocol version.
        protocol: u8,
        /// Model name.
        model: String,
        /// Largest message accepted.
        max_message_bytes: usize,
    },
    /// The settings now in force, after each control message: every one, so a client can
    /// confirm what its frames will be read with.
    Config {
        /// Query.
        query: Option<String>,
        /// Mode.
        mode: Mode,
        /// Boxes per result.
        top_k: usize,
        /// Least score of a returned box.
        min_score: f32,
        /// Least calibrated confidence in force: the stream's own, or else the bundle's threshold
        /// for the ZSG network (null: the bundle has no calibration).
        min_confidence: Option<f32>,
        /// Least calibrated confidence in force on photographs, for a bundle with the composed
        /// route: the stream's own, or else the route's threshold (left out for other bundles).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        photo_min_confidence: Option<f32>,
        /// CLAHE override (null: the model's setting).
        clahe: Option<bool>,
        /// What the frames are taken for (null: the server's setting).
        frames: Option<crate::config::Frames>,
        /// Depth-frame intrinsics as given (null: the defaults for registered frames).
        intrinsics: Option<Intrinsics>,
        /// The frame size `[width, height]` they are for, when a camera_info said (frames of
        /// another size of the same aspect read them scaled).
        intrinsics_for: Option<[u32; 2]>,
        /// Depth units per metre in force (1000, millimetres, unless the stream said otherwise).
        depth_scale: f32,
        /// Clouds on.
        clouds: bool,
        /// Masks on.
        mask: bool,
        /// The channel order raw frames are read in.
        channel_order: ChannelOrder,
    },
    /// A grounding result.
    Result {
        /// The frame it belongs to.
        frame_id: u64,
        /// The client's timestamp of that frame.
        timestamp_us: u64,
        /// Milliseconds from the frame's arrival to this result.
        latency_ms: f64,
        /// Frames that arrived and were replaced, unprocessed, since the previous result.
        skipped: u64,
        /// Whether a binary PLY message of box 0 follows.
        ply: bool,
        /// The same fields as POST /ground (boxed: the other events are small).
        #[serde(flatten)]
        result: Box<GroundResponse>,
    },
    /// A `capture` was recorded.
    Captured {
        /// The frame recorded.
        frame_id: u64,
        /// The sample as stored.
        sample: crate::api::capture::CapturedSample,
    },
    /// Not an error: why frames get no result or no cloud yet (once per stream).
    Notice {
        /// What is missing.
        reason: NoticeReason,
        /// What to send to change it.
        message: String,
    },
    /// Something was wrong; the connection stays open.
    Error {
        /// Machine-readable kind, as on HTTP.
        error_type: ErrorType,
        /// What to do.
        error: String,
        /// The frame concerned, if any.
        #[serde(skip_serializing_if = "Option::is_none")]
        frame_id: Option<u64>,
    },
}

/// What a `notice` says is missing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum NoticeReason {
    /// Frames arrive in continuous mode before any query: the newest waits for one.
    NeedsQuery,
    /// Clouds are on but a frame came without depth: its result has no PLY.
    NeedsDepth,
}

impl NoticeReason {
    /// What the client can do about it.
    pub(crate) fn message(self) -> &'static str {
        match self {
            Self::NeedsQuery => "frames are arriving but no query is set: send {\"type\":\"config\",\"query\":\"the red mug\"} (the newest frame waits for it)",
            Self::NeedsDepth => "clouds are on but the frames carry no depth: send depth in the frame (depth encoding 1 or 2) to get each result's PLY",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> Frame {
        Frame { id: 7, timestamp_us: 123, width: 2, height: 1, rgb_encoding: RgbEncoding::Raw, depth_encoding: DepthEncoding::RawU16, rgb: vec![1, 2, 3, 4, 5, 6], depth: vec![0xe8, 0x03, 0, 0] }
    }

    #[test]
    fn frames_round_trip_and_bad_headers_are_named() {
        let b = encode_frame(&frame());
        assert_eq!(b.len(), HEADER_LEN + 10);
        let f = parse_frame(&b).unwrap();
        assert_eq!((f.id, f.timestamp_us, f.width, f.height, f.depth.clone()), (7, 123, 2, 1, vec![0xe8, 3, 0, 0]));
        assert_eq!(parse_frame(&b[..10]).unwrap_err(), FrameError::Short(10));
        let mut bad = b.clone();
        bad[0] = b'X';
        assert_eq!(parse_frame(&bad).unwrap_err(), FrameError::Magic);
        let mut bad = b.clone();
        bad[5] = 9;
        assert_eq!(parse_frame(&bad).unwrap_err(), FrameError::RgbEncoding(9));
        let mut bad = b.clone();
        bad[6] = 5;
        assert_eq!(parse_frame(&bad).unwrap_err(), FrameError::DepthEncoding(5));
        assert!(matches!(parse_frame(&b[..b.len() - 1]), Err(FrameError::Length { .. })));
        let mut f = frame();
        f.rgb.pop();
        assert!(matches!(parse_frame(&encode_frame(&f)), Err(FrameError::RawSize { what: "RGB8", .. })));
    }

    #[test]
    fn control_messages_parse_and_unknown_fields_are_refused() {
        let c: Control = serde_json::from_str(r#"{"type":"config","query":"the mug","mode":"on_query","clouds":true}"#).unwrap();
        assert!(matches!(c, Control::Config { mode: Some(Mode::OnQuery), clouds: Some(true), .. }));
        assert!(serde_json::from_str::<Control>(r#"{"type":"config","qurey":"x"}"#).is_err());
        assert!(serde_json::from_str::<Control>(r#"{"type":"dance"}"#).is_err());
    }
}
