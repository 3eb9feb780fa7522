//! The capture set: samples a person or a robot records from the service's own frames (a frame,
//! its phrase and the right box) for fine-tuning, kept in a dataset directory of format v1
//! (docs/dataset.md). It knows nothing of HTTP. Durable by construction: each image is written
//! to a temporary file, synced and renamed into place before its record is appended to
//! `samples.jsonl` and synced, so a crash at any point loses at most the sample being written;
//! deletion rewrites the record file through a synced temporary file and a rename. Opening the
//! directory repairs what a crash can leave: a record line cut short, images no record names.

use std::collections::HashSet;
use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use crate::camera::Intrinsics;
use crate::dataset::{self, Sample, FORMAT_VERSION, SAMPLES_FILE};

/// How much the capture set may hold.
#[derive(Clone, Copy, Debug, serde::Serialize, utoipa::ToSchema)]
pub struct CaptureLimits {
    /// Most samples.
    pub max_samples: usize,
    /// Most bytes of image files.
    pub max_bytes: u64,
}

/// A sample to record: the frame as it was sent, and its answer.
pub struct NewCapture {
    /// The RGB frame, encoded (PNG or JPEG).
    pub rgb: Vec<u8>,
    /// Its file extension (`png` or `jpg`).
    pub rgb_ext: &'static str,
    /// The registered depth frame as a 16-bit PNG, if any.
    pub depth_png: Option<Vec<u8>>,
    /// Depth units per metre.
    pub depth_scale: f32,
    /// The frame's intrinsics, if known.
    pub intrinsics: Option<Intrinsics>,
    /// Frame width in pixels.
    pub width: u32,
    /// Frame height in pixels.
    pub height: u32,
    /// The phrase.
    pub query: String,
    /// The right box(es), `[x1, y1, x2, y2]` in pixels; empty for a phrase naming nothing there.
    pub boxes: Vec<[f32; 4]>,
}

/// Why a capture-set operation failed.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    /// The set is at its sample or byte limit.
    #[error("the capture set is full ({what}); delete samples (DELETE /captures/{{id}}) or raise the limit")]
    Full {
        /// Which limit, with its numbers and setting.
        what: String,
    },
    /// No sample has this id.
    #[error("no captured sample {0:?}; GET /captures lists them")]
    NoSuchSample(String),
    /// The directory or a file could not be read or written.
    #[error("the capture directory {dir}: {problem}")]
    Io {
        /// The capture directory.
        dir: String,
        /// What failed.
        problem: String,
    },
}

/// The capture set in one directory; its operations block on the disk (call them off the
/// async runtime) and are serialised by one lock.
pub struct CaptureStore {
    /// The dataset directory.
    dir: PathBuf,
    /// What it may hold.
    limits: CaptureLimits,
    /// The records and totals, loaded on first use (so that a server whose directory cannot be
    /// made still starts, and says why when a capture is asked for).
    state: Mutex<Option<State>>,
}

/// What the lock guards.
struct State {
    /// Every record, in file order.
    samples: Vec<Sample>,
    /// Bytes of the image files the records name.
    bytes: u64,
    /// The number the next id gets.
    next: u64,
}

/// The ids captures get: `cap-` and a number.
const ID_PREFIX: &str = "cap-";

/// The id of the `n`-th capture.
pub fn id_of(n: u64) -> String {
    format!("{ID_PREFIX}{n:06}")
}

/// Whether a set holding `count` samples of `bytes` has room for one more of `size` bytes.
pub fn check_room(limits: CaptureLimits, count: usize, bytes: u64, size: u64) -> Result<(), CaptureError> {
    if count >= limits.max_samples {
        return Err(CaptureError::Full { what: format!("{} samples, the limit (ZSG_CAPTURE_MAX_SAMPLES)", limits.max_samples) });
    }
    if bytes + size > limits.max_bytes {
        return Err(CaptureError::Full { what: format!("{} MiB held, {} MiB more would pass the limit of {} MiB (ZSG_CAPTURE_MAX_MIB)", bytes >> 20, size.div_ceil(1 << 20), limits.max_bytes >> 20) });
    }
    Ok(())
}

impl NewCapture {
    /// Bytes its files take.
    pub fn size(&self) -> u64 {
        (self.rgb.len() + self.depth_png.as_ref().map_or(0, Vec::len)) as u64
    }

    /// Its dataset record under `id`, its files named after it.
    pub fn record(&self, id: String) -> Sample {
        Sample {
            version: FORMAT_VERSION,
            image: format!("rgb/{id}.{}", self.rgb_ext),
            depth: self.depth_png.as_ref().map(|_| format!("depth/{id}.png")),
            id,
            depth_scale: self.depth_scale,
            intrinsics: self.intrinsics,
            width: self.width,
            height: self.height,
            query: self.query.clone(),
            absent: self.boxes.is_empty(),
            boxes: self.boxes.clone(),
            target_kind: crate::dataset::TargetKind::Category,
            needs: crate::dataset::Needs::Category,
            disambiguation: false,
            heldout_words: false,
            style: None,
            split: None,
            scene: None,
            target_ids: Vec::new(),
            reference: None,
            twin_of: None,
        }
    }
}

/// Writes a dataset directory: `files` (path relative to `dir`, bytes) and the records. For a
/// job's copy of a shared capture set, written once and read by the job.
pub fn write_dataset(dir: &Path, records: &[Sample], files: &[(String, Vec<u8>)]) -> std::io::Result<()> {
    for sub in ["rgb", "depth"] {
        fs::create_dir_all(dir.join(sub))?;
    }
    for (rel, bytes) in files {
        fs::write(dir.join(rel), bytes)?;
    }
    let mut text = String::new();
    for r in records {
        text.push_str(&serde_json::to_string(r).map_err(std::io::Error::other)?);
        text.push('\n');
    }
    fs::write(dir.join(SAMPLES_FILE), text)
}

impl CaptureStore {
    /// A store over `dir` (made when first written), within `limits`.
    pub fn new(dir: PathBuf, limits: CaptureLimits) -> Self {
        Self { dir, limits, state: Mutex::new(None) }
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The limits.
    pub fn limits(&self) -> CaptureLimits {
        self.limits
    }

    fn io(&self, what: &str, e: impl std::fmt::Display) -> CaptureError {
        CaptureError::Io { dir: self.dir.display().to_string(), problem: format!("{what}: {e}") }
    }

    fn with<T>(&self, f: impl FnOnce(&mut State) -> Result<T, CaptureError>) -> Result<T, CaptureError> {
        let mut guard = self.state.lock().unwrap_or_else(|p| p.into_inner());
        if guard.is_none() {
            *guard = Some(self.load()?);
        }
        f(guard.as_mut().expect("loaded above"))
    }

    /// Reads the directory, repairing a record line a crash cut short and removing image files
    /// that no record names (written before a crash, never acknowledged).
    fn load(&self) -> Result<State, CaptureError> {
        for sub in ["rgb", "depth"] {
            fs::create_dir_all(self.dir.join(sub)).map_err(|e| self.io("cannot create it", e))?;
        }
        let path = self.dir.join(SAMPLES_FILE);
        if let Ok(text) = fs::read(&path) {
            if !text.is_empty() && !text.ends_with(b"\n") {
                let keep = text.iter().rposition(|b| *b == b'\n').map_or(0, |i| i + 1);
                let f = OpenOptions::new().write(true).open(&path).map_err(|e| self.io("cannot repair samples.jsonl", e))?;
                f.set_len(keep as u64).and_then(|_| f.sync_all()).map_err(|e| self.io("cannot repair samples.jsonl", e))?;
            }
        }
        let samples: Vec<Sample> = if path.exists() { dataset::read_jsonl(&path).map_err(|e| self.io("unreadable records", e))? } else { Vec::new() };
        let named: HashSet<String> = samples.iter().flat_map(|s| std::iter::once(s.image.clone()).chain(s.depth.clone())).collect();
        for sub in ["rgb", "depth"] {
            for entry in fs::read_dir(self.dir.join(sub)).map_err(|e| self.io("cannot list it", e))?.flatten() {
                let rel = format!("{sub}/{}", entry.file_name().to_string_lossy());
                if !named.contains(&rel) {
                    let _ = fs::remove_file(entry.path());
                }
            }
        }
        let bytes = named.iter().map(|rel| fs::metadata(self.dir.join(rel)).map(|m| m.len()).unwrap_or(0)).sum();
        let next = samples.iter().filter_map(|s| s.id.strip_prefix(ID_PREFIX)?.parse::<u64>().ok()).max().map_or(1, |n| n + 1);
        Ok(State { samples, bytes, next })
    }

    /// Records a sample: its files first (each synced and renamed into place), then its record
    /// (appended and synced). Returns the record as stored.
    pub fn add(&self, c: NewCapture) -> Result<Sample, CaptureError> {
        self.with(|st| {
            let size = c.size();
            check_room(self.limits, st.samples.len(), st.bytes, size)?;
            let sample = c.record(id_of(st.next));
            self.write_file(&sample.image, &c.rgb)?;
            if let (Some(rel), Some(d)) = (&sample.depth, &c.depth_png) {
                self.write_file(rel, d)?;
            }
            let mut line = serde_json::to_string(&sample).map_err(|e| self.io("cannot write a record", e))?;
            line.push('\n');
            let mut f = OpenOptions::new().create(true).append(true).open(self.dir.join(SAMPLES_FILE)).map_err(|e| self.io("cannot open samples.jsonl", e))?;
            f.write_all(line.as_bytes()).and_then(|_| f.sync_all()).map_err(|e| self.io("cannot append to samples.jsonl", e))?;
            st.samples.push(sample.clone());
            st.bytes += size;
            st.next += 1;
            Ok(sample)
        })
    }

    /// Every record, oldest first, and the bytes their images take.
    pub fn list(&self) -> Result<(Vec<Sample>, u64), CaptureError> {
        self.with(|st| Ok((st.samples.clone(), st.bytes)))
    }

    /// One record.
    pub fn get(&self, id: &str) -> Result<Sample, CaptureError> {
        self.with(|st| st.samples.iter().find(|s| s.id == id).cloned().ok_or_else(|| CaptureError::NoSuchSample(id.to_string())))
    }

    /// Deletes a record: the record file is rewritten without it (through a synced temporary
    /// file and a rename), then its images are removed.
    pub fn delete(&self, id: &str) -> Result<(), CaptureError> {
        self.with(|st| {
            let at = st.samples.iter().position(|s| s.id == id).ok_or_else(|| CaptureError::NoSuchSample(id.to_string()))?;
            let mut text = String::new();
            for s in st.samples.iter().filter(|s| s.id != id) {
                text.push_str(&serde_json::to_string(s).map_err(|e| self.io("cannot write a record", e))?);
                text.push('\n');
            }
            self.write_file(SAMPLES_FILE, text.as_bytes())?;
            let gone = st.samples.remove(at);
            for rel in std::iter::once(&gone.image).chain(gone.depth.as_ref()) {
                st.bytes -= fs::metadata(self.dir.join(rel)).map(|m| m.len()).unwrap_or(0).min(st.bytes);
                let _ = fs::remove_file(self.dir.join(rel));
            }
            Ok(())
        })
    }

    /// Writes `bytes` to `rel` atomically: a synced temporary file renamed into place, and the
    /// directory synced so the rename itself survives a crash.
    fn write_file(&self, rel: &str, bytes: &[u8]) -> Result<(), CaptureError> {
        let path = self.dir.join(rel);
        let tmp = path.with_extension("tmp");
        let write = || -> std::io::Result<()> {
            let mut f = File::create(&tmp)?;
            f.write_all(bytes)?;
            f.sync_all()?;
            fs::rename(&tmp, &path)?;
            File::open(path.parent().unwrap_or(&self.dir))?.sync_all()
        };
        write().map_err(|e| {
            let _ = fs::remove_file(&tmp);
            self.io(&format!("cannot write {rel}"), e)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn capture(query: &str) -> NewCapture {
        NewCapture {
            rgb: vec![1, 2, 3],
            rgb_ext: "png",
            depth_png: Some(vec![4, 5]),
            depth_scale: 1000.0,
            intrinsics: None,
            width: 4,
            height: 3,
            query: query.into(),
            boxes: vec![[0.0, 0.0, 2.0, 2.0]],
        }
    }

    fn store(dir: &Path, max_samples: usize) -> CaptureStore {
        CaptureStore::new(dir.to_path_buf(), CaptureLimits { max_samples, max_bytes: 1 << 20 })
    }

    #[test]
    fn samples_are_stored_in_the_dataset_format_listed_and_deleted() {
        let dir = tempfile::tempdir().unwrap();
        let s = store(dir.path(), 10);
        let a = s.add(capture("the mug")).unwrap();
        let b = s.add(capture("the bowl")).unwrap();
        assert_eq!((a.id.as_str(), b.id.as_str(), a.image.as_str(), a.depth.as_deref()), ("cap-000001", "cap-000002", "rgb/cap-000001.png", Some("depth/cap-000001.png")));
        let on_disk: Vec<Sample> = dataset::read_jsonl(&dir.path().join(SAMPLES_FILE)).unwrap();
        assert_eq!(on_disk, vec![a.clone(), b.clone()]);
        assert_eq!(s.list().unwrap().1, 10);
        s.delete(&a.id).unwrap();
        assert!(!dir.path().join(&a.image).exists() && dir.path().join(&b.image).exists());
        assert_eq!(dataset::read_jsonl::<Sample>(&dir.path().join(SAMPLES_FILE)).unwrap(), vec![b.clone()]);
        assert!(matches!(s.delete(&a.id), Err(CaptureError::NoSuchSample(_))));
        // Ids keep counting after a reopen, past the deleted one.
        let again = store(dir.path(), 10);
        assert_eq!(again.add(capture("the cup")).unwrap().id, "cap-000003");
    }

    #[test]
    fn the_limits_refuse_more_samples_naming_the_setting() {
        let dir = tempfile::tempdir().unwrap();
        let s = store(dir.path(), 1);
        s.add(capture("the mug")).unwrap();
        let e = s.add(capture("the bowl")).unwrap_err();
        assert!(matches!(&e, CaptureError::Full { what } if what.contains("ZSG_CAPTURE_MAX_SAMPLES")), "{e}");
        let tiny = CaptureStore::new(tempfile::tempdir().unwrap().keep(), CaptureLimits { max_samples: 10, max_bytes: 4 });
        assert!(matches!(tiny.add(capture("the mug")), Err(CaptureError::Full { .. })));
    }

    #[test]
    fn opening_repairs_a_cut_record_and_drops_images_no_record_names() {
        let dir = tempfile::tempdir().unwrap();
        let kept = store(dir.path(), 10).add(capture("the mug")).unwrap();
        // A crash mid-append, and one between writing an image and its record.
        let mut f = OpenOptions::new().append(true).open(dir.path().join(SAMPLES_FILE)).unwrap();
        f.write_all(br#"{"version":1,"id":"cap-000002","ima"#).unwrap();
        fs::write(dir.path().join("rgb/cap-000002.png"), b"orphan").unwrap();
        let s = store(dir.path(), 10);
        assert_eq!(s.list().unwrap().0, vec![kept.clone()]);
        assert!(!dir.path().join("rgb/cap-000002.png").exists());
        assert!(dataset::read_jsonl::<Sample>(&dir.path().join(SAMPLES_FILE)).is_ok());
        assert_eq!(s.add(capture("the bowl")).unwrap().id, "cap-000002");
    }
}
