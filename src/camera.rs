//! The camera model: pinhole intrinsics, the defaults used when a client sends none, their
//! checks, ROS `camera_info` parsing, back-projection, and which intrinsics a depth frame is read
//! with. Serving, the dataset format and the renderer all describe cameras with this one type.

use serde::{Deserialize, Serialize};

/// Focal length in pixels of the Kinect-class camera of the RGB-D Scenes data at 640×480, the
/// default for clients that send depth without intrinsics (and the renderer's camera).
pub const DEFAULT_FOCAL_640: f32 = 570.3;

/// Pinhole intrinsics in pixels for the frame they belong to.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Intrinsics {
    /// Focal length along x.
    pub fx: f32,
    /// Focal length along y.
    pub fy: f32,
    /// Principal point x.
    pub cx: f32,
    /// Principal point y.
    pub cy: f32,
}

/// Intrinsics as a client gave them, with the size of the frame they were calibrated for when
/// the client says (a `camera_info`'s `width` and `height`): read with a frame of another size
/// they are scaled to it, as ROS's image_proc does for a binned or resized image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GivenIntrinsics {
    /// The intrinsics as given.
    pub k: Intrinsics,
    /// The frame size they are for (None: the frame they are sent with).
    pub size: Option<(u32, u32)>,
}

impl From<Intrinsics> for GivenIntrinsics {
    fn from(k: Intrinsics) -> Self {
        Self { k, size: None }
    }
}

/// Two frame sizes are one image scaled when their aspect ratios agree to this share.
const SAME_ASPECT: f32 = 0.01;

impl GivenIntrinsics {
    /// The intrinsics for a `frame`-sized image: as given, or scaled from the size they are for
    /// when `frame` is that image scaled (binned, resized); another aspect ratio is refused
    /// (a crop or another camera: scaling would put every point in the wrong place).
    pub fn for_frame(&self, frame: (u32, u32)) -> Result<Intrinsics, CameraError> {
        let Some(size) = self.size.filter(|s| *s != frame) else { return Ok(self.k) };
        let (sx, sy) = (frame.0 as f32 / size.0 as f32, frame.1 as f32 / size.1 as f32);
        if (sx - sy).abs() > SAME_ASPECT * sx.max(sy) {
            return Err(CameraError::OtherSize { given: size, frame });
        }
        Ok(Intrinsics { fx: self.k.fx * sx, fy: self.k.fy * sy, cx: self.k.cx * sx, cy: self.k.cy * sy })
    }
}

/// Why intrinsics cannot be used.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// Non-positive or non-finite focal lengths, or a non-finite principal point.
    #[error("focal lengths must be positive and finite, got fx {fx} fy {fy}")]
    Implausible {
        /// The focal length along x that was given.
        fx: f32,
        /// The focal length along y that was given.
        fy: f32,
    },
    /// A `camera_info` document that does not hold a 3×3 `K`.
    #[error("{0}")]
    CameraInfo(String),
    /// Intrinsics for a frame of another aspect ratio than the one they are read with.
    #[error("the intrinsics are for a {}×{} frame (camera_info's width and height) but the depth frame is {}×{}, which is not that frame scaled; send the camera_info of the depth stream, or one for a frame of the same aspect ratio (it is then scaled, as image_proc does for binning)", given.0, given.1, frame.0, frame.1)]
    OtherSize {
        /// The size the intrinsics are for.
        given: (u32, u32),
        /// The size of the frame they were to read.
        frame: (u32, u32),
    },
    /// Depth and RGB differ in size and no intrinsics say how to read the depth frame.
    #[error("the depth frame is {}×{} but the image is {}×{}; send registered frames of one size, or give fx, fy, cx, cy (or camera_info) for the depth frame", depth.0, depth.1, image.0, image.1)]
    SizeMismatch {
        /// Depth frame width and height.
        depth: (u32, u32),
        /// RGB frame width and height.
        image: (u32, u32),
    },
}

impl Intrinsics {
    /// The default camera scaled to a `width`×`height` frame, principal point at its centre.
    pub fn default_for(width: u32, height: u32) -> Self {
        Self { fx: DEFAULT_FOCAL_640 * width as f32 / 640.0, fy: DEFAULT_FOCAL_640 * height as f32 / 480.0, cx: width as f32 / 2.0, cy: height as f32 / 2.0 }
    }

    /// These intrinsics if they can back-project (positive, finite focal lengths).
    pub fn checked(self) -> Result<Self, CameraError> {
        let ok = [self.fx, self.fy, self.cx, self.cy].iter().all(|v| v.is_finite()) && self.fx > 0.0 && self.fy > 0.0;
        if ok {
            Ok(self)
        } else {
            Err(CameraError::Implausible { fx: self.fx, fy: self.fy })
        }
    }

    /// Intrinsics from a ROS-style `camera_info` JSON: `K` or `k`, row-major 3×3, and the frame
    /// size they are for when it gives `width` and `height` (ROS leaves them 0 when unknown).
    pub fn from_camera_info(text: &str) -> Result<GivenIntrinsics, CameraError> {
        let v: serde_json::Value = serde_json::from_str(text).map_err(|e| CameraError::CameraInfo(format!("not JSON: {e}")))?;
        Self::from_camera_info_value(&v)
    }

    /// [`Intrinsics::from_camera_info`] of an already parsed document (a stream's `config`).
    pub fn from_camera_info_value(v: &serde_json::Value) -> Result<GivenIntrinsics, CameraError> {
        let bad = |p: String| CameraError::CameraInfo(p);
        let k = v.get("K").or_else(|| v.get("k")).ok_or_else(|| bad("needs a `K` (or `k`) array of 9 numbers, row-major".into()))?;
        let k: Vec<f32> = k.as_array().ok_or_else(|| bad("`K` must be an array".into()))?.iter().filter_map(|x| x.as_f64().map(|f| f as f32)).collect();
        if k.len() != 9 {
            return Err(bad(format!("`K` must hold 9 numbers, found {}", k.len())));
        }
        let size = |key: &str| v.get(key).and_then(|x| x.as_u64()).filter(|n| *n > 0 && *n <= u32::MAX as u64).map(|n| n as u32);
        let size = match (size("width"), size("height")) {
            (Some(w), Some(h)) => Some((w, h)),
            _ => None,
        };
        Ok(GivenIntrinsics { k: Self { fx: k[0], fy: k[4], cx: k[2], cy: k[5] }.checked()?, size })
    }

    /// Whether a `camera_info` document gives a non-zero distortion (`D` or `d`), which
    /// back-projection with K alone does not apply.
    pub fn camera_info_distorts(text: &str) -> bool {
        let v: serde_json::Value = serde_json::from_str(text).unwrap_or_default();
        v.get("D").or_else(|| v.get("d")).and_then(|d| d.as_array()).is_some_and(|d| d.iter().any(|x| x.as_f64().is_some_and(|c| c != 0.0)))
    }

    /// Back-projects pixel (u, v) at depth z into the camera's optical frame.
    pub fn backproject(&self, u: f32, v: f32, z: f32) -> [f32; 3] {
        [(u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z]
    }

    /// The intrinsics to read a `depth`-sized frame registered to an `image`-sized one with: the
    /// given ones (scaled to the depth frame when given for another size), or the defaults when
    /// both share a size; a size mismatch without intrinsics is refused.
    pub fn for_depth(given: Option<GivenIntrinsics>, depth: (u32, u32), image: (u32, u32)) -> Result<Self, CameraError> {
        match given {
            Some(g) => g.for_frame(depth),
            None if depth == image => Ok(Self::default_for(image.0, image.1)),
            None => Err(CameraError::SizeMismatch { depth, image }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_info_k_maps_onto_intrinsics() {
        let k = Intrinsics::from_camera_info(r#"{"k": [525.0, 0, 319.5, 0, 526.0, 239.5, 0, 0, 1], "width": 640}"#).unwrap();
        assert_eq!(k, GivenIntrinsics { k: Intrinsics { fx: 525.0, fy: 526.0, cx: 319.5, cy: 239.5 }, size: None }); // width without height: no size
        let sized = Intrinsics::from_camera_info(r#"{"K": [525.0, 0, 319.5, 0, 526.0, 239.5, 0, 0, 1], "width": 640, "height": 480}"#).unwrap();
        assert_eq!(sized.size, Some((640, 480)));
        assert_eq!(Intrinsics::from_camera_info(r#"{"K": [525.0, 0, 319.5, 0, 526.0, 239.5, 0, 0, 1], "width": 0, "height": 0}"#).unwrap().size, None);
        assert!(Intrinsics::from_camera_info(r#"{"K": [1, 2]}"#).is_err());
        assert!(Intrinsics::from_camera_info(r#"{"K": [0, 0, 1, 0, 5, 1, 0, 0, 1]}"#).is_err());
        assert!(Intrinsics::camera_info_distorts(r#"{"K": [1, 0, 0, 0, 1, 0, 0, 0, 1], "D": [0.1, 0, 0, 0, 0]}"#));
        assert!(!Intrinsics::camera_info_distorts(r#"{"K": [1, 0, 0, 0, 1, 0, 0, 0, 1], "d": [0, 0, 0, 0, 0]}"#));
    }

    #[test]
    fn defaults_scale_with_the_frame_and_sizes_must_match_without_intrinsics() {
        assert_eq!(Intrinsics::default_for(320, 240).fx, DEFAULT_FOCAL_640 / 2.0);
        assert_eq!(Intrinsics::for_depth(None, (320, 240), (320, 240)).unwrap(), Intrinsics::default_for(320, 240));
        assert_eq!(Intrinsics::for_depth(None, (320, 240), (640, 480)), Err(CameraError::SizeMismatch { depth: (320, 240), image: (640, 480) }));
        let given = Intrinsics { fx: 1.0, fy: 1.0, cx: 0.0, cy: 0.0 };
        assert_eq!(Intrinsics::for_depth(Some(given.into()), (320, 240), (640, 480)).unwrap(), given);
    }

    #[test]
    fn intrinsics_for_another_size_are_scaled_to_a_scaled_frame_and_refused_for_another_aspect() {
        let hd = GivenIntrinsics { k: Intrinsics { fx: 1140.6, fy: 1140.6, cx: 640.0, cy: 480.0 }, size: Some((1280, 960)) };
        // The 1280×960 calibration read with a 640×480 frame (2×2 binning): everything halves.
        assert_eq!(hd.for_frame((640, 480)).unwrap(), Intrinsics { fx: 570.3, fy: 570.3, cx: 320.0, cy: 240.0 });
        assert_eq!(hd.for_frame((1280, 960)).unwrap(), hd.k);
        assert_eq!(hd.for_frame((640, 360)), Err(CameraError::OtherSize { given: (1280, 960), frame: (640, 360) }));
        let msg = hd.for_frame((640, 360)).unwrap_err().to_string();
        assert!(msg.contains("1280×960") && msg.contains("640×360"), "{msg}");
        // Without a size they are taken for the frame they come with, whatever its size.
        assert_eq!(GivenIntrinsics::from(hd.k).for_frame((17, 5)).unwrap(), hd.k);
    }

    #[test]
    fn back_projection_inverts_the_pinhole() {
        let k = Intrinsics { fx: 500.0, fy: 400.0, cx: 320.0, cy: 240.0 };
        let p = k.backproject(420.0, 140.0, 2.0);
        assert_eq!(p, [0.4, -0.5, 2.0]);
    }
}
