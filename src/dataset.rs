//! The one dataset format: a versioned JSONL manifest, one grounding sample a line, beside PNG
//! files referenced by relative paths. `zsg synth` writes it, training reads it, and samples a
//! user collects on a robot or imports from a real dataset use it too. Unknown fields are
//! ignored on read, so later versions can add fields without breaking older readers.
//! Documented for people in `docs/dataset.md`.

use std::io::{BufRead, BufReader};
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;

/// Version written into every record; readers accept this version and refuse newer ones.
pub const FORMAT_VERSION: u32 = 1;

/// File name of the sample manifest inside a dataset directory.
pub const SAMPLES_FILE: &str = "samples.jsonl";
/// File name of the per-scene ground truth (synthetic data only).
pub const SCENES_FILE: &str = "scenes.jsonl";

/// What kind of referring expression a sample is, as the paper breaks accuracy down.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetKind {
    /// "the bowl".
    Category,
    /// "the red mug".
    Attribute,
    /// "the can left of the bowl", "the leftmost bottle".
    Spatial,
    /// "the soda cans": every instance is the target.
    Plural,
}

/// What resolving a query needs beyond the category.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Needs {
    /// The category alone picks the target.
    Category,
    /// The colour word is needed.
    Colour,
    /// A position word is needed.
    Position,
}

/// The structured meaning of a generated query, so its target can be re-derived from the scene.
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Reference {
    /// Category name of the target(s).
    pub category: String,
    /// Colour word, when the query names one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub colour: Option<String>,
    /// Spatial relation ("leftmost", "left_of", "next_to", ...), when the query uses one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub relation: Option<String>,
    /// Category of the landmark object for relations such as "left_of".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub landmark: Option<String>,
    /// Whether every instance is meant.
    #[serde(default)]
    pub plural: bool,
}

fn default_depth_scale() -> f32 {
    1000.0
}

/// One image–query pair with its answer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Format version of this record.
    pub version: u32,
    /// Unique id within the dataset.
    pub id: String,
    /// RGB image path, relative to the manifest's directory.
    pub image: String,
    /// Registered depth path (16-bit PNG), relative, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<String>,
    /// Depth units per metre (1000 for millimetres).
    #[serde(default = "default_depth_scale")]
    pub depth_scale: f32,
    /// Intrinsics of the RGB frame, if known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intrinsics: Option<Intrinsics>,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// The referring expression.
    pub query: String,
    /// Target boxes [x1, y1, x2, y2] in pixels (x2, y2 exclusive); several for plural queries.
    pub boxes: Vec<[f32; 4]>,
    /// Kind of expression.
    #[serde(default = "default_kind")]
    pub target_kind: TargetKind,
    /// What resolving it needs.
    #[serde(default = "default_needs")]
    pub needs: Needs,
    /// True when the target shares its category with another visible object.
    #[serde(default)]
    pub disambiguation: bool,
    /// True when the query uses a held-out synonym instead of the trained word.
    #[serde(default)]
    pub heldout_words: bool,
    /// Scene style ("kitchen"), if known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub style: Option<String>,
    /// Split ("train", "test", ...), if assigned.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub split: Option<String>,
    /// Scene id, linking to `scenes.jsonl` for synthetic data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<String>,
    /// Object ids of the target(s) within the scene record.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub target_ids: Vec<u16>,
    /// The query's structured meaning (synthetic data).
    #[serde(default, rename = "ref", skip_serializing_if = "Option::is_none")]
    pub reference: Option<Reference>,
    /// For a held-out-synonym sample, the id of the same query with the trained word.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub twin_of: Option<String>,
    /// The phrase names nothing in the image (`boxes` is empty): the right answer is "not found".
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub absent: bool,
}

fn default_kind() -> TargetKind {
    TargetKind::Category
}
fn default_needs() -> Needs {
    Needs::Category
}

impl Sample {
    /// The union of the target boxes.
    pub fn union_box(&self) -> [f32; 4] {
        self.boxes.iter().fold([f32::MAX, f32::MAX, f32::MIN, f32::MIN], |u, b| [u[0].min(b[0]), u[1].min(b[1]), u[2].max(b[2]), u[3].max(b[3])])
    }
}

/// Ground truth of one object in a synthetic scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectRecord {
    /// Value of this object's pixels in the instance mask.
    pub id: u16,
    /// Category name.
    pub category: String,
    /// Colour word.
    pub colour: String,
    /// Visible box from the mask [x1, y1, x2, y2], x2/y2 exclusive.
    pub bbox: [f32; 4],
    /// Number of visible pixels.
    pub pixels: u32,
    /// Mean pixel position of the visible mask [u, v].
    pub center_px: [f32; 2],
    /// Centroid of the visible surface in the camera optical frame, metres.
    pub centroid: [f32; 3],
    /// The object's true pose and size (rendered scenes; left out where unknown).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<PoseRecord>,
}

/// An object's box in its own frame (z up along the supporting plane's normal, x the length it
/// was built along), in the camera optical frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseRecord {
    /// Centre of the box, metres.
    pub centre: [f32; 3],
    /// Full lengths along the object's own x, y and z, metres.
    pub extents: [f32; 3],
    /// The object's axes as a unit quaternion (x, y, z, w).
    pub rotation: [f32; 4],
    /// Rotation about the supporting plane's normal in the scene's world frame, radians.
    pub yaw: f32,
}

/// A plane normal·p + offset = 0 in the camera optical frame, normal pointing up.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlaneRecord {
    /// Unit normal.
    pub normal: [f32; 3],
    /// Offset, metres (the camera's height above the plane).
    pub offset: f32,
}

/// Ground truth of one synthetic scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneRecord {
    /// Format version.
    pub version: u32,
    /// Scene id.
    pub scene: String,
    /// RGB path, relative.
    pub image: String,
    /// Depth path, relative.
    pub depth: String,
    /// Instance mask path (16-bit PNG; 0 = background, else the object's id), relative.
    pub mask: String,
    /// Style name.
    pub style: String,
    /// Split name.
    pub split: String,
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// The objects, visible or not.
    pub objects: Vec<ObjectRecord>,
    /// The surface the objects stand on (rendered scenes; left out where unknown).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub support_plane: Option<PlaneRecord>,
}

/// Errors reading a dataset.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // each variant's message names its fields
pub enum DatasetError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io { path: String, source: std::io::Error },
    /// A line is not a valid record.
    #[error("{path}:{line}: not a valid record: {source}")]
    Parse { path: String, line: usize, source: serde_json::Error },
    /// A record is of a newer format version than this build understands.
    #[error("{path}:{line}: format version {found} is newer than {FORMAT_VERSION}; upgrade zsg")]
    Version { path: String, line: usize, found: u32 },
}

/// Reads every record of a JSONL file.
pub fn read_jsonl<T: for<'de> Deserialize<'de> + HasVersion>(path: &Path) -> Result<Vec<T>, DatasetError> {
    let p = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|source| DatasetError::Io { path: p.clone(), source })?;
    let mut out = Vec::new();
    for (n, line) in BufReader::new(file).lines().enumerate() {
        let line = line.map_err(|source| DatasetError::Io { path: p.clone(), source })?;
        if line.trim().is_empty() {
            continue;
        }
        let rec: T = serde_json::from_str(&line).map_err(|source| DatasetError::Parse { path: p.clone(), line: n + 1, source })?;
        if rec.version() > FORMAT_VERSION {
            return Err(DatasetError::Version { path: p, line: n + 1, found: rec.version() });
        }
        out.push(rec);
    }
    Ok(out)
}

/// Records that carry a format version.
pub trait HasVersion {
    /// The record's version.
    fn version(&self) -> u32;
}
impl HasVersion for Sample {
    fn version(&self) -> u32 {
        self.version
    }
}
impl HasVersion for SceneRecord {
    fn version(&self) -> u32 {
        self.version
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_minimal_user_sample_reads_with_defaults_and_extra_fields_are_ignored() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(SAMPLES_FILE);
        std::fs::write(&p, r#"{"version":1,"id":"a","image":"rgb/a.jpg","width":640,"height":480,"query":"the mug","boxes":[[1,2,30,40]],"operator":"ann"}"#).unwrap();
        let s: Vec<Sample> = read_jsonl(&p).unwrap();
        assert_eq!(s[0].depth_scale, 1000.0);
        assert_eq!(s[0].target_kind, TargetKind::Category);
        assert_eq!(s[0].union_box(), [1.0, 2.0, 30.0, 40.0]);
    }

    #[test]
    fn newer_versions_are_refused_with_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(SAMPLES_FILE);
        std::fs::write(&p, "\n{\"version\":9,\"id\":\"a\",\"image\":\"x.png\",\"width\":1,\"height\":1,\"query\":\"q\",\"boxes\":[]}").unwrap();
        let err = read_jsonl::<Sample>(&p).unwrap_err().to_string();
        assert!(err.contains(":2:") && err.contains("version 9"), "{err}");
    }
}
