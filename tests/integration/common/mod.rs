//! Shared helpers for tests that run the real `zsg serve` binary on an ephemeral port against
//! the fixture bundle (tools/make_fixture_bundle.py; `make test` builds it first).

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

/// The fixture bundle directory.
pub(crate) fn fixture_bundle() -> PathBuf {
    let p = std::env::var_os("ZSG_TEST_BUNDLE").map(PathBuf::from).unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/fixture-bundle"));
    assert!(p.join("manifest.json").exists(), "fixture bundle {} is missing: run `make fixture` (or `make test`)", p.display());
    p
}

/// A copy of the fixture bundle in a temporary directory, its manifest changed by `edit`.
pub(crate) fn edited_fixture(edit: impl FnOnce(&mut serde_json::Value)) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for entry in std::fs::read_dir(fixture_bundle()).unwrap() {
        let path = entry.unwrap().path();
        if path.is_file() {
            std::fs::copy(&path, dir.path().join(path.file_name().unwrap())).unwrap();
        }
    }
    let manifest = dir.path().join("manifest.json");
    let mut m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&manifest).unwrap()).unwrap();
    edit(&mut m);
    std::fs::write(&manifest, serde_json::to_string_pretty(&m).unwrap()).unwrap();
    dir
}

/// A running server process, killed on drop.
pub(crate) struct Server {
    /// The child process.
    pub(crate) child: Child,
    /// Base URL, e.g. http://127.0.0.1:40123.
    pub(crate) base: String,
    /// Lines the server printed after the address.
    pub(crate) lines: mpsc::Receiver<String>,
}

impl Server {
    /// Starts `zsg serve` with extra flags and waits for its address (and for "ready" if `wait_ready`).
    pub(crate) fn start_with(extra: &[&str], wait_ready: bool) -> Server {
        Self::start_bundle(&fixture_bundle(), extra, wait_ready)
    }

    /// As [`Server::start_with`], serving the bundle in `bundle`.
    pub(crate) fn start_bundle(bundle: &std::path::Path, extra: &[&str], wait_ready: bool) -> Server {
        Self::start_env(bundle, extra, &[], wait_ready)
    }

    /// As [`Server::start_bundle`], with these environment variables set for the server.
    pub(crate) fn start_env(bundle: &std::path::Path, extra: &[&str], env: &[(&str, &std::ffi::OsStr)], wait_ready: bool) -> Server {
        // Loopback unless the test names its own address.
        let host = if extra.contains(&"--host") { &[][..] } else { &["--host", "127.0.0.1"][..] };
        let mut child = Command::new(env!("CARGO_BIN_EXE_zsg"))
            .arg("serve")
            .args(host)
            .args(["--port", "0", "--model"])
            .arg(bundle)
            .args(extra)
            .envs(env.iter().copied())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn zsg serve");
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let first = rx.recv_timeout(Duration::from_secs(30)).expect("server printed no address");
        let addr = first.split("http://").nth(1).and_then(|s| s.split_whitespace().next()).unwrap_or_else(|| panic!("unexpected first line {first:?}"));
        // A server on every address is reached on loopback.
        let base = format!("http://{}", addr.replace("0.0.0.0", "127.0.0.1"));
        if wait_ready {
            loop {
                let line = rx.recv_timeout(Duration::from_secs(30)).expect("server never became ready");
                if line == "ready" {
                    break;
                }
            }
        }
        Server { child, base, lines: rx }
    }

    /// Starts and waits until ready.
    pub(crate) fn start(extra: &[&str]) -> Server {
        Self::start_with(extra, true)
    }

    /// URL of a path.
    pub(crate) fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A black `w`×`h` PNG with a white rectangle.
pub(crate) fn png_with_square(w: u32, h: u32, x0: u32, y0: u32, x1: u32, y1: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| if x >= x0 && x < x1 && y >= y0 && y < y1 { image::Rgb([255, 255, 255]) } else { image::Rgb([0, 0, 0]) });
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png).unwrap();
    out
}

/// The same as JPEG.
pub(crate) fn jpeg_with_square(w: u32, h: u32, x0: u32, y0: u32, x1: u32, y1: u32) -> Vec<u8> {
    let img = image::load_from_memory(&png_with_square(w, h, x0, y0, x1, y1)).unwrap();
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Jpeg).unwrap();
    out
}

/// A multipart form with an image and a query.
pub(crate) fn form(image: Vec<u8>, query: &str) -> reqwest::multipart::Form {
    reqwest::multipart::Form::new().part("image", reqwest::multipart::Part::bytes(image).file_name("frame.png")).text("query", query.to_string())
}

fn crc32(data: &[u8]) -> u32 {
    let mut crc = 0xffff_ffffu32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 { (crc >> 1) ^ 0xedb8_8320 } else { crc >> 1 };
        }
    }
    !crc
}

/// A PNG whose header claims `w`×`h` pixels (a decompression-bomb shape) with almost no data.
pub(crate) fn png_header_claiming(w: u32, h: u32) -> Vec<u8> {
    let mut png = png_with_square(1, 1, 0, 0, 0, 0);
    // IHDR data starts after the 8-byte signature, 4-byte length and 4-byte type.
    png[16..20].copy_from_slice(&w.to_be_bytes());
    png[20..24].copy_from_slice(&h.to_be_bytes());
    let crc = crc32(&png[12..29]);
    png[29..33].copy_from_slice(&crc.to_be_bytes());
    png
}
