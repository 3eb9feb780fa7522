//! Decoded frames as every stage after input sees them: an RGB8 image and a depth frame in
//! metres. Input decodes uploads into these; preprocessing, the grounding core and geometry
//! read them.

/// A decoded RGB8 image.
pub struct RgbFrame {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Interleaved RGB bytes, row-major.
    pub pixels: Vec<u8>,
    /// The EXIF orientation (1-8) the stored image carried, already applied: the pixels are
    /// upright as a viewer shows them (1: stored upright, or no orientation said).
    pub orientation: u8,
    /// Whether the stored image had pixels less than opaque (their alpha is dropped), so that
    /// the answer can say so.
    pub transparent: bool,
}

/// A depth frame in metres; NaN marks invalid pixels.
pub struct DepthFrame {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major depth in metres (camera z), NaN = invalid.
    pub metres: Vec<f32>,
}
