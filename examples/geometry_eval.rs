//! Point-cloud quality on rendered scenes, with the ground-truth box and with the model's own
//! box: mean precision and recall of the target's visible points, median centroid error.
//!
//! `cargo run --release --example geometry_eval -- [BUNDLE] [SCENES]`
//! (default models/zsg-lite-synth, 200 scenes; ZSG_ORT_LIB as for the server).

use zsg_serve::bundle::Bundle;
use zsg_serve::frame::DepthFrame;
use zsg_serve::geometry::{extract, summary};
use zsg_serve::model::session::BatchInputs;
use zsg_serve::synth::{generate_scene, SynthConfig};

#[derive(Default)]
struct Tally {
    precision: Vec<f64>,
    recall: Vec<f64>,
    centroid: Vec<f64>,
    no_cloud: usize,
}

impl Tally {
    fn report(&mut self, name: &str) {
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        self.centroid.sort_by(f64::total_cmp);
        let median = self.centroid.get(self.centroid.len() / 2).copied().unwrap_or(f64::NAN);
        println!("| {name} | {} | {} | {:.3} | {:.3} | {:.1} |", self.precision.len(), self.no_cloud, mean(&self.precision), mean(&self.recall), median * 1000.0);
    }
}

fn main() {
    let mut args = std::env::args().skip(1);
    let bundle = args.next().unwrap_or_else(|| zsg_serve::config::DEFAULT_MODEL.into());
    let scenes: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(200);
    let ort = std::env::var("ZSG_ORT_LIB").map(std::path::PathBuf::from).unwrap_or_else(|_| zsg_serve::config::default_ort_library());
    let mut b = Bundle::load(std::path::Path::new(&bundle), &ort, 2).expect("bundle loads");
    let cfg = SynthConfig {
        scenes,
        seed: 4242,
        styles: vec![zsg_serve::synth::scene::Style::Desk, zsg_serve::synth::scene::Style::Kitchen, zsg_serve::synth::scene::Style::MeetingRoom, zsg_serve::synth::scene::Style::SmallTable],
        ..SynthConfig::default()
    };
    let (mut gt, mut model) = (Tally::default(), Tally::default());
    for i in 0..cfg.scenes {
        let s = generate_scene(&cfg, i);
        let (w, h) = (s.record.width, s.record.height);
        let depth = DepthFrame { width: w, height: h, metres: s.depth.iter().map(|&mm| if mm == 0 { f32::NAN } else { mm as f32 / 1000.0 }).collect() };
        for q in s.samples.iter().filter(|q| q.target_ids.len() == 1) {
            let id = q.target_ids[0];
            let obj = &s.record.objects[id as usize - 1];
            let prepared = b.preprocessor.prepare(&s.rgb, w as usize, h as usize, &q.query, None).expect("synth queries prepare");
            let out = b
                .model
                .run(&BatchInputs { images: vec![&prepared.image], queries: vec![&prepared.query.vectors], detector_images: Vec::new(), trunk_images: Vec::new(), classifier_crops: Vec::new() })
                .expect("inference");
            let predicted = b.decoder.boxes(&out[0], 1, 0.0, w, h)[0].xyxy;
            for (tally, bbox) in [(&mut gt, obj.bbox), (&mut model, predicted)] {
                match extract(&depth, &s.record.intrinsics, &s.rgb, w, h, bbox) {
                    Ok(cloud) => {
                        let on = cloud.pixels.iter().filter(|&&p| s.mask[p as usize] == id).count();
                        let visible = s.mask.iter().zip(&s.depth).filter(|(m, d)| **m == id && **d > 0).count();
                        tally.precision.push(on as f64 / cloud.pixels.len() as f64);
                        tally.recall.push(on as f64 / visible.max(1) as f64);
                        let c = summary(&cloud).0;
                        tally.centroid.push((0..3).map(|k| (c[k] - obj.centroid[k]).powi(2)).sum::<f32>().sqrt() as f64);
                    }
                    Err(_) => tally.no_cloud += 1,
                }
            }
        }
    }
    println!("| box | queries | no cloud | mean precision | mean recall | median centroid error (mm) |\n|---|---|---|---|---|---|");
    gt.report("ground truth");
    model.report(&format!("model ({})", b.manifest.name));
}
