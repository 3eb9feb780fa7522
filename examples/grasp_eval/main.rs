//! Grasp geometry on rendered scenes: each visible object's cloud cut with its ground-truth box,
//! its oriented box and supporting plane compared with the renderer's true pose and size.
//!
//! `cargo run --release --example grasp_eval -- [SCENES] [SEED]`
//! (default 100 scenes of seed 4242, the held-out seed of `geometry_eval`; tabletop styles).

mod measure;

use measure::{median, ELONGATED, MIN_PIXELS};

fn main() {
    let mut args = std::env::args().skip(1);
    let scenes: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(100);
    let seed: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(4242);
    let mut e = measure::measure(scenes, seed);
    println!("{} objects with ≥ {MIN_PIXELS} visible pixels in {scenes} scenes (seed {seed}): {} without a cloud, {} without a plane", e.objects, e.no_cloud, e.no_plane);
    println!("| measure | objects | median error |\n|---|---|---|");
    println!("| up axis (standing on the table) | {} | {:.1}° |", e.up_deg.len(), median(&mut e.up_deg));
    println!("| height above the plane | {} | {:.1} % |", e.height.len(), 100.0 * median(&mut e.height));
    println!("| horizontal extent across the view | {} | {:.1} % |", e.across.len(), 100.0 * median(&mut e.across));
    println!("| yaw (elongated: extent ratio ≥ {ELONGATED}) | {} | {:.1}° |", e.yaw_deg.len(), median(&mut e.yaw_deg));
    println!("| horizontal extent along the view | {} | {:.1} % (signed median {:+.1} %) |", e.along.len(), 100.0 * median(&mut e.along), 100.0 * median(&mut e.along_signed));
}
