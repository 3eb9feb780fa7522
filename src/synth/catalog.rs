//! The object catalogue: categories built from primitives at plausible metric sizes, the named
//! colour palette, and the words (names, plurals, held-out synonyms) that queries may use.

use rand::Rng;

use super::math::{Mat3, Vec3};
use super::primitives::{Primitive, Shape};

/// A named colour: the word a query uses and the albedo the renderer paints.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Colour {
    /// The colour word ("red").
    pub name: &'static str,
    /// Linear-ish albedo in [0, 1].
    pub rgb: Vec3,
}

const fn c(name: &'static str, r: f32, g: f32, b: f32) -> Colour {
    Colour { name, rgb: Vec3::new(r, g, b) }
}

/// The palette: every colour word the generator can say.
pub const PALETTE: [Colour; 11] = [
    c("red", 0.80, 0.08, 0.07),
    c("green", 0.10, 0.60, 0.15),
    c("blue", 0.08, 0.22, 0.85),
    c("yellow", 0.95, 0.85, 0.10),
    c("orange", 0.98, 0.48, 0.05),
    c("purple", 0.45, 0.12, 0.65),
    c("pink", 0.98, 0.50, 0.70),
    c("white", 0.92, 0.92, 0.90),
    c("black", 0.06, 0.06, 0.07),
    c("brown", 0.45, 0.26, 0.10),
    c("gray", 0.50, 0.50, 0.52),
];

/// Looks a colour up by its word.
pub fn colour(name: &str) -> Colour {
    *PALETTE.iter().find(|c| c.name == name).unwrap_or(&PALETTE[10])
}

/// A category of object the generator can place.
#[derive(Clone, Copy, Debug)]
pub struct Category {
    /// Stable identifier and the singular noun phrase queries use ("soda can").
    pub name: &'static str,
    /// Plural noun phrase ("soda cans").
    pub plural: &'static str,
    /// A synonym held out of training queries ("tin" for can), if any, with its plural.
    pub synonym: Option<(&'static str, &'static str)>,
    /// Colour words this category comes in.
    pub colours: &'static [&'static str],
    /// Radius of the footprint on the table, for non-overlapping placement (metres).
    pub footprint: f32,
}

const ALL: &[&str] = &["red", "green", "blue", "yellow", "orange", "purple", "pink", "white", "black", "gray"];

/// Every category, the six of RGB-D Scenes first.
pub const CATEGORIES: [Category; 18] = [
    Category { name: "bowl", plural: "bowls", synonym: None, colours: &["red", "green", "blue", "yellow", "orange", "white", "pink", "black"], footprint: 0.09 },
    Category { name: "cap", plural: "caps", synonym: Some(("hat", "hats")), colours: &["red", "green", "blue", "black", "white", "gray", "yellow", "orange"], footprint: 0.11 },
    Category { name: "cereal box", plural: "cereal boxes", synonym: None, colours: &["red", "green", "blue", "yellow", "orange", "purple", "white"], footprint: 0.11 },
    Category { name: "coffee mug", plural: "coffee mugs", synonym: Some(("cup", "cups")), colours: ALL, footprint: 0.06 },
    Category { name: "flashlight", plural: "flashlights", synonym: Some(("torch", "torches")), colours: &["red", "blue", "black", "yellow", "gray", "green"], footprint: 0.10 },
    Category { name: "soda can", plural: "soda cans", synonym: None, colours: &["red", "green", "blue", "yellow", "orange", "purple", "white", "black", "gray"], footprint: 0.04 },
    Category { name: "bottle", plural: "bottles", synonym: Some(("flask", "flasks")), colours: &["red", "green", "blue", "yellow", "orange", "white", "purple", "brown"], footprint: 0.045 },
    Category { name: "box", plural: "boxes", synonym: Some(("carton", "cartons")), colours: &["brown", "white", "red", "blue", "green", "yellow", "black"], footprint: 0.12 },
    Category { name: "ball", plural: "balls", synonym: None, colours: ALL, footprint: 0.06 },
    Category { name: "glass", plural: "glasses", synonym: None, colours: &["red", "green", "blue", "yellow", "orange", "purple", "pink", "white", "gray"], footprint: 0.045 },
    Category { name: "plate", plural: "plates", synonym: Some(("dish", "dishes")), colours: &["white", "blue", "green", "red", "yellow", "black", "orange"], footprint: 0.13 },
    Category { name: "book", plural: "books", synonym: None, colours: &["red", "green", "blue", "yellow", "orange", "purple", "black", "white", "brown"], footprint: 0.13 },
    Category { name: "apple", plural: "apples", synonym: None, colours: &["red", "green", "yellow"], footprint: 0.045 },
    Category { name: "banana", plural: "bananas", synonym: None, colours: &["yellow", "green"], footprint: 0.10 },
    Category { name: "marker", plural: "markers", synonym: Some(("pen", "pens")), colours: &["red", "green", "blue", "black", "orange", "purple", "yellow"], footprint: 0.07 },
    Category { name: "can", plural: "cans", synonym: Some(("tin", "tins")), colours: &["red", "green", "blue", "yellow", "orange", "white", "gray"], footprint: 0.05 },
    Category { name: "sponge", plural: "sponges", synonym: None, colours: &["yellow", "green", "blue", "pink", "orange", "purple"], footprint: 0.06 },
    Category { name: "lemon", plural: "lemons", synonym: None, colours: &["yellow", "green"], footprint: 0.04 },
];

/// Looks a category up by name.
pub fn category(name: &str) -> Option<&'static Category> {
    CATEGORIES.iter().find(|c| c.name == name)
}

/// The surface finish of one part of an object.
#[derive(Clone, Copy, Debug)]
pub struct Material {
    /// Albedo.
    pub rgb: Vec3,
    /// Strength of the specular highlight (0 = matte).
    pub specular: f32,
}

/// One primitive of an object with the materials of its faces.
#[derive(Clone, Debug)]
pub struct Part {
    /// Geometry.
    pub prim: Primitive,
    /// Material of the sides / outside.
    pub body: Material,
    /// Material of the top cap / inside (a can's lid, a mug's interior).
    pub top: Material,
}

/// A concrete object placed in a scene.
#[derive(Clone, Debug)]
pub struct Object {
    /// Its category.
    pub category: &'static Category,
    /// Its named colour.
    pub colour: Colour,
    /// Its primitives.
    pub parts: Vec<Part>,
    /// Centre of a sphere enclosing all parts (culling).
    pub bound_center: Vec3,
    /// Radius of that sphere.
    pub bound_radius: f32,
    /// Its true pose and size, the ground truth of grasp geometry.
    pub pose: TruePose,
}

/// Where an object stands and how big it is: the smallest box around its parts above the table,
/// in the object's own frame (z up, yawed about the table's normal; x is the length the
/// catalogue builds it along).
#[derive(Clone, Copy, Debug)]
pub struct TruePose {
    /// Centre of the box in the world.
    pub centre: Vec3,
    /// Full lengths along the object's own x, y and z.
    pub extents: Vec3,
    /// Rotation about the world's z (the table's normal), radians.
    pub yaw: f32,
}

fn mat(rgb: Vec3, specular: f32) -> Material {
    Material { rgb, specular }
}

/// Builds an object of `cat` in `colour`, resting on the plane z = 0 at (x, y) with yaw `yaw`.
pub fn build(cat: &'static Category, colour: Colour, x: f32, y: f32, yaw: f32, rng: &mut impl Rng) -> Object {
    let base = Vec3::new(x, y, 0.0);
    let rot = Mat3::rot_z(yaw);
    let at = |dx: f32, dy: f32, z: f32| base + rot.apply(Vec3::new(dx, dy, z));
    let body = mat(colour.rgb, 0.15);
    let glossy = mat(colour.rgb, 0.5);
    let white = mat(Vec3::new(0.9, 0.9, 0.88), 0.1);
    let metal = mat(Vec3::new(0.72, 0.72, 0.75), 0.8);
    let dark = mat(colour.rgb * 0.35, 0.05);
    let j = |rng: &mut dyn rand::RngCore, lo: f32, hi: f32| rng.gen_range(lo..hi);
    let mut parts = Vec::new();
    let mut part = |shape, center, half, r: Mat3, b: Material, t: Material| {
        parts.push(Part { prim: Primitive::new(shape, center, half, r), body: b, top: t });
    };
    // Lying objects point along local x; rot_y(π/2) turns a z-axis cylinder onto x.
    let lying = rot.matmul(Mat3::rot_y(std::f32::consts::FRAC_PI_2));
    match cat.name {
        "bowl" => {
            let r = j(rng, 0.065, 0.09);
            let h = r * j(rng, 0.55, 0.7);
            // A foot ring lifts the shell: a real bowl's inside bottom sits above the table.
            let foot = 0.012;
            part(Shape::Bowl, at(0.0, 0.0, h + foot), Vec3::new(r, r, h), rot, glossy, mat(colour.rgb * 0.8, 0.3));
            part(Shape::Cylinder, at(0.0, 0.0, foot / 2.0), Vec3::new(r * 0.45, r * 0.45, foot / 2.0), rot, glossy, glossy);
        }
        "cap" => {
            let r = j(rng, 0.08, 0.095);
            part(Shape::Sphere, at(0.0, 0.0, 0.0), Vec3::new(r, r, r * 0.8), rot, body, body);
            part(Shape::Cylinder, at(r * 1.1, 0.0, 0.006), Vec3::new(r * 0.75, r * 0.65, 0.004), rot, body, body);
        }
        "cereal box" => {
            let (w, d, h) = (j(rng, 0.17, 0.21), j(rng, 0.06, 0.08), j(rng, 0.24, 0.30));
            part(Shape::Cube, at(0.0, 0.0, h / 2.0), Vec3::new(w / 2.0, d / 2.0, h / 2.0), rot, body, white);
        }
        "coffee mug" => {
            let (r, h) = (j(rng, 0.037, 0.045), j(rng, 0.085, 0.105));
            part(Shape::Cylinder, at(0.0, 0.0, h / 2.0), Vec3::new(r, r, h / 2.0), rot, glossy, dark);
            part(Shape::Cube, at(r + 0.012, 0.0, h / 2.0), Vec3::new(0.012, 0.006, h * 0.32), rot, glossy, glossy);
        }
        "flashlight" => {
            let (r, l) = (j(rng, 0.015, 0.02), j(rng, 0.15, 0.2));
            part(Shape::Cylinder, at(0.0, 0.0, r * 1.35), Vec3::new(r, r, l / 2.0), lying, glossy, glossy);
            part(Shape::Cylinder, at(l / 2.0 + 0.02, 0.0, r * 1.35), Vec3::new(r * 1.35, r * 1.35, 0.02), lying, metal, metal);
        }
        "soda can" => {
            let h = j(rng, 0.115, 0.125);
            part(Shape::Cylinder, at(0.0, 0.0, h / 2.0), Vec3::new(0.033, 0.033, h / 2.0), rot, glossy, metal);
        }
        "bottle" => {
            let (r, h) = (j(rng, 0.03, 0.04), j(rng, 0.16, 0.22));
            part(Shape::Cylinder, at(0.0, 0.0, h / 2.0), Vec3::new(r, r, h / 2.0), rot, glossy, glossy);
            part(Shape::Cylinder, at(0.0, 0.0, h + 0.03), Vec3::new(0.013, 0.013, 0.03), rot, glossy, glossy);
            part(Shape::Cylinder, at(0.0, 0.0, h + 0.067), Vec3::new(0.015, 0.015, 0.008), rot, white, white);
        }
        "box" => {
            let (w, d, h) = (j(rng, 0.14, 0.24), j(rng, 0.1, 0.18), j(rng, 0.07, 0.14));
            part(Shape::Cube, at(0.0, 0.0, h / 2.0), Vec3::new(w / 2.0, d / 2.0, h / 2.0), rot, body, mat(colour.rgb * 0.85, 0.1));
        }
        "ball" => {
            let r = j(rng, 0.035, 0.06);
            part(Shape::Sphere, at(0.0, 0.0, r), Vec3::new(r, r, r), rot, glossy, glossy);
        }
        "glass" => {
            let (r, h) = (j(rng, 0.03, 0.036), j(rng, 0.1, 0.13));
            part(Shape::Cylinder, at(0.0, 0.0, h / 2.0), Vec3::new(r, r, h / 2.0), rot, mat(colour.rgb, 0.7), dark);
        }
        "plate" => {
            let r = j(rng, 0.1, 0.13);
            part(Shape::Cylinder, at(0.0, 0.0, 0.009), Vec3::new(r, r, 0.009), rot, glossy, glossy);
        }
        "book" => {
            let (w, d, h) = (j(rng, 0.14, 0.17), j(rng, 0.2, 0.24), j(rng, 0.02, 0.04));
            part(Shape::Cube, at(0.0, 0.0, h / 2.0), Vec3::new(w / 2.0, d / 2.0, h / 2.0), rot, white, body);
        }
        "apple" => {
            let r = j(rng, 0.036, 0.045);
            part(Shape::Sphere, at(0.0, 0.0, r * 0.9), Vec3::new(r, r, r * 0.9), rot, glossy, glossy);
            part(Shape::Cylinder, at(0.0, 0.0, r * 1.85), Vec3::new(0.003, 0.003, 0.01), rot, mat(Vec3::new(0.3, 0.18, 0.06), 0.0), mat(Vec3::new(0.3, 0.18, 0.06), 0.0));
        }
        "banana" => {
            // Four ellipsoid segments along an arc.
            for k in 0..4 {
                let a = -0.6 + 0.4 * k as f32;
                let (dx, dy) = (0.07 * a.sin(), 0.07 * (1.0 - a.cos()) - 0.02);
                let seg_rot = rot.matmul(Mat3::rot_z(a));
                part(Shape::Sphere, at(dx, dy, 0.018), Vec3::new(0.028, 0.017, 0.017), seg_rot, body, body);
            }
        }
        "marker" => {
            let l = j(rng, 0.11, 0.14);
            part(Shape::Cylinder, at(0.0, 0.0, 0.009), Vec3::new(0.009, 0.009, l / 2.0), lying, white, white);
            part(Shape::Cylinder, at(l / 2.0, 0.0, 0.009), Vec3::new(0.0105, 0.0105, 0.025), lying, glossy, glossy);
        }
        "can" => {
            let (r, h) = (j(rng, 0.04, 0.045), j(rng, 0.1, 0.12));
            part(Shape::Cylinder, at(0.0, 0.0, h / 2.0), Vec3::new(r, r, h / 2.0), rot, body, metal);
        }
        "sponge" => {
            let (w, d, h) = (j(rng, 0.09, 0.11), j(rng, 0.06, 0.075), j(rng, 0.025, 0.04));
            part(Shape::Cube, at(0.0, 0.0, h / 2.0), Vec3::new(w / 2.0, d / 2.0, h / 2.0), rot, mat(colour.rgb, 0.0), mat(colour.rgb, 0.0));
        }
        _ /* lemon */ => {
            part(Shape::Sphere, at(0.0, 0.0, 0.026), Vec3::new(0.037, 0.027, 0.026), rot, glossy, glossy);
        }
    }
    let lo_hi = parts.iter().fold((Vec3::new(f32::MAX, f32::MAX, f32::MAX), Vec3::new(f32::MIN, f32::MIN, f32::MIN)), |(lo, hi), p| {
        let r = p.prim.bound_radius;
        let c = p.prim.center;
        (Vec3::new(lo.x.min(c.x - r), lo.y.min(c.y - r), lo.z.min(c.z - r)), Vec3::new(hi.x.max(c.x + r), hi.y.max(c.y + r), hi.z.max(c.z + r)))
    });
    let bound_center = (lo_hi.0 + lo_hi.1) * 0.5;
    let bound_radius = parts.iter().map(|p| (p.prim.center - bound_center).length() + p.prim.bound_radius).fold(0.0, f32::max);
    let pose = true_pose(&parts, base, yaw);
    Object { category: cat, colour, parts, bound_center, bound_radius, pose }
}

/// The box around `parts` above the table (z ≥ 0) in the frame of an object at `base` with `yaw`.
fn true_pose(parts: &[Part], base: Vec3, yaw: f32) -> TruePose {
    let rot = Mat3::rot_z(yaw);
    let (mut lo, mut hi) = (Vec3::new(f32::MAX, f32::MAX, f32::MAX), Vec3::new(f32::MIN, f32::MIN, f32::MIN));
    for p in parts.iter().flat_map(|p| p.prim.surface_points()) {
        let l = rot.transpose().apply(p - base);
        let l = Vec3::new(l.x, l.y, l.z.max(0.0));
        lo = Vec3::new(lo.x.min(l.x), lo.y.min(l.y), lo.z.min(l.z));
        hi = Vec3::new(hi.x.max(l.x), hi.y.max(l.y), hi.z.max(l.z));
    }
    TruePose { centre: base + rot.apply((lo + hi) * 0.5), extents: hi - lo, yaw }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn every_category_builds_with_a_bound_that_encloses_its_parts() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for cat in &CATEGORIES {
            for name in cat.colours {
                assert!(PALETTE.iter().any(|c| c.name == *name), "{} has unknown colour {name}", cat.name);
            }
            let o = build(cat, colour(cat.colours[0]), 0.1, -0.2, 0.5, &mut rng);
            assert!(!o.parts.is_empty());
            for p in &o.parts {
                assert!((p.prim.center - o.bound_center).length() + p.prim.bound_radius <= o.bound_radius + 1e-5);
                // Resting on the table: nothing far below z = 0.
                assert!(p.prim.center.z > -0.01, "{} part below the table", cat.name);
            }
            assert!(o.bound_radius < 0.35, "{} implausibly large", cat.name);
        }
    }

    #[test]
    fn a_true_pose_is_the_box_the_catalogue_built() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let cat = CATEGORIES.iter().find(|c| c.name == "cereal box").unwrap();
        let o = build(cat, colour(cat.colours[0]), 0.1, -0.2, 0.5, &mut rng);
        let e = o.pose.extents;
        // A cereal box is one cube: (0.17-0.21) × (0.06-0.08) × (0.24-0.30), standing at (0.1, -0.2).
        assert!((0.17..0.21).contains(&e.x) && (0.06..0.08).contains(&e.y) && (0.24..0.30).contains(&e.z), "{e:?}");
        assert!((o.pose.centre.x - 0.1).abs() < 1e-5 && (o.pose.centre.y + 0.2).abs() < 1e-5 && (o.pose.centre.z - e.z / 2.0).abs() < 1e-5);
        let ball = CATEGORIES.iter().find(|c| c.name == "ball").unwrap();
        let b = build(ball, colour(ball.colours[0]), 0.0, 0.0, 1.0, &mut rng);
        assert!((b.pose.extents.x - b.pose.extents.z).abs() < 1e-3 && (b.pose.extents.x - b.pose.extents.y).abs() < 1e-3, "a sphere is as wide as high: {:?}", b.pose.extents);
    }
}
