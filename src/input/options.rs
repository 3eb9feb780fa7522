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
    count("top_k", k, 1..=limits.top_k)
}

/// Checks a whole-number setting against its allowed range.
pub fn count(field: &'static str, v: usize, range: std::ops::RangeInclusive<usize>) -> Result<usize, InputError> {
    if range.contains(&v) {
        Ok(v)
    } else {
        Err(InputError::InvalidField { field, problem: format!("{v} is not within {}..={}", range.start(), range.end()) })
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

/// Reads what the frames are (`frames`): auto, photo or render.
pub fn frames(s: &str) -> Result<crate::config::Frames, InputError> {
    s.trim().to_ascii_lowercase().parse().map_err(|problem: String| InputError::InvalidField {
        field: "frames",
        problem: format!("{problem}: say photo for a camera's frames, render for our renderer's scenes, auto to let the bundle's gate decide"),
    })
}

/// Checks depth units per metre.
pub fn depth_scale(v: f32) -> Result<f32, InputError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(InputError::InvalidField { field: "depth_scale", problem: "must be positive (units per metre, e.g. 1000 for millimetres)".into() })
    }
}

/// Parses boxes sent as JSON: a list of `[x1, y1, x2, y2]`, each of positive area (a single box
/// without the outer list is taken too).
pub fn boxes_json(text: &str) -> Result<Vec<[f32; 4]>, InputError> {
    let bad = |problem: String| InputError::InvalidField { field: "boxes", problem };
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| bad(format!("not JSON ({e}); send a list of [x1, y1, x2, y2], e.g. [[212, 140, 301, 188]]")))?;
    let list = match &v {
        serde_json::Value::Array(a) if a.first().is_some_and(|x| x.is_number()) => vec![v.clone()],
        serde_json::Value::Array(a) => a.clone(),
        _ => return Err(bad("must be a list of [x1, y1, x2, y2]".into())),
    };
    let boxes: Vec<[f32; 4]> = list
        .iter()
        .map(|b| {
            let n: Vec<f32> = b.as_array().map(|a| a.iter().filter_map(|x| x.as_f64()).map(|x| x as f32).collect()).unwrap_or_default();
            <[f32; 4]>::try_from(n).map_err(|_| bad(format!("{b} is not a box [x1, y1, x2, y2]")))
        })
        .collect::<Result<_, _>>()?;
    boxes_valid(&boxes)?;
    Ok(boxes)
}

/// Checks boxes: at most 100, each finite with x2 > x1 and y2 > y1.
pub fn boxes_valid(boxes: &[[f32; 4]]) -> Result<(), InputError> {
    let bad = |problem: String| InputError::InvalidField { field: "boxes", problem };
    if boxes.len() > 100 {
        return Err(bad(format!("{} boxes; at most 100", boxes.len())));
    }
    match boxes.iter().find(|b| !(b.iter().all(|v| v.is_finite()) && b[2] > b[0] && b[3] > b[1])) {
        Some(b) => Err(bad(format!("{b:?} is not a box [x1, y1, x2, y2] with x2 > x1 and y2 > y1"))),
        None => Ok(()),
    }
}

/// Checks that every box lies within a `width`×`height` frame.
pub fn boxes_within(boxes: &[[f32; 4]], width: u32, height: u32) -> Result<(), InputError> {
    match boxes.iter().find(|b| b[0] < 0.0 || b[1] < 0.0 || b[2] > width as f32 || b[3] > height as f32) {
        Some(b) => Err(InputError::InvalidField { field: "boxes", problem: format!("{b:?} reaches outside the {width}×{height} frame") }),
        None => Ok(()),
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
        assert_eq!(frames(" Photo").unwrap(), crate::config::Frames::Photo);
        assert!(matches!(frames("camera"), Err(InputError::InvalidField { field: "frames", .. })));
        assert!(matches!(query("  ", &limits), Err(InputError::EmptyQuery)));
        assert!(matches!(query(&"x".repeat(limits.query_bytes + 1), &limits), Err(InputError::QueryTooLong { .. })));
    }

    #[test]
    fn boxes_parse_as_a_list_or_one_box_and_bad_ones_name_the_field() {
        assert_eq!(boxes_json("[[1, 2, 30, 40], [5, 5, 6, 6]]").unwrap(), vec![[1.0, 2.0, 30.0, 40.0], [5.0, 5.0, 6.0, 6.0]]);
        assert_eq!(boxes_json("[1, 2, 30, 40]").unwrap(), vec![[1.0, 2.0, 30.0, 40.0]]);
        assert_eq!(boxes_json("[]").unwrap(), Vec::<[f32; 4]>::new());
        for bad in ["nope", "{}", "[[1, 2, 3]]", "[[5, 5, 4, 9]]", "[[1, 2, \"a\", 4]]"] {
            assert!(matches!(boxes_json(bad), Err(InputError::InvalidField { field: "boxes", .. })), "{bad}");
        }
        assert!(boxes_within(&[[0.0, 0.0, 640.0, 480.0]], 640, 480).is_ok());
        assert!(boxes_within(&[[0.0, 0.0, 641.0, 480.0]], 640, 480).is_err());
    }
}
