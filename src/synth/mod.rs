//! `zsg synth`: a deterministic renderer of robot-eye RGB-D tabletop scenes with exact ground
//! truth and referring expressions, written in the dataset format (`crate::dataset`).
//! The same seed gives byte-identical output on any number of threads.

pub mod catalog;
pub mod expressions;
pub(crate) mod math;
pub(crate) mod primitives;
pub(crate) mod render;
pub mod scene;
pub(crate) mod sensor;

use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::dataset::{Needs, ObjectRecord, PlaneRecord, PoseRecord, Sample, SceneRecord, TargetKind, FORMAT_VERSION, SAMPLES_FILE, SCENES_FILE};
use scene::{Plan, Style};

/// What to generate.
#[derive(Clone, Debug)]
pub struct SynthConfig {
    /// Number of scenes.
    pub scenes: usize,
    /// Master seed.
    pub seed: u64,
    /// Styles to draw from (round-robin by hash).
    pub styles: Vec<Style>,
    /// Image size.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Share of queries that are disambiguation queries.
    pub disambiguation: f32,
    /// Queries per scene.
    pub queries_per_scene: usize,
    /// Split name written into every record; "train" never uses held-out synonyms.
    pub split: String,
    /// Probability that a query on a non-train split also gets a held-out-synonym twin.
    pub synonym_twins: f32,
    /// Sensor noise on (false: exact depth, sharp RGB; for tests).
    pub noise: bool,
    /// Share of close-up scenes (camera 0.2–0.6 m away, at most four larger objects).
    pub closeups: f32,
    /// Share of scenes that also get a query naming something absent from them (no boxes).
    pub absent: f32,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            scenes: 100,
            seed: 0,
            styles: Style::ALL.to_vec(),
            width: 640,
            height: 480,
            disambiguation: 0.2,
            queries_per_scene: 3,
            split: "train".into(),
            synonym_twins: 0.0,
            noise: true,
            closeups: 0.0,
            absent: 0.0,
        }
    }
}

/// One generated scene: encoded frames and records.
pub struct SceneOutput {
    /// RGB8 pixels.
    pub rgb: Vec<u8>,
    /// Depth in millimetres.
    pub depth: Vec<u16>,
    /// Instance ids.
    pub mask: Vec<u16>,
    /// Ground truth.
    pub record: SceneRecord,
    /// Queries on it.
    pub samples: Vec<Sample>,
}

fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// How many of scene `i`'s queries are disambiguation queries, so that any prefix of scenes
/// holds the configured share up to rounding (a low-discrepancy quota, not a coin flip).
fn disamb_quota(i: usize, per_scene: usize, share: f32) -> usize {
    let f = |k: usize| ((k * per_scene) as f64 * share as f64 + 0.5).floor() as usize;
    (f(i + 1) - f(i)).min(per_scene)
}

fn object_records(r: &render::Render, scene: &scene::Scene) -> Vec<ObjectRecord> {
    let w = r.width as usize;
    let n = scene.objects.len();
    let mut bbox = vec![[u32::MAX, u32::MAX, 0u32, 0u32]; n];
    let mut center = vec![(0f64, 0f64); n];
    for (i, &id) in r.ids.iter().enumerate() {
        if id == 0 {
            continue;
        }
        let k = id as usize - 1;
        let (x, y) = ((i % w) as u32, (i / w) as u32);
        let b = &mut bbox[k];
        *b = [b[0].min(x), b[1].min(y), b[2].max(x + 1), b[3].max(y + 1)];
        center[k].0 += x as f64;
        center[k].1 += y as f64;
    }
    scene
        .objects
        .iter()
        .enumerate()
        .map(|(k, o)| {
            let (sum, count) = r.visible[k];
            let c = count.max(1) as f32;
            let b = if count == 0 { [0.0; 4] } else { bbox[k].map(|v| v as f32) };
            ObjectRecord {
                id: k as u16 + 1,
                category: o.category.name.to_string(),
                colour: o.colour.name.to_string(),
                bbox: b,
                pixels: count,
                center_px: [(center[k].0 / c as f64) as f32, (center[k].1 / c as f64) as f32],
                centroid: [sum.x / c, sum.y / c, sum.z / c],
                pose: Some(pose_record(&o.pose, &scene.camera)),
            }
        })
        .collect()
}

/// An object's true pose in the camera optical frame.
fn pose_record(p: &catalog::TruePose, camera: &scene::Camera) -> PoseRecord {
    let to_camera = camera.to_world.transpose();
    let rot = math::Mat3::rot_z(p.yaw);
    let [x, y, z] = [math::Vec3::new(1.0, 0.0, 0.0), math::Vec3::new(0.0, 1.0, 0.0), math::Vec3::new(0.0, 0.0, 1.0)].map(|a| {
        let c = to_camera.apply(rot.apply(a));
        [c.x, c.y, c.z]
    });
    let c = camera.to_camera(p.centre);
    PoseRecord { centre: [c.x, c.y, c.z], extents: [p.extents.x, p.extents.y, p.extents.z], rotation: crate::geometry::pose::quaternion(x, y, z), yaw: p.yaw }
}

/// The plane z = 0 the objects stand on, in the camera optical frame.
fn support_record(camera: &scene::Camera) -> PlaneRecord {
    let n = camera.to_world.transpose().apply(math::Vec3::new(0.0, 0.0, 1.0));
    let origin = camera.to_camera(math::Vec3::new(0.0, 0.0, 0.0));
    PlaneRecord { normal: [n.x, n.y, n.z], offset: -n.dot(origin) }
}

/// Generates scene `index` of `cfg`: a pure function of (cfg, index).
pub fn generate_scene(cfg: &SynthConfig, index: usize) -> SceneOutput {
    let mut rng = ChaCha8Rng::seed_from_u64(splitmix(cfg.seed ^ splitmix(index as u64)));
    let style = cfg.styles[(splitmix(cfg.seed.wrapping_add(index as u64)) % cfg.styles.len() as u64) as usize];
    let want = disamb_quota(index, cfg.queries_per_scene, cfg.disambiguation);
    let id = format!("{index:06}");
    let mut last = None;
    for attempt in 0..40 {
        let mut plan = Plan { count: rng.gen_range(2..=10), repeated: None, closeup: false };
        // Drawn only when asked for, so that datasets made without close-ups stay as they were.
        if cfg.closeups > 0.0 && rng.gen_bool(cfg.closeups as f64) {
            plan.closeup = true;
            plan.count = plan.count.min(4);
        }
        if want > 0 {
            let cat = scene::pick_category(style, &mut rng);
            let n = if cat.colours.len() >= 3 && rng.gen_bool(0.4) { 3 } else { 2 };
            plan.repeated = Some((cat, n));
            plan.count = plan.count.max(n + cfg.queries_per_scene - want.min(cfg.queries_per_scene) + 1);
        }
        let sc = scene::layout(style, &plan, cfg.width, cfg.height, &mut rng);
        let r = render::render(&sc, cfg.width, cfg.height);
        let objects = object_records(&r, &sc);
        let queries = expressions::choose(&objects, cfg.width, cfg.height, cfg.queries_per_scene, want, &mut rng);
        let done = queries.is_some() || attempt == 39;
        last = Some((sc, r, objects, queries.unwrap_or_default()));
        if done {
            break;
        }
    }
    let (sc, r, objects, queries) = last.expect("at least one attempt");
    let params =
        sensor::SensorParams { seed: rng.gen(), rgb_noise: if cfg.noise { rng.gen_range(1.0..4.0) } else { 0.0 }, blur: if cfg.noise { rng.gen_range(0.1..0.5) } else { 0.0 }, depth_noise: cfg.noise };
    let rgb = sensor::rgb8(&r, params);
    let depth = sensor::depth_mm(&r, params);
    let (image, depth_path, mask_path) = (format!("rgb/{id}.png"), format!("depth/{id}.png"), format!("mask/{id}.png"));
    let record = SceneRecord {
        version: FORMAT_VERSION,
        scene: id.clone(),
        image: image.clone(),
        depth: depth_path.clone(),
        mask: mask_path,
        style: style.name().to_string(),
        split: cfg.split.clone(),
        intrinsics: sc.camera.intrinsics,
        width: cfg.width,
        height: cfg.height,
        objects: objects.clone(),
        support_plane: Some(support_record(&sc.camera)),
    };
    // What every query on this scene shares; each query fills in its own phrase and targets.
    let scene_sample = Sample {
        version: FORMAT_VERSION,
        id: String::new(),
        image,
        depth: Some(depth_path),
        depth_scale: 1000.0,
        intrinsics: Some(sc.camera.intrinsics),
        width: cfg.width,
        height: cfg.height,
        query: String::new(),
        boxes: Vec::new(),
        target_kind: TargetKind::Category,
        needs: Needs::Category,
        disambiguation: false,
        heldout_words: false,
        style: Some(style.name().to_string()),
        split: Some(cfg.split.clone()),
        scene: Some(id.clone()),
        target_ids: Vec::new(),
        reference: None,
        twin_of: None,
        absent: false,
    };
    let mut samples = Vec::new();
    for (q, query) in queries.iter().enumerate() {
        let base = Sample {
            id: format!("{id}_{q}"),
            query: query.text.clone(),
            boxes: query.targets.iter().map(|t| objects[*t as usize - 1].bbox).collect(),
            target_kind: query.kind,
            needs: query.needs,
            disambiguation: query.disambiguation,
            target_ids: query.targets.clone(),
            reference: Some(query.reference.clone()),
            ..scene_sample.clone()
        };
        let twin = match &query.synonym_text {
            Some(text) if cfg.split != "train" && cfg.synonym_twins > 0.0 && rng.gen::<f32>() < cfg.synonym_twins => {
                Some(Sample { id: format!("{}_syn", base.id), query: text.clone(), heldout_words: true, twin_of: Some(base.id.clone()), ..base.clone() })
            }
            _ => None,
        };
        samples.push(base);
        samples.extend(twin);
    }
    // Drawn only when asked for, so that datasets made without absent queries stay as they were.
    if cfg.absent > 0.0 && rng.gen_bool(cfg.absent as f64) {
        if let Some((reference, text)) = expressions::absent(&objects, cfg.width, cfg.height, &mut rng) {
            let target_kind = if reference.colour.is_some() { TargetKind::Attribute } else { TargetKind::Category };
            samples.push(Sample { id: format!("{id}_absent"), query: text, target_kind, reference: Some(reference), absent: true, ..scene_sample });
        }
    }
    SceneOutput { rgb, depth, mask: r.ids, record, samples }
}

fn png_bytes(data: &[u8], w: u32, h: u32, ty: ExtendedColorType) -> Vec<u8> {
    let mut out = Vec::new();
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Sub).write_image(data, w, h, ty).expect("PNG encoding into memory");
    out
}

/// Encodes 16-bit samples as a big-endian 16-bit grey PNG.
pub fn png16(data: &[u16], w: u32, h: u32) -> Vec<u8> {
    let be: Vec<u8> = data.iter().flat_map(|v| v.to_be_bytes()).collect();
    // PngEncoder expects native-endian u16 bytes for L16.
    let ne: Vec<u8> = be.chunks(2).flat_map(|c| u16::from_be_bytes([c[0], c[1]]).to_ne_bytes()).collect();
    png_bytes(&ne, w, h, ExtendedColorType::L16)
}

/// Encodes RGB8 pixels as PNG.
pub fn png_rgb(data: &[u8], w: u32, h: u32) -> Vec<u8> {
    png_bytes(data, w, h, ExtendedColorType::Rgb8)
}

/// Writes a dataset of `cfg.scenes` scenes into `out`, in parallel; returns the sample count.
pub fn write_dataset(cfg: &SynthConfig, out: &Path) -> anyhow::Result<usize> {
    write_dataset_counted(cfg, out, &AtomicUsize::new(0))
}

/// As [`write_dataset`], adding one to `done` as each scene is written (for a progress display).
pub fn write_dataset_counted(cfg: &SynthConfig, out: &Path, done: &AtomicUsize) -> anyhow::Result<usize> {
    for sub in ["rgb", "depth", "mask"] {
        std::fs::create_dir_all(out.join(sub))?;
    }
    let results: Vec<anyhow::Result<(String, String)>> = (0..cfg.scenes)
        .into_par_iter()
        .map(|i| {
            let s = generate_scene(cfg, i);
            let (w, h) = (cfg.width, cfg.height);
            std::fs::write(out.join(&s.record.image), png_rgb(&s.rgb, w, h))?;
            std::fs::write(out.join(&s.record.depth), png16(&s.depth, w, h))?;
            std::fs::write(out.join(&s.record.mask), png16(&s.mask, w, h))?;
            let scene_line = serde_json::to_string(&s.record)?;
            let sample_lines = s.samples.iter().map(serde_json::to_string).collect::<Result<Vec<_>, _>>()?.join("\n");
            done.fetch_add(1, Ordering::Relaxed);
            Ok((scene_line, sample_lines))
        })
        .collect();
    let mut scenes = std::io::BufWriter::new(std::fs::File::create(out.join(SCENES_FILE))?);
    let mut samples = std::io::BufWriter::new(std::fs::File::create(out.join(SAMPLES_FILE))?);
    let mut count = 0;
    for r in results {
        let (scene_line, sample_lines) = r?;
        writeln!(scenes, "{scene_line}")?;
        if !sample_lines.is_empty() {
            count += sample_lines.lines().count();
            writeln!(samples, "{sample_lines}")?;
        }
    }
    scenes.flush()?;
    samples.flush()?;
    let info = serde_json::json!({
        "format_version": FORMAT_VERSION,
        "generator": format!("zsg synth {}", env!("CARGO_PKG_VERSION")),
        "seed": cfg.seed,
        "scenes": cfg.scenes,
        "samples": count,
        "size": [cfg.width, cfg.height],
        "styles": cfg.styles.iter().map(|s| s.name()).collect::<Vec<_>>(),
        "disambiguation": cfg.disambiguation,
        "closeups": cfg.closeups,
        "absent": cfg.absent,
        "split": cfg.split,
        "noise": cfg.noise,
    });
    std::fs::write(out.join("dataset.json"), serde_json::to_string_pretty(&info)? + "\n")?;
    Ok(count)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quota_holds_the_share_over_any_prefix() {
        for share in [0.0f32, 0.2, 0.5, 0.7] {
            let total: usize = (0..1000).map(|i| disamb_quota(i, 3, share)).sum();
            assert!((total as f32 / 3000.0 - share).abs() < 0.001, "share {share}: {total}");
        }
    }
}
