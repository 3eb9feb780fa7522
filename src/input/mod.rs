//! Decoding and validating uploads. Every limit on what a client may send lives here, and
//! every way an upload can be wrong is an [`InputError`] that names the problem.

pub mod depth;
pub(crate) mod form;
#[cfg(test)]
mod fuzz;
pub mod image;
pub mod options;

use crate::camera::{GivenIntrinsics, Intrinsics};
use crate::frame::{DepthFrame, RgbFrame};

/// What is wrong with an upload.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // each variant's message names its fields
pub enum InputError {
    /// Not a multipart/form-data body, or a malformed one.
    #[error("the body is not valid multipart/form-data: {0}. Send fields with curl -F, e.g. -F image=@frame.png -F query=\"the red mug\"")]
    InvalidMultipart(String),
    /// The body exceeds the configured limit.
    #[error("the request body is larger than the limit of {limit} bytes (ZSG_BODY_LIMIT)")]
    PayloadTooLarge { limit: usize },
    /// A required field is absent.
    #[error("the `{0}` field is missing: add it to the form (with curl, -F {0}=...; the fields are listed at /docs)")]
    MissingField(&'static str),
    /// A field that this endpoint does not know.
    #[error("unknown field `{field}`; accepted fields are: {accepted}")]
    UnknownField { field: String, accepted: &'static str },
    /// A text field that is not UTF-8.
    #[error("the `{0}` field is not valid UTF-8 text: send text fields as UTF-8 (images go in the `image` and `depth` fields)")]
    NotUtf8(&'static str),
    /// A field with a value of the wrong type or out of range.
    #[error("invalid `{field}`: {problem}")]
    InvalidField { field: &'static str, problem: String },
    /// The image part is empty.
    #[error("the `image` field is empty (0 bytes)")]
    EmptyImage,
    /// The image is not a decodable PNG or JPEG.
    #[error("the `image` field is not a readable PNG or JPEG image: {0}")]
    InvalidImage(String),
    /// The image has more pixels than allowed.
    #[error("the image is {width}×{height} = {pixels} pixels; the limit is {limit} pixels (ZSG_MAX_PIXELS)")]
    ImageTooLarge { width: u32, height: u32, pixels: u64, limit: u64 },
    /// Empty or whitespace-only query.
    #[error("the `query` field is empty; say which object, e.g. \"the red mug\"")]
    EmptyQuery,
    /// The depth part is unusable.
    #[error("invalid `depth`: {0}")]
    InvalidDepth(String),
    /// Depth and RGB differ in size and no intrinsics say how to read the depth frame.
    #[error("the depth frame is {}×{} but the image is {}×{}; send registered frames of one size, or give fx, fy, cx, cy (or camera_info) for the depth frame", depth.0, depth.1, image.0, image.1)]
    DepthSize { depth: (u32, u32), image: (u32, u32) },
    /// An image turned upright by its EXIF orientation, sent with depth registered to its stored pixels.
    #[error("the image carries EXIF orientation {0} (its pixels are turned upright on decode), but a depth frame registers to the pixels as stored: send the image without the orientation tag, as the camera stored it, with its depth")]
    RotatedWithDepth(u8),
    /// A depth-only option without depth.
    #[error("{0} needs a `depth` field: send the registered depth frame too (with curl, -F depth=@depth.png), or leave {0} out")]
    NeedsDepth(&'static str),
    /// Query text longer than allowed.
    #[error("the query is {bytes} bytes; the limit is {limit} bytes")]
    QueryTooLong { bytes: usize, limit: usize },
}

/// Limits applied to every upload.
#[derive(Clone, Copy, Debug, serde::Serialize, utoipa::ToSchema)]
pub struct Limits {
    /// Maximum request body in bytes.
    pub body_bytes: usize,
    /// Maximum decoded image size in pixels.
    pub image_pixels: u64,
    /// Maximum query length in bytes.
    pub query_bytes: usize,
    /// Maximum `top_k`.
    pub top_k: usize,
    /// Most phrases asked of one frame in one request.
    pub queries: usize,
}

/// Decodes an upload's image and, when sent, its registered depth frame with the intrinsics to
/// read it (given ones, or the defaults for a depth frame of the image's size).
pub fn frames(image: &[u8], depth: Option<&[u8]>, depth_scale: Option<f32>, intrinsics: Option<GivenIntrinsics>, limits: &Limits) -> Result<(RgbFrame, Option<(DepthFrame, Intrinsics)>), InputError> {
    let frame = image::decode_rgb(image, limits.image_pixels)?;
    let depth = match depth {
        // Depth registers to the stored pixels, and those were turned for display.
        Some(_) if frame.orientation != 1 => return Err(InputError::RotatedWithDepth(frame.orientation)),
        Some(bytes) => {
            let d = depth::decode(bytes, depth_scale, limits.image_pixels)?;
            let k = depth::resolve(&d, frame.width, frame.height, intrinsics)?;
            Some((d, k))
        }
        None => None,
    };
    Ok((frame, depth))
}

/// What an answer says of decoded frames that the model reads but their sender probably did not
/// mean: transparent pixels, and depth read with the default camera's intrinsics.
pub fn decoded_warnings(frame: &RgbFrame, depth_with_default_intrinsics: bool) -> Vec<String> {
    let mut out: Vec<String> = image::transparency_warning(frame).into_iter().collect();
    if depth_with_default_intrinsics {
        out.push(depth::default_intrinsics_warning());
    }
    out
}

/// The memory decoding an upload's frames takes, from their headers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DecodeCost {
    /// Bytes allocated at the peak of decoding.
    pub peak: u64,
    /// Bytes the decoded frames keep until the request is answered.
    pub held: u64,
}

/// Room for the decoders' own working buffers (rows, Huffman tables, zlib windows).
const DECODER_SLACK: u64 = 1 << 20;

impl DecodeCost {
    /// The cost of an RGB frame decoding to `image_peak` and keeping `image_held`, and a depth
    /// frame decoded after it (while the RGB frame is held) costing `depth` (peak, held).
    pub fn of(image_peak: u64, image_held: u64, depth: Option<(u64, u64)>) -> Self {
        let (depth_peak, depth_held) = depth.unwrap_or((0, 0));
        Self { peak: image_peak.max(image_held + depth_peak) + DECODER_SLACK, held: image_held + depth_held }
    }
}

/// What decoding an upload's image and depth will cost, read from their headers; refuses what
/// [`frames`] would refuse for its format or size, before any pixel is decoded.
pub fn decode_cost(image: &[u8], depth: Option<&[u8]>, limits: &Limits) -> Result<DecodeCost, InputError> {
    let header = image::header(image, limits.image_pixels)?;
    let depth = depth.map(|d| depth::cost(d, limits.image_pixels)).transpose()?;
    Ok(DecodeCost::of(header.decode_bytes(), header.frame_bytes(), depth))
}

impl Default for Limits {
    fn default() -> Self {
        Self { body_bytes: 32 * 1024 * 1024, image_pixels: 4096 * 4096, query_bytes: 1000, top_k: 100, queries: 16 }
    }
}
