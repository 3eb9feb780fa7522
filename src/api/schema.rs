//! Wire types of the HTTP API: what `POST /ground` returns, shared with the WebSocket stream and
//! `zsg ground`, and built from the grounding core's answer in one place ([`GroundResponse::from_grounding`]).

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::geometry::{self, Cloud, NoCloud};
use crate::grounding::Grounding;
use crate::model::ScoredBox;

/// A box in the original image's pixel coordinates, best first.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct BoxOut {
    /// Left edge.
    pub x1: f32,
    /// Top edge.
    pub y1: f32,
    /// Right edge.
    pub x2: f32,
    /// Bottom edge.
    pub y2: f32,
    /// The model's score in [0, 1] (the sigmoid of its anchor's logit).
    pub score: f32,
    /// The probability that this is the right answer, calibrated on validation data (left out
    /// for bundles without calibration).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub confidence: Option<f32>,
    /// The object's 3-D points inside this box (when depth was sent and some survived segmentation).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cloud: Option<CloudOut>,
    /// Why this box has no cloud although depth was sent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cloud_error: Option<String>,
    /// With `mask=true` and a cloud: the image pixels the object's cloud was cut from, in COCO's
    /// compressed run-length encoding (`pycocotools.mask.decode` reads it; the Python client
    /// gives a NumPy bool array).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask: Option<crate::geometry::mask::Rle>,
    /// When the model reads the phrase as several objects ("the mugs"), each one's own box,
    /// strongest first; this box is their union. Absent otherwise.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub objects: Vec<ObjectBox>,
}

/// One of the objects a plural answer is made of, in the original image's pixel coordinates.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ObjectBox {
    /// Left edge.
    pub x1: f32,
    /// Top edge.
    pub y1: f32,
    /// Right edge.
    pub x2: f32,
    /// Bottom edge.
    pub y2: f32,
    /// Confidence in [0, 1].
    pub score: f32,
}

/// Summary of a box's point cloud, metres in the camera optical frame (+x right, +y down, +z forward).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct CloudOut {
    /// Number of points (the PLY holds exactly these).
    pub points: usize,
    /// Mean point.
    pub centroid: [f32; 3],
    /// Component-wise minimum.
    pub min: [f32; 3],
    /// Component-wise maximum.
    pub max: [f32; 3],
    /// The object's oriented 3-D box, for grasping (left out for a plural answer's cloud, which
    /// holds several objects, and for a cloud of fewer than four points).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub oriented_box: Option<OrientedBoxOut>,
    /// The plane the object stands on, fitted to the depth around its box (left out where that
    /// is no plane, and with `oriented_box`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub support_plane: Option<SupportPlaneOut>,
}

/// An object's oriented bounding box, metres in the camera optical frame. Standing on a found
/// plane, its z axis is the plane's normal (up), x the longer horizontal side, y = z × x, and
/// it reaches down to the plane; otherwise its axes are the points' principal axes (x the
/// longest). Its extents come from the points the camera sees: along the view, an object's
/// hidden back is estimated from what shows of its top (see the README for the measured error).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct OrientedBoxOut {
    /// Centre of the box.
    pub centre: [f32; 3],
    /// Full lengths along the box's x, y and z axes.
    pub extents: [f32; 3],
    /// The box's orientation as a unit quaternion (x, y, z, w): its rotation's columns are the
    /// box's axes in the camera frame.
    pub rotation: [f32; 4],
}

/// The surface under an object: the plane normal·p + offset = 0 in the camera optical frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SupportPlaneOut {
    /// Unit normal, pointing up (to the camera's side of the plane).
    pub normal: [f32; 3],
    /// Offset: the camera's distance from the plane (metres).
    pub offset: f32,
    /// Height of the object's top above the plane (metres).
    pub height: f32,
}

/// Size of the uploaded image.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ImageSize {
    /// Width in pixels (of the upright image, when `exif_orientation` is given).
    pub width: u32,
    /// Height in pixels (likewise).
    pub height: u32,
    /// The EXIF orientation (2-8) the image was stored with and turned upright by on decode, as
    /// viewers show it: width, height and every box are in the upright image's pixels. Left out
    /// for images stored upright.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 2, maximum = 8)]
    pub exif_orientation: Option<u8>,
}

/// Where the time went, in milliseconds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Timing {
    /// Decoding the uploaded frames (0 where the frames came decoded).
    #[serde(default)]
    pub decode: f64,
    /// CLAHE, resize, tokenising.
    pub preprocess: f64,
    /// Waiting for the inference worker.
    pub queue: f64,
    /// The model's batch (0 when the frame's features were already known: a second phrase on it).
    pub inference: f64,
    /// Of the inference: the COCO detector (0 when its maps of this frame were known).
    #[serde(default)]
    pub detector: f64,
    /// Of the inference: the patch-feature trunk (run only for taught nouns; 0 when known or not needed).
    #[serde(default)]
    pub trunk: f64,
    /// Of the inference: the ImageNet classifier naming the frame's strongest boxes (run only for
    /// nouns no COCO class names; 0 when known or not needed).
    #[serde(default)]
    pub classifier: f64,
    /// Of the inference: the ZSG network.
    #[serde(default)]
    pub network: f64,
    /// Choosing among the candidates (composed route) or decoding the network's boxes.
    #[serde(default)]
    pub matching: f64,
    /// Cutting the clouds and their geometry from the depth frame (0 without depth).
    #[serde(default)]
    pub cloud: f64,
    /// Request start to response.
    pub total: f64,
}

/// The answer to a grounding request.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct GroundResponse {
    /// The phrase as sent.
    pub query: String,
    /// Tokens the model read.
    pub tokens: Vec<String>,
    /// Tokens with no word vector (embedded as zeros).
    pub unknown_words: Vec<String>,
    /// Size of the uploaded image.
    pub image: ImageSize,
    /// Distinct boxes, best first, each at or over the confidence threshold (empty when nothing was found).
    pub boxes: Vec<BoxOut>,
    /// False when no box reached the confidence threshold (the model's, or `min_confidence`):
    /// the phrase names nothing the model can find in this image.
    pub found: bool,
    /// The best candidate's calibrated confidence, also when it fell short of the threshold
    /// (left out for bundles without calibration).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best_confidence: Option<f32>,
    /// Model name.
    pub model: String,
    /// Which part of the model answered: `detector_class` (the COCO detector's class the phrase's
    /// noun names), `nearest_noun` (the class whose name is nearest a noun the lexicon lacks: a
    /// guess, at a lower confidence), `imagenet_class` (a noun no COCO class names, that ImageNet's
    /// classes do: the detector's strongest boxes named by the ImageNet classifier; `classes` are
    /// the ImageNet classes the box is most likely of), `prototype` (a noun the detector has no class for, matched
    /// against the examples captures taught: `POST /captures`), `zsg_network` (the grounding
    /// network: rendered scenes, and bundles without the composed route) or `unknown_noun` (nothing
    /// was searched for, and a warning says why: the phrase's noun is not a word the model knows, or on
    /// a photograph no part knows the noun; `found` is then false whatever any box would score).
    pub route: String,
    /// For the detector routes: the noun as the lexicon knew it ("man" of "the bald man").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noun: Option<String>,
    /// For the detector routes: the detector classes searched for the noun.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub classes: Vec<String>,
    /// The frame gate's probability that the frame is one of our renderer's scenes (the ZSG
    /// network's, under `frames=auto`) rather than a photograph; left out for a bundle without a gate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub render_probability: Option<f32>,
    /// Requests in the inference batch (0: none was needed, the frame's features were known).
    pub batch_size: usize,
    /// Time breakdown.
    pub timing_ms: Timing,
    /// What in the request was probably not meant (a grey image where a colour frame belongs, a
    /// camera_info distortion that is not applied); left out when there is nothing to say.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
}

/// The answer to several phrases asked of one frame (`query` sent more than once), one answer
/// per phrase in the order sent; the frame's features are computed once for all of them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct GroundAnswers {
    /// One answer per phrase.
    pub answers: Vec<GroundResponse>,
}

/// `POST /ground`'s JSON answer: one phrase's, or several phrases' when `query` was sent more than once.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum GroundReply {
    /// One phrase.
    One(Box<GroundResponse>),
    /// Several phrases of one frame.
    Many(GroundAnswers),
}

impl GroundResponse {
    /// The wire form of the core's answer.
    pub fn from_grounding(g: &Grounding) -> Self {
        let t = g.timing;
        Self {
            query: g.query.clone(),
            tokens: g.tokens.clone(),
            unknown_words: g.unknown_words.clone(),
            image: ImageSize { width: g.image.0, height: g.image.1, exif_orientation: (g.orientation != 1).then_some(g.orientation) },
            boxes: g.boxes.iter().enumerate().map(|(i, b)| BoxOut::new(b, g.clouds.as_ref().map(|c| &c[i]), g.masks.as_ref().and_then(|m| m[i].clone()), g.depth_warning.is_some())).collect(),
            found: g.found,
            best_confidence: g.best_confidence,
            model: g.model.clone(),
            route: g.route.name().to_string(),
            noun: g.noun.as_ref().map(|n| n.0.clone()),
            classes: g.noun.as_ref().map(|n| n.1.clone()).unwrap_or_default(),
            render_probability: g.render_probability,
            batch_size: g.batch_size,
            timing_ms: Timing {
                decode: round_ms(t.decode),
                preprocess: round_ms(t.preprocess),
                queue: round_ms(t.queue),
                inference: round_ms(t.inference),
                detector: round_ms(t.detector),
                trunk: round_ms(t.trunk),
                classifier: round_ms(t.classifier),
                network: round_ms(t.network),
                matching: round_ms(t.matching),
                cloud: round_ms(t.cloud),
                total: round_ms(t.total),
            },
            warnings: g.depth_warning.iter().chain(&g.phrase_warning).cloned().collect(),
        }
    }

    /// The answer with the request's own warnings (about what was sent) before the core's.
    pub fn with_warnings(mut self, mut first: Vec<String>) -> Self {
        first.append(&mut self.warnings);
        self.warnings = first;
        self
    }
}

impl BoxOut {
    /// Wire form of a scored box and, when depth was sent, its cloud; `units_suspect`: the depth
    /// frame's units look wrong, which a missing cloud's reason then names as the likely cause.
    fn new(b: &ScoredBox, cloud: Option<&Result<Cloud, NoCloud>>, mask: Option<crate::geometry::mask::Rle>, units_suspect: bool) -> Self {
        let (cloud, cloud_error) = match cloud {
            None => (None, None),
            Some(Err(why)) if units_suspect => (None, Some(format!("{why}; the depth frame's units are likely wrong (see warnings)"))),
            Some(Err(why)) => (None, Some(why.to_string())),
            Some(Ok(c)) => {
                let (centroid, min, max) = geometry::summary(c);
                let oriented_box = c.grasp.map(|g| OrientedBoxOut { centre: g.oriented_box.centre, extents: g.oriented_box.extents, rotation: g.oriented_box.rotation });
                let support_plane = c.grasp.and_then(|g| g.support).map(|s| SupportPlaneOut { normal: s.normal, offset: s.offset, height: s.height });
                (Some(CloudOut { points: c.points.len(), centroid, min, max, oriented_box, support_plane }), None)
            }
        };
        let objects = b.objects.iter().map(|o| ObjectBox { x1: o.xyxy[0], y1: o.xyxy[1], x2: o.xyxy[2], y2: o.xyxy[3], score: o.score }).collect();
        Self { x1: b.xyxy[0], y1: b.xyxy[1], x2: b.xyxy[2], y2: b.xyxy[3], score: b.score, confidence: b.confidence, cloud, cloud_error, mask, objects }
    }
}

/// Rounds milliseconds to microseconds for readable JSON.
pub fn round_ms(ms: f64) -> f64 {
    (ms * 1000.0).round() / 1000.0
}

/// The `POST /ground` form (documentation only: the handler reads the multipart stream; the
/// serde attributes shape the schema, fields it does not list are refused).
#[derive(ToSchema, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
pub struct GroundForm {
    /// PNG or JPEG frame.
    #[schema(value_type = String, format = Binary)]
    pub image: Vec<u8>,
    /// The phrase, e.g. "the red mug next to the bowl": at most 1,000 bytes and the model's token
    /// limit (see `/info`), with at least one letter or digit. Send the field again (at most 16
    /// times) to ask several phrases of the same frame: the answer is then `{"answers": [...]}`,
    /// one per phrase, the frame's detector and trunk run once.
    #[schema(min_length = 1, max_length = 1000, pattern = r"\S")]
    pub query: String,
    /// Number of distinct boxes to return (1..=100), default 1.
    #[schema(minimum = 1, maximum = 100, default = 1)]
    pub top_k: Option<u32>,
    /// Minimum score of a returned box (0..=1), default 0.
    #[schema(minimum = 0.0, maximum = 1.0, default = 0.0)]
    pub min_score: Option<f32>,
    /// Minimum calibrated confidence of a returned box (0..=1); default: the model's threshold. Under it the answer is `found: false`.
    #[schema(minimum = 0.0, maximum = 1.0)]
    pub min_confidence: Option<f32>,
    /// Apply CLAHE before inference; default: the model's setting.
    pub clahe: Option<bool>,
    /// What the frame is: `auto` (the bundle's frame gate decides: rendered scenes go to the ZSG
    /// network), `photo` (a camera's frame: the photograph route answers, whatever the gate
    /// thinks) or `render`; default: the server's `--frames` (`auto`).
    pub frames: Option<crate::config::Frames>,
    /// With depth: give each box with a cloud its mask (`boxes[].mask`, COCO run-length), default false.
    pub mask: Option<bool>,
    /// Registered depth: 16-bit PNG (millimetres unless depth_scale says otherwise; 0 = invalid) or 32-bit float TIFF (metres; non-finite = invalid).
    #[schema(value_type = Option<String>, format = Binary)]
    pub depth: Option<Vec<u8>>,
    /// Depth units per metre (default 1000 for PNG, 1 for TIFF; e.g. 5000 for some sensors).
    #[schema(exclusive_minimum = 0.0)]
    pub depth_scale: Option<f32>,
    /// Focal length x of the depth frame (give fx, fy, cx, cy together). Default: the Kinect-class camera's, scaled from 640×480 (see `zsg ground --help`).
    #[schema(exclusive_minimum = 0.0)]
    pub fx: Option<f32>,
    /// Focal length y.
    #[schema(exclusive_minimum = 0.0)]
    pub fy: Option<f32>,
    /// Principal point x.
    pub cx: Option<f32>,
    /// Principal point y.
    pub cy: Option<f32>,
    /// ROS CameraInfo as JSON with `K` (or `k`), row-major 3×3; instead of fx, fy, cx, cy.
    pub camera_info: Option<String>,
}

/// What `POST /ground` answers with (documentation of `?format=`).
#[derive(ToSchema)]
#[schema(rename_all = "snake_case")]
#[allow(dead_code)]
pub enum OutputFormat {
    /// The boxes as JSON.
    Json,
    /// One box's point cloud as binary little-endian PLY.
    Ply,
    /// One box's point cloud as ASCII PLY.
    PlyAscii,
    /// Both in one `multipart/mixed` response: the JSON answer, then the box's binary PLY (left
    /// out when the box has no cloud or nothing was found; the JSON says why).
    Multipart,
}

/// Query parameters of `POST /ground` (any other is refused, as unknown form fields are).
#[derive(Clone, Debug, Default, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct GroundParams {
    /// `json` (default), `ply` (binary little-endian point cloud of one box), `ply_ascii`, or
    /// `multipart` (the JSON answer and the box's binary PLY as two parts of one `multipart/mixed`
    /// response: one inference for both). `Accept: application/x-ply` also selects binary PLY,
    /// `Accept: multipart/mixed` the two parts.
    #[param(inline, value_type = Option<OutputFormat>)]
    pub format: Option<String>,
    /// Which box's cloud the PLY holds, 0 = best (default).
    #[serde(rename = "box")]
    #[param(minimum = 0)]
    pub box_index: Option<usize>,
}

/// Liveness/readiness answer.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct Status {
    /// "ok", "ready" or "not_ready".
    pub status: String,
    /// On a replica of a fleet (`ZSG_DATABASE_URL`): how it stands with the shared store.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub store: Option<crate::fleet::Following>,
}
