//! A bundle's files to and from the store: a bundle is the regular files at the top of its
//! directory (its `eval/` reports are not part of it), each kept once by its SHA-256. Fetching
//! one copies the files a bundle here already has (the detector and trunk a fine-tuned bundle
//! shares with its parent) and reads only the others from the database, into a directory made
//! under a temporary name and renamed whole, so no replica loads half a bundle.

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use super::store::{BundleFile, Store, StoreError};

fn sha256_of(path: &Path) -> std::io::Result<String> {
    let mut h = Sha256::new();
    let mut f = std::fs::File::open(path)?;
    std::io::copy(&mut f, &mut h)?;
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// Each file of the bundle in `dir` with its hash, and where it is.
fn list(dir: &Path) -> std::io::Result<Vec<(BundleFile, PathBuf)>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        if !path.is_file() {
            continue;
        }
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        out.push((BundleFile { path: name, sha256: sha256_of(&path)? }, path));
    }
    out.sort_by(|a, b| a.0.path.cmp(&b.0.path));
    Ok(out)
}

/// The files of the bundle in `dir`, hashed (off the async runtime).
pub(crate) async fn files_of(dir: &Path) -> Result<Vec<(BundleFile, PathBuf)>, String> {
    let dir = dir.to_path_buf();
    tokio::task::spawn_blocking(move || list(&dir).map_err(|e| format!("cannot read {}: {e}", dir.display()))).await.map_err(|e| e.to_string())?
}

/// The directory of bundle `version` under `root`, fetched from the store unless it is there;
/// files that one of `local` (bundle directories here) holds with the same hash are copied.
pub(crate) async fn fetch(store: &Store, version: &str, root: &Path, local: &[PathBuf]) -> Result<PathBuf, StoreError> {
    let bad = |problem: String| StoreError::Bundle { version: version.to_string(), problem };
    // A version is `name@hash`; only its safe characters make the directory's name.
    let name: String = version.chars().map(|c| if c.is_ascii_alphanumeric() || "-_.@".contains(c) { c } else { '_' }).collect();
    let dir = root.join(&name);
    if dir.join("manifest.json").exists() {
        return Ok(dir);
    }
    let files = store.bundle_files(version).await?;
    let mut have = Vec::new();
    for d in local.iter().filter(|d| d.is_dir()) {
        have.extend(files_of(d).await.map_err(bad)?);
    }
    let part = root.join(format!(".{name}.part-{}", std::process::id()));
    let _ = tokio::fs::remove_dir_all(&part).await;
    tokio::fs::create_dir_all(&part).await.map_err(|e| bad(format!("cannot create {}: {e}", part.display())))?;
    for f in &files {
        if f.path.contains('/') || f.path.starts_with('.') {
            return Err(bad(format!("the store names a file {:?} outside the bundle's directory", f.path)));
        }
        let to = part.join(&f.path);
        match have.iter().find(|(h, _)| h.sha256 == f.sha256) {
            Some((_, from)) => tokio::fs::copy(from, &to).await.map(|_| ()),
            None => tokio::fs::write(&to, store.blob(&f.sha256).await?).await,
        }
        .map_err(|e| bad(format!("cannot write {}: {e}", to.display())))?;
    }
    if let Err(e) = tokio::fs::rename(&part, &dir).await {
        let _ = tokio::fs::remove_dir_all(&part).await;
        // Another replica sharing the directory fetched it first.
        if !dir.join("manifest.json").exists() {
            return Err(bad(format!("cannot move it into {}: {e}", dir.display())));
        }
    }
    Ok(dir)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bundle_is_its_top_level_files_each_with_its_hash() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("manifest.json"), b"{}").unwrap();
        std::fs::write(dir.path().join("model.onnx"), b"graph").unwrap();
        std::fs::create_dir(dir.path().join("eval")).unwrap();
        std::fs::write(dir.path().join("eval/report.json"), b"not part of it").unwrap();
        let files = list(dir.path()).unwrap();
        let names: Vec<&str> = files.iter().map(|(f, _)| f.path.as_str()).collect();
        assert_eq!(names, ["manifest.json", "model.onnx"]);
        // SHA-256 of "{}".
        assert_eq!(files[0].0.sha256, "44136fa355b3678a1146ad16f7e8649e94fb4fc21fe77e8310c060f61caaff8a");
    }
}
