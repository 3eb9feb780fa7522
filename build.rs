//! Copies the pinned three.js modules from node_modules (installed by `npm ci`, which `make`
//! runs) into OUT_DIR, so the single binary serves the demo page's 3D view.

use std::path::Path;

fn main() {
    let out = std::env::var("OUT_DIR").expect("cargo sets OUT_DIR");
    let files = [
        ("node_modules/three/build/three.module.js", "three.module.js"),
        ("node_modules/three/build/three.core.js", "three.core.js"),
        ("node_modules/three/examples/jsm/controls/OrbitControls.js", "OrbitControls.js"),
    ];
    for (src, dst) in files {
        println!("cargo:rerun-if-changed={src}");
        let target = Path::new(&out).join(dst);
        if Path::new(src).exists() {
            std::fs::copy(src, &target).expect("copy three.js module");
        } else {
            println!("cargo:warning={src} is missing: run `npm ci` (make does) for the demo page's 3D view");
            std::fs::write(&target, "throw new Error('three.js is not installed in this build: run `npm ci` and rebuild (make run does both)');\n").expect("write placeholder");
        }
    }
}
