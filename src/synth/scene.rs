//! Scene layout: a scene style picks the supporting surface, its materials, lighting, camera
//! pose range and object mix; objects are placed on the surface without overlapping and inside
//! the camera's view.

use rand::seq::SliceRandom;
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::catalog::{self, Category, Colour, Object, CATEGORIES};
use super::math::{Mat3, Vec3};
use super::primitives::{Primitive, Shape};
use crate::camera::Intrinsics;

/// A scene style, like the scene types of RGB-D Scenes and OCID.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Style {
    /// A wooden office desk seen front-oblique.
    Desk,
    /// A speckled kitchen counter with food and dishes.
    Kitchen,
    /// A large laminate meeting-room table under bright, even light.
    #[value(alias = "meeting_room")] // as the dataset records spell it
    MeetingRoom,
    /// A small light-wood side table seen more from above.
    #[value(alias = "small_table")]
    SmallTable,
    /// Objects on a tiled or carpeted floor seen nearly top-down, like OCID.
    Floor,
}

impl Style {
    /// Every style, in a fixed order.
    pub const ALL: [Style; 5] = [Style::Desk, Style::Kitchen, Style::MeetingRoom, Style::SmallTable, Style::Floor];

    /// The snake_case name used in files.
    pub fn name(self) -> &'static str {
        match self {
            Style::Desk => "desk",
            Style::Kitchen => "kitchen",
            Style::MeetingRoom => "meeting_room",
            Style::SmallTable => "small_table",
            Style::Floor => "floor",
        }
    }

    /// Categories this style favours (placed four times as often).
    fn favoured(self) -> &'static [&'static str] {
        match self {
            Style::Desk => &["coffee mug", "marker", "book", "flashlight", "cap", "soda can", "bottle"],
            Style::Kitchen => &["bowl", "plate", "cereal box", "coffee mug", "apple", "banana", "can", "sponge", "lemon", "glass"],
            Style::MeetingRoom => &["coffee mug", "bottle", "soda can", "glass", "book", "marker"],
            Style::SmallTable => &["bowl", "apple", "cap", "ball", "soda can", "glass", "lemon"],
            Style::Floor => &["box", "ball", "cereal box", "bowl", "can", "bottle", "cap", "book"],
        }
    }
}

/// How the supporting surface is textured.
#[derive(Clone, Copy, Debug)]
pub enum Surface {
    /// Wood grain with the given base colour.
    Wood(Vec3),
    /// Speckled stone.
    Granite(Vec3),
    /// Nearly uniform laminate.
    Laminate(Vec3),
    /// Square tiles with grout lines, tile size in metres.
    Tiles(Vec3, f32),
    /// Fine noisy carpet.
    Carpet(Vec3),
}

/// A pinhole camera in the world.
#[derive(Clone, Debug)]
pub struct Camera {
    /// Optical centre in the world.
    pub position: Vec3,
    /// Camera → world rotation; columns are the optical frame's x (right), y (down), z (forward).
    pub to_world: Mat3,
    /// Pinhole intrinsics in pixels.
    pub intrinsics: Intrinsics,
}

impl Camera {
    /// World point → camera optical frame.
    pub fn to_camera(&self, p: Vec3) -> Vec3 {
        self.to_world.transpose().apply(p - self.position)
    }
    /// Projects a world point to pixel coordinates, if in front of the camera.
    pub fn project(&self, p: Vec3) -> Option<(f32, f32)> {
        let c = self.to_camera(p);
        (c.z > 0.05).then(|| (self.intrinsics.fx * c.x / c.z + self.intrinsics.cx, self.intrinsics.fy * c.y / c.z + self.intrinsics.cy))
    }
}

/// The one point light, plus ambient.
#[derive(Clone, Debug)]
pub struct Light {
    /// Position in the world.
    pub position: Vec3,
    /// Diffuse intensity.
    pub intensity: f32,
    /// Ambient term.
    pub ambient: f32,
    /// Colour tint (white balance).
    pub tint: Vec3,
}

/// Everything the renderer needs to draw one frame.
#[derive(Clone, Debug)]
pub struct Scene {
    /// Style it was drawn from.
    pub style: Style,
    /// The camera.
    pub camera: Camera,
    /// The light.
    pub light: Light,
    /// Table slab (top face at z = 0); none when objects stand on the floor.
    pub table: Option<Primitive>,
    /// Texture of the supporting surface.
    pub surface: Surface,
    /// Height of the floor (z = 0 for the floor style).
    pub floor_z: f32,
    /// Floor texture when a table stands on it.
    pub floor: Surface,
    /// Colour of the walls around.
    pub wall: Vec3,
    /// Distance of the back wall along +y and the side walls along ±x.
    pub walls: (f32, f32),
    /// Seed for procedural textures.
    pub texture_seed: u32,
    /// The objects.
    pub objects: Vec<Object>,
}

/// What a scene must contain so that the expression generator can ask what it was told to.
#[derive(Clone, Debug, Default)]
pub struct Plan {
    /// Number of objects (2–10).
    pub count: usize,
    /// A category to place 2–3 times in different colours, when disambiguation queries are wanted.
    pub repeated: Option<(&'static Category, usize)>,
    /// A close-up: the camera 0.2–0.6 m from the objects, which fill much of the frame (real
    /// photographs are often taken so; the default views never show an object that large).
    pub closeup: bool,
}

fn jitter(rng: &mut impl Rng, base: Vec3, amount: f32) -> Vec3 {
    Vec3::new((base.x + rng.gen_range(-amount..amount)).clamp(0.0, 1.0), (base.y + rng.gen_range(-amount..amount)).clamp(0.0, 1.0), (base.z + rng.gen_range(-amount..amount)).clamp(0.0, 1.0))
}

/// Chooses a category for `style`, favoured ones four times as likely.
pub fn pick_category(style: Style, rng: &mut impl Rng) -> &'static Category {
    let fav = style.favoured();
    let weights: Vec<u32> = CATEGORIES.iter().map(|c| if fav.contains(&c.name) { 4 } else { 1 }).collect();
    let total: u32 = weights.iter().sum();
    let mut k = rng.gen_range(0..total);
    for (c, w) in CATEGORIES.iter().zip(weights) {
        if k < w {
            return c;
        }
        k -= w;
    }
    &CATEGORIES[0]
}

/// Lays out a scene of `style` following `plan`, for an image of `width`×`height`.
pub fn layout(style: Style, plan: &Plan, width: u32, height: u32, rng: &mut impl Rng) -> Scene {
    let intrinsics = Intrinsics::default_for(width, height);
    let (table_w, table_d, elev, dist, surface): (f32, f32, (f32, f32), (f32, f32), Surface) = match style {
        Style::Desk => (1.4, 0.8, (28.0, 55.0), (0.8, 1.3), Surface::Wood(jitter(rng, Vec3::new(0.55, 0.36, 0.2), 0.12))),
        Style::Kitchen => (1.8, 0.65, (30.0, 60.0), (0.8, 1.3), Surface::Granite(jitter(rng, Vec3::new(0.62, 0.6, 0.56), 0.2))),
        Style::MeetingRoom => (2.2, 1.1, (25.0, 50.0), (0.9, 1.5), Surface::Laminate(jitter(rng, Vec3::new(0.78, 0.78, 0.76), 0.15))),
        Style::SmallTable => (0.8, 0.7, (40.0, 68.0), (0.7, 1.1), Surface::Wood(jitter(rng, Vec3::new(0.8, 0.66, 0.48), 0.1))),
        Style::Floor => {
            let surface =
                if rng.gen_bool(0.5) { Surface::Tiles(jitter(rng, Vec3::new(0.7, 0.68, 0.62), 0.2), rng.gen_range(0.2..0.45)) } else { Surface::Carpet(jitter(rng, Vec3::new(0.4, 0.4, 0.45), 0.2)) };
            (4.0, 4.0, (62.0, 82.0), (0.9, 1.5), surface)
        }
    };
    let on_floor = style == Style::Floor;
    let elevation = rng.gen_range(elev.0..elev.1).to_radians();
    let azimuth = rng.gen_range(-35.0..35.0f32).to_radians();
    let distance = if plan.closeup { rng.gen_range(0.2..0.6) } else { rng.gen_range(dist.0..dist.1) };
    let target = Vec3::new(rng.gen_range(-0.1..0.1), rng.gen_range(-0.08..0.08), 0.0);
    // The camera sits in front of the table (−y) looking at the target.
    let back = Vec3::new(azimuth.sin() * elevation.cos(), -azimuth.cos() * elevation.cos(), elevation.sin());
    let position = target + back * distance;
    let forward = (target - position).normalize();
    let right = forward.cross(Vec3::new(0.0, 0.0, 1.0)).normalize();
    let down = forward.cross(right);
    let camera = Camera { position, to_world: Mat3::from_cols(right, down, forward), intrinsics };

    let light = Light {
        position: Vec3::new(rng.gen_range(-1.2..1.2), rng.gen_range(-1.0..1.2), rng.gen_range(1.2..2.4)),
        intensity: rng.gen_range(0.65..1.0),
        ambient: rng.gen_range(0.22..0.45),
        tint: Vec3::new(1.0, rng.gen_range(0.93..1.03), rng.gen_range(0.82..1.06)),
    };
    let table = (!on_floor).then(|| Primitive::new(Shape::Cube, Vec3::new(0.0, 0.0, -0.02), Vec3::new(table_w / 2.0, table_d / 2.0, 0.02), Mat3::IDENTITY));
    let floor = if rng.gen_bool(0.5) { Surface::Tiles(jitter(rng, Vec3::new(0.6, 0.6, 0.58), 0.2), 0.4) } else { Surface::Carpet(jitter(rng, Vec3::new(0.35, 0.33, 0.3), 0.15)) };
    let mut scene = Scene {
        style,
        camera,
        light,
        table,
        surface,
        floor_z: if on_floor { 0.0 } else { -0.75 },
        floor,
        wall: jitter(rng, Vec3::new(0.8, 0.78, 0.72), 0.15),
        walls: (rng.gen_range(1.2..2.5), rng.gen_range(1.8..3.0)),
        texture_seed: rng.gen(),
        objects: Vec::new(),
    };
    // A close-up places its objects within the small patch of table the camera sees.
    let (area, origin) = if plan.closeup { ((distance * 0.9, distance * 0.7), (target.x, target.y)) } else { ((table_w.min(3.0), table_d.min(3.0)), (0.0, 0.0)) };
    place_objects(&mut scene, plan, area, origin, width, height, rng);
    scene
}

fn place_objects(scene: &mut Scene, plan: &Plan, (w, d): (f32, f32), (ox, oy): (f32, f32), width: u32, height: u32, rng: &mut impl Rng) {
    let mut wanted: Vec<(&'static Category, Option<Colour>)> = Vec::new();
    if let Some((cat, n)) = plan.repeated {
        let mut colours: Vec<&str> = cat.colours.to_vec();
        colours.shuffle(rng);
        for name in colours.iter().take(n) {
            wanted.push((cat, Some(catalog::colour(name))));
        }
    }
    while wanted.len() < plan.count {
        wanted.push((pick_category(scene.style, rng), None));
    }
    let (mu, mv) = (width as f32 * 0.07, height as f32 * 0.07);
    let mut placed: Vec<(f32, f32, f32)> = Vec::new();
    for (cat, colour) in wanted {
        let colour = colour.unwrap_or_else(|| catalog::colour(cat.colours[rng.gen_range(0..cat.colours.len())]));
        for _attempt in 0..300 {
            // The patch may be narrower than a large object's footprint: then it sits at the centre.
            let (hw, hd) = ((w / 2.0 - cat.footprint).max(0.0), (d / 2.0 - cat.footprint).max(0.0));
            let x = ox + if hw > 0.0 { rng.gen_range(-hw..hw) } else { 0.0 };
            let y = oy + if hd > 0.0 { rng.gen_range(-hd..hd) } else { 0.0 };
            if placed.iter().any(|&(px, py, pr)| ((px - x).powi(2) + (py - y).powi(2)).sqrt() < pr + cat.footprint + 0.015) {
                continue;
            }
            let obj = catalog::build(cat, colour, x, y, rng.gen_range(0.0..std::f32::consts::TAU), rng);
            let inside = |p: Vec3| scene.camera.project(p).is_some_and(|(u, v)| u > mu && u < width as f32 - mu && v > mv && v < height as f32 - mv);
            let top = obj.bound_center + Vec3::new(0.0, 0.0, obj.bound_radius * 0.5);
            if !inside(Vec3::new(x, y, 0.0)) || !inside(top) {
                continue;
            }
            placed.push((x, y, cat.footprint));
            scene.objects.push(obj);
            break;
        }
    }
}
