//! Checks of the request options, shared by the `POST /ground` form, the WebSocket stream's
//! `config` message and `zsg ground`: each option is refused the same way whichever door it came
//! through.

use super::{InputError, Limits};

/// Checks query text before tokenising.
pub fn query(text: &str, limits: &Limits) -> Result<(), InputError> {
    if text.len() > limits.query_bytes {
        return Err(InputError::QueryTooLong { bytes: text.len(), limit: limits.query_bytes });
    }
    if text.trim().is_empty() {
        return Err(InputError::EmptyQuery);
    }
    Ok(())
}

/// Checks the number of distinct boxes asked for.
pub fn top_k(k: usize, limits: &Limits) -> Result<usize, InputError> {
    if (1..=limits.top_k).contains(&k) {
        Ok(k)
    } else {
        Err(InputError::InvalidField { field: "top_k", problem: format!("{k} is not within 1..={}", limits.top_k) })
    }
}

/// Checks a threshold on scores or confidences (`min_score`, `min_confidence`).
pub fn unit_interval(field: &'static str, v: f32) -> Result<f32, InputError> {
    if (0.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        Err(InputError::InvalidField { field, problem: format!("{v} is not a number within 0..=1") })
    }
}

/// Checks depth units per metre.
pub fn depth_scale(v: f32) -> Result<f32, InputError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(InputError::InvalidField { field: "depth_scale", problem: "must be positive (units per metre, e.g. 1000 for millimetres)".into() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_of_range_options_name_their_field() {
        let limits = Limits::default();
        assert_eq!(top_k(3, &limits).unwrap(), 3);
        assert!(matches!(top_k(0, &limits), Err(InputError::InvalidField { field: "top_k", .. })));
        assert!(matches!(top_k(limits.top_k + 1, &limits), Err(InputError::InvalidField { field: "top_k", .. })));
        assert!(matches!(unit_interval("min_confidence", 1.5), Err(InputError::InvalidField { field: "min_confidence", .. })));
        assert!(matches!(unit_interval("min_score", f32::NAN), Err(InputError::InvalidField { field: "min_score", .. })));
        assert!(matches!(depth_scale(0.0), Err(InputError::InvalidField { field: "depth_scale", .. })));
        assert!(matches!(query("  ", &limits), Err(InputError::EmptyQuery)));
        assert!(matches!(query(&"x".repeat(limits.query_bytes + 1), &limits), Err(InputError::QueryTooLong { .. })));
    }
}
