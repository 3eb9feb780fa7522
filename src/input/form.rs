//! The `POST /ground` multipart form: reads every field, checks names, types and ranges, and
//! yields a [`GroundForm`]. Image pixels are decoded later, off the async runtime.

use axum::body::Bytes;
use axum::extract::multipart::{Multipart, MultipartError};

use super::options as check;
use super::{depth, InputError, Limits};
use crate::camera::{GivenIntrinsics, Intrinsics};

/// The fields of a grounding request, validated.
#[derive(Debug)]
pub(crate) struct GroundForm {
    /// Encoded image bytes (PNG or JPEG).
    pub image: Bytes,
    /// The phrases, in the order sent (`query` given once or several times).
    pub queries: Vec<String>,
    /// How many distinct boxes to return.
    pub top_k: usize,
    /// Minimum score of a returned box.
    pub min_score: f32,
    /// Minimum calibrated confidence of a returned box (None: the model's threshold).
    pub min_confidence: Option<f32>,
    /// CLAHE override (None: the model's default).
    pub clahe: Option<bool>,
    /// What the frame is (None: the server's setting).
    pub frames: Option<crate::config::Frames>,
    /// Whether each box with a cloud also gets its mask.
    pub mask: bool,
    /// Registered depth image bytes, if sent.
    pub depth: Option<Bytes>,
    /// Depth units per metre (None: the format's default).
    pub depth_scale: Option<f32>,
    /// Intrinsics of the depth frame, if given (with the frame size they are for, if said).
    pub intrinsics: Option<GivenIntrinsics>,
    /// What the request got that it probably did not mean (a grey image, an ignored distortion).
    pub warnings: Vec<String>,
}

const ACCEPTED: &str = "image, query, top_k, min_score, min_confidence, clahe, frames, mask, depth, depth_scale, fx, fy, cx, cy, camera_info";

fn multipart_error(e: MultipartError, limits: &Limits) -> InputError {
    if e.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE {
        InputError::PayloadTooLarge { limit: limits.body_bytes }
    } else {
        InputError::InvalidMultipart(e.body_text())
    }
}

fn text(field: &'static str, bytes: Bytes) -> Result<String, InputError> {
    String::from_utf8(bytes.to_vec()).map_err(|_| InputError::NotUtf8(field))
}

/// Parses a boolean the way form users write one.
fn parse_bool(field: &'static str, s: &str) -> Result<bool, InputError> {
    match s.trim().to_ascii_lowercase().as_str() {
        "true" | "1" | "yes" | "on" => Ok(true),
        "false" | "0" | "no" | "off" => Ok(false),
        other => Err(InputError::InvalidField { field, problem: format!("{other:?} is not a boolean; use true or false") }),
    }
}

/// Parses and validates the form's text options.
pub(crate) fn options(top_k: Option<&str>, min_score: Option<&str>, clahe: Option<&str>, limits: &Limits) -> Result<(usize, f32, Option<bool>), InputError> {
    let top_k = match top_k {
        None => 1,
        Some(s) => check::top_k(s.trim().parse::<usize>().map_err(|_| InputError::InvalidField { field: "top_k", problem: format!("{s:?} is not an integer within 1..={}", limits.top_k) })?, limits)?,
    };
    let min_score = min_score.map(|s| check::unit_interval("min_score", number("min_score", s)?)).transpose()?.unwrap_or(0.0);
    let clahe = clahe.map(|s| parse_bool("clahe", s)).transpose()?;
    Ok((top_k, min_score, clahe))
}

/// Parses the optional confidence threshold (0..=1).
pub(crate) fn min_confidence(s: Option<&str>) -> Result<Option<f32>, InputError> {
    s.map(|s| check::unit_interval("min_confidence", number("min_confidence", s)?)).transpose()
}

fn number(field: &'static str, s: &str) -> Result<f32, InputError> {
    s.trim().parse::<f32>().ok().filter(|v| v.is_finite()).ok_or_else(|| InputError::InvalidField { field, problem: format!("{s:?} is not a finite number") })
}

/// Depth options: scale and intrinsics (all four of fx, fy, cx, cy, or camera_info).
pub(crate) fn depth_options(has_depth: bool, scale: Option<&str>, fxyz: [Option<&str>; 4], camera_info: Option<&str>) -> Result<(Option<f32>, Option<GivenIntrinsics>), InputError> {
    let scale = scale.map(|s| check::depth_scale(number("depth_scale", s)?)).transpose()?;
    let names = ["fx", "fy", "cx", "cy"];
    let given: Vec<&str> = names.iter().zip(&fxyz).filter(|(_, v)| v.is_some()).map(|(n, _)| *n).collect();
    let k = match (camera_info, given.len()) {
        (Some(_), n) if n > 0 => {
            return Err(InputError::InvalidField {
                field: "camera_info",
                problem: format!("camera_info and fx, fy, cx, cy are alternatives: give one of them (got camera_info and {})", given.join(", ")),
            })
        }
        (Some(ci), _) => Some(depth::from_camera_info(ci)?),
        (None, 0) => None,
        (None, 4) => {
            let v: Vec<f32> = names.iter().zip(&fxyz).map(|(n, s)| number(n, s.unwrap_or_default())).collect::<Result<_, _>>()?;
            Some(depth::check(Intrinsics { fx: v[0], fy: v[1], cx: v[2], cy: v[3] }, "fx")?.into())
        }
        (None, _) => return Err(InputError::InvalidField { field: "fx", problem: format!("give all of fx, fy, cx, cy, or camera_info instead (got only {})", given.join(", ")) }),
    };
    if !has_depth {
        match (scale.is_some(), k.is_some()) {
            (true, true) => return Err(InputError::NeedsDepth("`depth_scale` and the intrinsics")),
            (true, false) => return Err(InputError::NeedsDepth("`depth_scale`")),
            (false, true) => return Err(InputError::NeedsDepth("the intrinsics (fx, fy, cx, cy or camera_info)")),
            (false, false) => {}
        }
    }
    Ok((scale, k))
}

/// Every field of a form, by name, each at most once; names outside `accepted` are refused.
struct Fields {
    /// The fields in the order sent.
    fields: Vec<(String, Bytes)>,
}

impl Fields {
    async fn read(mut mp: Multipart, limits: &Limits, accepted: &'static str) -> Result<Self, InputError> {
        let mut fields: Vec<(String, Bytes)> = Vec::new();
        while let Some(field) = mp.next_field().await.map_err(|e| multipart_error(e, limits))? {
            let name = field.name().unwrap_or_default().to_string();
            if !accepted.split(", ").any(|a| a == name) {
                return Err(InputError::UnknownField { field: name, accepted });
            }
            let bytes = field.bytes().await.map_err(|e| multipart_error(e, limits))?;
            // A field sent twice: the last one counts, as in most form readers (`bytes`), but
            // `query` may be asked several times of one frame (`all`).
            fields.push((name, bytes));
        }
        Ok(Self { fields })
    }

    /// The field's bytes (its last sending), taken out.
    fn bytes(&mut self, name: &str) -> Option<Bytes> {
        self.all(name).pop()
    }

    /// Every sending of the field, in order, taken out.
    fn all(&mut self, name: &str) -> Vec<Bytes> {
        let (these, rest): (Vec<_>, Vec<_>) = std::mem::take(&mut self.fields).into_iter().partition(|(n, _)| n == name);
        self.fields = rest;
        these.into_iter().map(|(_, b)| b).collect()
    }

    /// The field as UTF-8 text.
    fn text(&mut self, name: &'static str) -> Result<Option<String>, InputError> {
        self.bytes(name).map(|b| text(name, b)).transpose()
    }
}

/// The depth fields of a form, checked.
struct DepthFields {
    /// The depth frame's bytes.
    depth: Option<Bytes>,
    /// Depth units per metre.
    scale: Option<f32>,
    /// The frame's intrinsics (fx, fy, cx, cy or camera_info).
    intrinsics: Option<GivenIntrinsics>,
    /// Said when camera_info carries a distortion that is not applied.
    warning: Option<String>,
}

fn depth_fields(f: &mut Fields) -> Result<DepthFields, InputError> {
    let depth = f.bytes("depth");
    let scale = f.text("depth_scale")?;
    let fxyz = [f.text("fx")?, f.text("fy")?, f.text("cx")?, f.text("cy")?];
    let camera_info = f.text("camera_info")?;
    let (scale, intrinsics) = depth_options(depth.is_some(), scale.as_deref(), fxyz.each_ref().map(|v| v.as_deref()), camera_info.as_deref())?;
    let warning = camera_info.as_deref().and_then(super::depth::distortion_warning);
    Ok(DepthFields { depth, scale, intrinsics, warning })
}

/// Reads the whole form.
pub(crate) async fn read(mp: Multipart, limits: &Limits) -> Result<GroundForm, InputError> {
    let mut f = Fields::read(mp, limits, ACCEPTED).await?;
    let image = f.bytes("image").ok_or(InputError::MissingField("image"))?;
    let queries = f.all("query").into_iter().map(|b| text("query", b)).collect::<Result<Vec<String>, _>>()?;
    if queries.is_empty() {
        return Err(InputError::MissingField("query"));
    }
    if queries.len() > limits.queries {
        return Err(InputError::InvalidField {
            field: "query",
            problem: format!("{} phrases were sent; one request asks at most {} of a frame (send the rest in another)", queries.len(), limits.queries),
        });
    }
    for q in &queries {
        check::query(q, limits)?;
    }
    let (top_k, min_score, clahe) = options(f.text("top_k")?.as_deref(), f.text("min_score")?.as_deref(), f.text("clahe")?.as_deref(), limits)?;
    let min_confidence = min_confidence(f.text("min_confidence")?.as_deref())?;
    let frames = f.text("frames")?.as_deref().map(check::frames).transpose()?;
    let mask = f.text("mask")?.map(|s| parse_bool("mask", &s)).transpose()?.unwrap_or(false);
    let d = depth_fields(&mut f)?;
    if mask && d.depth.is_none() {
        return Err(InputError::NeedsDepth("mask=true"));
    }
    let mut warnings: Vec<String> = super::image::colour_warning(&image).into_iter().collect();
    warnings.extend(d.warning);
    Ok(GroundForm { image, queries, top_k, min_score, min_confidence, clahe, frames, mask, depth: d.depth, depth_scale: d.scale, intrinsics: d.intrinsics, warnings })
}

/// The fields of a capture: a frame, its phrase and the right box(es).
#[derive(Debug)]
pub(crate) struct CaptureForm {
    /// Encoded image bytes (PNG or JPEG).
    pub image: Bytes,
    /// The phrase.
    pub query: String,
    /// The right boxes, as sent (checked against the frame's size once it is decoded).
    pub boxes: Vec<[f32; 4]>,
    /// Registered depth (a 16-bit PNG), if sent.
    pub depth: Option<Bytes>,
    /// Depth units per metre (None: millimetres).
    pub depth_scale: Option<f32>,
    /// Intrinsics of the frame, if given (with the frame size they are for, if said).
    pub intrinsics: Option<GivenIntrinsics>,
}

const CAPTURE_ACCEPTED: &str = "image, query, boxes, depth, depth_scale, fx, fy, cx, cy, camera_info";

/// Reads a capture form (`boxes`: JSON, a list of `[x1, y1, x2, y2]`; `[]` for a phrase that
/// names nothing in the frame).
pub(crate) async fn read_capture(mp: Multipart, limits: &Limits) -> Result<CaptureForm, InputError> {
    let mut f = Fields::read(mp, limits, CAPTURE_ACCEPTED).await?;
    let image = f.bytes("image").ok_or(InputError::MissingField("image"))?;
    let query = f.text("query")?.ok_or(InputError::MissingField("query"))?;
    check::query(&query, limits)?;
    let boxes = check::boxes_json(&f.text("boxes")?.ok_or(InputError::MissingField("boxes"))?)?;
    let d = depth_fields(&mut f)?;
    Ok(CaptureForm { image, query, boxes, depth: d.depth, depth_scale: d.scale, intrinsics: d.intrinsics })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_parse_and_refuse_out_of_range_values() {
        let l = Limits::default();
        assert_eq!(options(None, None, None, &l).unwrap(), (1, 0.0, None));
        assert_eq!(options(Some("3"), Some("0.25"), Some("off"), &l).unwrap(), (3, 0.25, Some(false)));
        for (k, s, c) in [(Some("0"), None, None), (Some("x"), None, None), (None, Some("1.5"), None), (None, None, Some("maybe"))] {
            assert!(matches!(options(k, s, c, &l), Err(InputError::InvalidField { .. })));
        }
        assert!(matches!(check::query("   ", &l), Err(InputError::EmptyQuery)));
        let (scale, k) = depth_options(true, Some("5000"), [Some("500"), Some("501"), Some("320"), Some("240")], None).unwrap();
        assert_eq!((scale, k.map(|k| k.k.fy)), (Some(5000.0), Some(501.0)));
        // camera_info beside any of fx, fy, cx, cy: told that they are alternatives.
        let ci = r#"{"K": [500, 0, 320, 0, 500, 240, 0, 0, 1]}"#;
        assert!(
            matches!(depth_options(true, None, [Some("500"), None, None, None], Some(ci)), Err(InputError::InvalidField { field: "camera_info", problem }) if problem.contains("alternatives") && problem.contains("fx"))
        );
        assert_eq!(depth_options(true, None, [None; 4], Some(ci)).unwrap().1.map(|k| k.k.cx), Some(320.0));
        assert!(matches!(depth_options(true, None, [Some("500"), None, None, None], None), Err(InputError::InvalidField { field: "fx", .. })));
        assert!(matches!(depth_options(false, Some("1000"), [None; 4], None), Err(InputError::NeedsDepth("`depth_scale`"))));
        assert!(matches!(depth_options(false, None, [Some("1"), Some("1"), Some("0"), Some("0")], None), Err(InputError::NeedsDepth(m)) if m.starts_with("the intrinsics")));
        assert!(matches!(depth_options(true, Some("-1"), [None; 4], None), Err(InputError::InvalidField { field: "depth_scale", .. })));
        assert!(matches!(check::query(&"a".repeat(1001), &l), Err(InputError::QueryTooLong { bytes: 1001, .. })));
    }
}
