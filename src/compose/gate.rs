//! The frame gate: whether a frame is one of our renderer's scenes, which the ZSG network was
//! trained on and answers best, or a photograph, which the composed route answers. A logistic
//! regression on the detector's `pooled` output (`training/zsg_train/gate.py` fits it on rendered
//! frames against photographs and writes the bundle's `gate.json`).

use std::path::Path;

use serde::Deserialize;

use super::PartError;

/// The gate's coefficients.
#[derive(Clone, Debug, Deserialize)]
pub struct Gate {
    /// File format name, "zsg-gate".
    format: String,
    /// File format version, 1.
    format_version: u32,
    /// Feature means the weights were fitted after subtracting.
    mean: Vec<f32>,
    /// Feature scales the weights were fitted after dividing by.
    scale: Vec<f32>,
    /// Weight per standardised feature.
    weights: Vec<f32>,
    /// Offset.
    bias: f32,
    /// The P(render) from which a frame goes to the ZSG network.
    pub min_render: f32,
}

impl Gate {
    /// Reads `path`, checking its sizes agree with each other.
    pub fn load(path: &Path) -> Result<Self, PartError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| PartError::Read { path: p.clone(), problem: e.to_string() })?;
        let g: Gate = serde_json::from_str(&text).map_err(|e| PartError::Format { path: p.clone(), problem: e.to_string() })?;
        let n = g.weights.len();
        if g.format != "zsg-gate" || g.format_version != 1 || g.mean.len() != n || g.scale.len() != n || g.scale.iter().any(|s| *s <= 0.0) || !(0.0..=1.0).contains(&g.min_render) {
            return Err(PartError::Format { path: p, problem: format!("not a zsg-gate 1 file of {n} matching, positive-scaled features with min_render in [0, 1]") });
        }
        Ok(g)
    }

    /// The probability that the frame with these pooled detector features is a render; None when
    /// the detector gave another number of features than the gate was fitted on.
    pub fn render_probability(&self, pooled: &[f32]) -> Option<f32> {
        if pooled.len() != self.weights.len() {
            return None;
        }
        let z = self.bias + pooled.iter().zip(&self.mean).zip(&self.scale).zip(&self.weights).map(|(((x, m), s), w)| (x - m) / s * w).sum::<f32>();
        Some(1.0 / (1.0 + (-z).exp()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_probability_is_the_logistic_of_the_standardised_features() {
        let g = Gate { format: "zsg-gate".into(), format_version: 1, mean: vec![1.0, 0.0], scale: vec![2.0, 1.0], weights: vec![1.0, -1.0], bias: 0.5, min_render: 0.5 };
        // z = 0.5 + (3 - 1) / 2 * 1 - 2 * 1 = -0.5
        let p = g.render_probability(&[3.0, 2.0]).unwrap();
        assert!((p - 1.0 / (1.0 + 0.5f32.exp())).abs() < 1e-6);
        assert!(g.render_probability(&[1.0]).is_none());
    }
}
