//! Rendered-scene tests of `zsg synth`: determinism, ground truth consistency, uniqueness of
//! every query's target, the disambiguation knob and the vocabulary.

use std::collections::HashSet;
use std::path::Path;

use zsg_serve::dataset::{read_jsonl, Sample, SceneRecord, SAMPLES_FILE, SCENES_FILE};
use zsg_serve::synth::{expressions, generate_scene, write_dataset, SynthConfig};

fn cfg(scenes: usize, seed: u64) -> SynthConfig {
    SynthConfig { scenes, seed, width: 320, height: 240, ..SynthConfig::default() }
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for sub in ["", "rgb", "depth", "mask"] {
        let mut names: Vec<_> = std::fs::read_dir(dir.join(sub)).unwrap().map(|e| e.unwrap().path()).filter(|p| p.is_file()).collect();
        names.sort();
        out.extend(names.into_iter().map(|p| (p.strip_prefix(dir).unwrap().display().to_string(), std::fs::read(&p).unwrap())));
    }
    out
}

#[test]
fn same_seed_gives_a_byte_identical_dataset_and_other_seeds_differ() {
    let (a, b, c) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    write_dataset(&cfg(12, 5), a.path()).unwrap();
    // A different thread count must not change a byte.
    rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap().install(|| write_dataset(&cfg(12, 5), b.path()).unwrap());
    write_dataset(&cfg(12, 6), c.path()).unwrap();
    let (fa, fb, fc) = (files(a.path()), files(b.path()), files(c.path()));
    assert_eq!(fa.len(), 3 * 12 + 3);
    assert!(fa == fb, "same seed produced different files");
    let differing = fa.iter().zip(&fc).filter(|(x, y)| x.1 != y.1).count();
    assert!(differing > 30, "seeds 5 and 6 differ in only {differing} files");
}

#[test]
fn boxes_equal_mask_extents_and_centroids_back_project_within_a_centimetre() {
    let c = SynthConfig { noise: false, ..cfg(25, 11) };
    let mut checked = 0;
    for i in 0..c.scenes {
        let s = generate_scene(&c, i);
        let (w, h) = (s.record.width as usize, s.record.height as usize);
        let k = s.record.intrinsics;
        for o in s.record.objects.iter().filter(|o| o.pixels > 0) {
            let (mut x1, mut y1, mut x2, mut y2) = (usize::MAX, usize::MAX, 0, 0);
            let mut sum = [0f64; 3];
            let mut n = 0usize;
            for (i, &id) in s.mask.iter().enumerate() {
                if id != o.id {
                    continue;
                }
                let (u, v) = (i % w, i / w);
                (x1, y1, x2, y2) = (x1.min(u), y1.min(v), x2.max(u + 1), y2.max(v + 1));
                // Noise-free depth frame, millimetres, back-projected with the stored intrinsics.
                let z = s.depth[i] as f64 / 1000.0;
                if z > 0.0 {
                    sum[0] += (u as f64 - k.cx as f64) * z / k.fx as f64;
                    sum[1] += (v as f64 - k.cy as f64) * z / k.fy as f64;
                    sum[2] += z;
                    n += 1;
                }
            }
            assert_eq!(o.bbox, [x1 as f32, y1 as f32, x2 as f32, y2 as f32], "scene {i} object {}", o.id);
            assert!(n > 0 && x2 <= w && y2 <= h);
            let mean = [sum[0] / n as f64, sum[1] / n as f64, sum[2] / n as f64];
            let err = mean.iter().zip(o.centroid).map(|(a, b)| (a - b as f64).powi(2)).sum::<f64>().sqrt();
            assert!(err < 0.01, "scene {i} object {}: centroid off by {err} m", o.id);
            checked += 1;
        }
    }
    assert!(checked > 100, "only {checked} objects checked");
}

#[test]
fn every_query_resolves_to_exactly_its_target_from_the_files_on_disk() {
    let dir = tempfile::tempdir().unwrap();
    let c = SynthConfig { split: "test".into(), synonym_twins: 0.5, ..cfg(40, 3) };
    write_dataset(&c, dir.path()).unwrap();
    let scenes: Vec<SceneRecord> = read_jsonl(&dir.path().join(SCENES_FILE)).unwrap();
    let samples: Vec<Sample> = read_jsonl(&dir.path().join(SAMPLES_FILE)).unwrap();
    assert!(samples.len() >= 100);
    let mut twins = 0;
    for s in &samples {
        let scene = scenes.iter().find(|sc| Some(&sc.scene) == s.scene.as_ref()).unwrap();
        let r = s.reference.as_ref().unwrap();
        let mut got = expressions::resolve(r, &scene.objects, scene.width, scene.height).unwrap_or_else(|| panic!("{}: {:?} is ambiguous", s.id, s.query));
        got.sort();
        let mut want = s.target_ids.clone();
        want.sort();
        assert_eq!(got, want, "{}: {:?}", s.id, s.query);
        let boxes: Vec<[f32; 4]> = s.target_ids.iter().map(|t| scene.objects[*t as usize - 1].bbox).collect();
        assert_eq!(boxes, s.boxes);
        // A disambiguation label must be true of the scene: another same-category object is visible.
        let same = expressions::present(&scene.objects, scene.width, scene.height).iter().filter(|o| o.category == r.category).count();
        assert_eq!(s.disambiguation, !r.plural && same >= 2, "{}", s.id);
        if let Some(colour) = &r.colour {
            assert!(s.query.contains(colour.as_str()), "{:?} lacks {colour}", s.query);
        }
        if s.heldout_words {
            twins += 1;
            let (syn, syn_plural) = zsg_serve::synth::catalog::category(&r.category).unwrap().synonym.unwrap();
            assert!(s.twin_of.is_some() && s.query.split_whitespace().any(|w| w == syn || w == syn_plural), "{:?}", s.query);
        }
    }
    assert!(twins > 5, "only {twins} synonym twins");
}

fn share(c: &SynthConfig) -> (f32, usize) {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(c, dir.path()).unwrap();
    let samples: Vec<Sample> = read_jsonl(&dir.path().join(SAMPLES_FILE)).unwrap();
    let d = samples.iter().filter(|s| s.disambiguation).count();
    (d as f32 / samples.len() as f32, samples.len())
}

#[test]
fn disambiguation_share_is_about_a_fifth_by_default_and_follows_the_knob() {
    let (def, n) = share(&SynthConfig { width: 320, height: 240, ..cfg(334, 8) });
    assert!(n >= 1000, "{n} samples");
    assert!((0.18..=0.22).contains(&def), "default share {def}");
    let (half, _) = share(&SynthConfig { disambiguation: 0.5, ..cfg(200, 9) });
    assert!((0.45..=0.55).contains(&half), "share at 0.5: {half}");
}

#[test]
fn every_query_word_is_in_the_generator_vocabulary_and_train_never_uses_synonyms() {
    let vocab: HashSet<String> = expressions::vocabulary().into_iter().collect();
    let synonyms: HashSet<&str> = zsg_serve::synth::catalog::CATEGORIES.iter().filter_map(|c| c.synonym).flat_map(|(s, p)| [s, p]).collect();
    let c = SynthConfig { synonym_twins: 1.0, ..cfg(60, 4) };
    for i in 0..c.scenes {
        for s in generate_scene(&c, i).samples {
            for w in s.query.split_whitespace() {
                assert!(vocab.contains(w), "{w:?} of {:?} not in the vocabulary", s.query);
                assert!(!synonyms.contains(w), "train split used held-out word {w:?}");
            }
        }
    }
}

/// Median share of the frame that a query's first target box covers.
fn median_box_share(c: &SynthConfig) -> f32 {
    let mut shares: Vec<f32> = (0..c.scenes)
        .flat_map(|i| generate_scene(c, i).samples)
        .map(|s| {
            let b = s.boxes[0];
            (b[2] - b[0]) * (b[3] - b[1]) / (c.width * c.height) as f32
        })
        .collect();
    shares.sort_by(f32::total_cmp);
    shares[shares.len() / 2]
}

#[test]
fn close_ups_show_their_targets_several_times_larger() {
    let far = median_box_share(&cfg(30, 21));
    let near = median_box_share(&SynthConfig { closeups: 1.0, ..cfg(30, 21) });
    assert!(near > 3.0 * far, "close-up targets cover a median {near:.3} of the frame, default ones {far:.3}");
}

#[test]
fn absent_queries_name_a_category_no_visible_object_has_and_carry_no_box() {
    let c = SynthConfig { absent: 1.0, ..cfg(20, 23) };
    let mut absent = 0;
    for i in 0..c.scenes {
        let s = generate_scene(&c, i);
        let visible: HashSet<&str> = expressions::present(&s.record.objects, c.width, c.height).iter().map(|o| o.category.as_str()).collect();
        for q in s.samples.iter().filter(|q| q.absent) {
            absent += 1;
            let named = &q.reference.as_ref().unwrap().category;
            assert!(q.boxes.is_empty() && q.target_ids.is_empty(), "{}", q.id);
            assert!(!visible.contains(named.as_str()), "{}: {:?} names a visible {named}", q.id, q.query);
            assert!(q.query.contains(named.as_str()), "{:?} does not say {named}", q.query);
        }
        assert_eq!(s.samples.iter().filter(|q| !q.absent).count(), c.queries_per_scene);
    }
    assert_eq!(absent, c.scenes, "every scene gets one at --absent 1");
}
