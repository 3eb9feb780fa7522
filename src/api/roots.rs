//! Where the paths a client may name must lie: `/model/reload`'s `dir` inside the bundle roots
//! (`ZSG_BUNDLE_ROOTS`), `/finetune`'s `holdout` inside the dataset roots (`ZSG_DATASET_ROOTS`).
//! A path is made absolute and its `..` resolved before any file is touched, so that one
//! outside is refused without a look at what is there; one inside is then resolved on disk,
//! and refused the same way when a symlink leads out.

use std::path::{Component, Path, PathBuf};

use super::error::ApiError;
use crate::input::InputError;

/// The directories a client-named path must lie in.
#[derive(Clone, Debug)]
pub(crate) struct Roots {
    /// Each root as configured, absolute and without `.` or `..` (resolved on disk at each
    /// check: a capture or fine-tuning directory is made only when first used).
    given: Vec<PathBuf>,
    /// The variable that sets them, named in refusals.
    variable: &'static str,
}

impl Roots {
    /// Roots `dirs`, set by `variable`.
    pub(crate) fn new(dirs: &[PathBuf], variable: &'static str) -> Self {
        Self { given: dirs.iter().map(|d| lexical(d)).collect(), variable }
    }

    /// The directory `asked` names, resolved on disk, when it lies inside a root; otherwise a
    /// 422 on `field` that says where paths may lie and nothing about `asked`'s own.
    pub(crate) fn confine(&self, field: &'static str, asked: &str) -> Result<PathBuf, ApiError> {
        let outside = || {
            let roots: Vec<String> = self.given.iter().map(|r| r.display().to_string()).collect();
            ApiError::Input(InputError::InvalidField {
                field,
                problem: format!(
                    "{field} must lie inside {} ({}); the server's {} sets where",
                    if roots.len() == 1 { "this directory" } else { "one of these directories" },
                    roots.join(", "),
                    self.variable
                ),
            })
        };
        let path = lexical(Path::new(asked));
        let resolved: Vec<PathBuf> = self.given.iter().filter_map(|r| r.canonicalize().ok()).collect();
        if !self.given.iter().chain(&resolved).any(|r| path.starts_with(r)) {
            return Err(outside());
        }
        let real = path.canonicalize().map_err(|_| ApiError::Input(InputError::InvalidField { field, problem: format!("{} does not exist (inside the allowed directories)", path.display()) }))?;
        if !resolved.iter().any(|r| real.starts_with(r)) {
            return Err(outside());
        }
        Ok(real)
    }
}

/// `p` made absolute (against the working directory) with `.` dropped and each `..` taking
/// away the component before it, without reading the file system.
fn lexical(p: &Path) -> PathBuf {
    let absolute = if p.is_absolute() { p.to_path_buf() } else { std::env::current_dir().unwrap_or_else(|_| PathBuf::from("/")).join(p) };
    let mut out = PathBuf::new();
    for c in absolute.components() {
        match c {
            Component::ParentDir => {
                out.pop();
            }
            Component::CurDir => {}
            other => out.push(other),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn problem(r: Result<PathBuf, ApiError>) -> String {
        match r {
            Err(ApiError::Input(InputError::InvalidField { problem, .. })) => problem,
            other => panic!("expected a refusal, got {other:?}"),
        }
    }

    #[test]
    fn a_path_inside_a_root_resolves_and_one_outside_is_refused_without_a_look() {
        let tmp = std::env::temp_dir().join(format!("zsg-roots-{}", std::process::id()));
        let (root, inside, elsewhere) = (tmp.join("bundles"), tmp.join("bundles/good"), tmp.join("secret"));
        std::fs::create_dir_all(&inside).unwrap();
        std::fs::create_dir_all(&elsewhere).unwrap();
        let roots = Roots::new(std::slice::from_ref(&root), "ZSG_BUNDLE_ROOTS");
        assert_eq!(roots.confine("dir", inside.to_str().unwrap()).unwrap(), inside.canonicalize().unwrap());
        // `..` out, an absolute path outside, and a missing one outside all read the same.
        let escapes = [format!("{}/../secret", root.display()), elsewhere.display().to_string(), "/etc".into(), "/no/such/dir".into()];
        let refusals: Vec<String> = escapes.iter().map(|p| problem(roots.confine("dir", p))).collect();
        assert!(refusals.iter().all(|r| r == &refusals[0] && r.contains("ZSG_BUNDLE_ROOTS") && !r.contains("secret")), "{refusals:?}");
        // A symlink inside pointing out is refused as the path it leads to.
        std::os::unix::fs::symlink(&elsewhere, root.join("link")).unwrap();
        assert_eq!(problem(roots.confine("dir", root.join("link").to_str().unwrap())), refusals[0]);
        // Missing inside: said, since it tells nothing about what lies outside.
        assert!(problem(roots.confine("dir", root.join("nope").to_str().unwrap())).contains("does not exist"));
        std::fs::remove_dir_all(&tmp).unwrap();
    }

    #[test]
    fn dots_resolve_without_the_file_system() {
        assert_eq!(lexical(Path::new("/a/b/../c/./d/..")), PathBuf::from("/a/c"));
        assert_eq!(lexical(Path::new("/../../x")), PathBuf::from("/x"));
    }
}
