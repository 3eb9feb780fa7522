//! The `POST /ground` multipart form: reads every field, checks names, types and ranges, and
//! yields a [`GroundForm`]. Image pixels are decoded later, off the async runtime.

use axum::body::Bytes;
use axum::extract::multipart::{Multipart, MultipartError};

use super::{InputError, Limits};

/// The fields of a grounding request, validated.
#[derive(Debug)]
pub struct GroundForm {
    /// Encoded image bytes (PNG or JPEG).
    pub image: Bytes,
    /// The phrase.
    pub query: String,
    /// How many distinct boxes to return.
    pub top_k: usize,
    /// Minimum score of a returned box.
    pub min_score: f32,
    /// CLAHE override (None: the model's default).
    pub clahe: Option<bool>,
}

const ACCEPTED: &str = "image, query, top_k, min_score, clahe";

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

/// Checks query text before tokenising.
pub fn validate_query(query: &str, limits: &Limits) -> Result<(), InputError> {
    if query.len() > limits.query_bytes {
        return Err(InputError::QueryTooLong { bytes: query.len(), limit: limits.query_bytes });
    }
    if query.trim().is_empty() {
        return Err(InputError::EmptyQuery);
    }
    Ok(())
}

/// Parses and validates the form's text options.
pub fn options(top_k: Option<&str>, min_score: Option<&str>, clahe: Option<&str>, limits: &Limits) -> Result<(usize, f32, Option<bool>), InputError> {
    let top_k = match top_k {
        None => 1,
        Some(s) => match s.trim().parse::<usize>() {
            Ok(k) if (1..=limits.top_k).contains(&k) => k,
            _ => return Err(InputError::InvalidField { field: "top_k", problem: format!("{s:?} is not an integer within 1..={}", limits.top_k) }),
        },
    };
    let min_score = match min_score {
        None => 0.0,
        Some(s) => match s.trim().parse::<f32>() {
            Ok(v) if (0.0..=1.0).contains(&v) => v,
            _ => return Err(InputError::InvalidField { field: "min_score", problem: format!("{s:?} is not a number within 0..=1") }),
        },
    };
    let clahe = clahe.map(|s| parse_bool("clahe", s)).transpose()?;
    Ok((top_k, min_score, clahe))
}

/// Reads the whole form.
pub async fn read(mut mp: Multipart, limits: &Limits) -> Result<GroundForm, InputError> {
    let (mut image, mut query, mut top_k, mut min_score, mut clahe) = (None, None, None, None, None);
    while let Some(field) = mp.next_field().await.map_err(|e| multipart_error(e, limits))? {
        let name = field.name().unwrap_or_default().to_string();
        let bytes = field.bytes().await.map_err(|e| multipart_error(e, limits))?;
        match name.as_str() {
            "image" => image = Some(bytes),
            "query" => query = Some(text("query", bytes)?),
            "top_k" => top_k = Some(text("top_k", bytes)?),
            "min_score" => min_score = Some(text("min_score", bytes)?),
            "clahe" => clahe = Some(text("clahe", bytes)?),
            _ => return Err(InputError::UnknownField { field: name, accepted: ACCEPTED }),
        }
    }
    let image = image.ok_or(InputError::MissingField("image"))?;
    let query = query.ok_or(InputError::MissingField("query"))?;
    validate_query(&query, limits)?;
    let (top_k, min_score, clahe) = options(top_k.as_deref(), min_score.as_deref(), clahe.as_deref(), limits)?;
    Ok(GroundForm { image, query, top_k, min_score, clahe })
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
        assert!(matches!(validate_query("   ", &l), Err(InputError::EmptyQuery)));
        assert!(matches!(validate_query(&"a".repeat(1001), &l), Err(InputError::QueryTooLong { bytes: 1001, .. })));
    }
}
