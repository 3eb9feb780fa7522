//! Ray–primitive intersection. Every shape is a canonical unit shape (sphere, capped cylinder,
//! cube, open bowl) placed by an affine transform, so boxes, ellipsoids and tilted cylinders all
//! share one intersection path: transform the ray into the shape's frame, hit the unit shape.

use super::math::{Mat3, Vec3};

/// The canonical unit shapes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// Unit sphere.
    Sphere,
    /// Cylinder of radius 1 along local z, z in [-1, 1], with both caps.
    Cylinder,
    /// Cube [-1, 1]³.
    Cube,
    /// Lower half of the unit sphere, hollow and open at z = 0 (a bowl).
    Bowl,
}

/// A shape placed in the world: `world = rotation · scale · local + center`.
#[derive(Clone, Debug)]
pub struct Primitive {
    /// Which canonical shape.
    pub shape: Shape,
    /// Centre of the shape in the world.
    pub center: Vec3,
    /// World → local linear map: scale⁻¹ · rotationᵀ.
    to_local: Mat3,
    /// Local → world linear map (rotation · scale), to place the shape's own points.
    from_local: Mat3,
    /// Radius of a sphere that encloses the primitive, for cheap culling.
    pub bound_radius: f32,
}

/// Where a ray hit a primitive.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Ray parameter of the hit.
    pub t: f32,
    /// World-space unit normal, facing the ray origin.
    pub normal: Vec3,
    /// True when the ray hit the +z cap of a cylinder or the inside of a bowl: parts such as a
    /// can's lid or a mug's interior take their own material.
    pub top: bool,
}

impl Primitive {
    /// Places `shape` with half-extents `half` (metres), rotated by `rotation`, centred at `center`.
    pub fn new(shape: Shape, center: Vec3, half: Vec3, rotation: Mat3) -> Self {
        let inv_scale = Mat3::scale(Vec3::new(1.0 / half.x, 1.0 / half.y, 1.0 / half.z));
        let to_local = inv_scale.matmul(rotation.transpose());
        let from_local = rotation.matmul(Mat3::scale(half));
        let bound_radius = match shape {
            Shape::Sphere | Shape::Bowl => half.max_component(),
            Shape::Cylinder => (half.x.max(half.y).powi(2) + half.z * half.z).sqrt(),
            Shape::Cube => half.length(),
        };
        Self { shape, center, to_local, from_local, bound_radius }
    }

    /// World points on the shape's surface dense enough that their extent along any direction
    /// is the shape's within a fraction of a percent (the true size of an object, for geometry's
    /// ground truth).
    pub fn surface_points(&self) -> Vec<Vec3> {
        let local: Vec<Vec3> = match self.shape {
            Shape::Cube => (0..8).map(|k| Vec3::new(if k & 1 == 0 { -1.0 } else { 1.0 }, if k & 2 == 0 { -1.0 } else { 1.0 }, if k & 4 == 0 { -1.0 } else { 1.0 })).collect(),
            Shape::Cylinder => (0..72)
                .flat_map(|k| {
                    let a = (k as f32 * 5.0).to_radians();
                    [Vec3::new(a.cos(), a.sin(), -1.0), Vec3::new(a.cos(), a.sin(), 1.0)]
                })
                .collect(),
            Shape::Sphere | Shape::Bowl => (0..72)
                .flat_map(|k| (0..=36).map(move |j| (k, j)))
                .map(|(k, j)| {
                    let (a, b) = ((k as f32 * 5.0).to_radians(), (j as f32 * 5.0 - 90.0).to_radians());
                    Vec3::new(a.cos() * b.cos(), a.sin() * b.cos(), b.sin())
                })
                .filter(|p| self.shape == Shape::Sphere || p.z <= 0.0)
                .collect(),
        };
        local.into_iter().map(|p| self.center + self.from_local.apply(p)).collect()
    }

    /// The nearest hit with `t` in (t_min, t_max), if any. `dir` need not be unit length.
    pub fn intersect(&self, origin: Vec3, dir: Vec3, t_min: f32, t_max: f32) -> Option<Hit> {
        let o = self.to_local.apply(origin - self.center);
        let d = self.to_local.apply(dir);
        let (t, n_local, top) = match self.shape {
            Shape::Sphere => sphere_roots(o, d).and_then(|(t0, t1)| pick(t0, t1, t_min, t_max).map(|t| (t, o + d * t, false)))?,
            Shape::Bowl => {
                let (t0, t1) = sphere_roots(o, d)?;
                let below = |t: f32| (o + d * t).z <= 0.0 && t > t_min && t < t_max;
                if below(t0) {
                    (t0, o + d * t0, false)
                } else if below(t1) {
                    (t1, -(o + d * t1), true)
                } else {
                    return None;
                }
            }
            Shape::Cylinder => cylinder_hit(o, d, t_min, t_max)?,
            Shape::Cube => cube_hit(o, d, t_min, t_max)?,
        };
        // Normals transform with the inverse transpose of the local→world map, which is to_localᵀ.
        let mut normal = self.to_local.transpose().apply(n_local).normalize();
        if normal.dot(dir) > 0.0 {
            normal = -normal;
        }
        Some(Hit { t, normal, top })
    }

    /// Whether the ray might hit this primitive (bounding-sphere test), for shadow rays.
    pub fn may_hit(&self, origin: Vec3, dir_unit: Vec3, t_max: f32) -> bool {
        let oc = self.center - origin;
        let along = oc.dot(dir_unit);
        let closest2 = oc.dot(oc) - along * along;
        closest2 <= self.bound_radius * self.bound_radius && along > -self.bound_radius && along < t_max + self.bound_radius
    }
}

fn sphere_roots(o: Vec3, d: Vec3) -> Option<(f32, f32)> {
    let a = d.dot(d);
    let b = o.dot(d);
    let c = o.dot(o) - 1.0;
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    let s = disc.sqrt();
    Some(((-b - s) / a, (-b + s) / a))
}

fn pick(t0: f32, t1: f32, t_min: f32, t_max: f32) -> Option<f32> {
    [t0, t1].into_iter().find(|&t| t > t_min && t < t_max)
}

fn cylinder_hit(o: Vec3, d: Vec3, t_min: f32, t_max: f32) -> Option<(f32, Vec3, bool)> {
    let mut best: Option<(f32, Vec3, bool)> = None;
    let mut consider = |t: f32, n: Vec3, top: bool| {
        if t > t_min && t < t_max && best.is_none_or(|b| t < b.0) {
            best = Some((t, n, top));
        }
    };
    let a = d.x * d.x + d.y * d.y;
    if a > 1e-12 {
        let b = o.x * d.x + o.y * d.y;
        let c = o.x * o.x + o.y * o.y - 1.0;
        let disc = b * b - a * c;
        if disc >= 0.0 {
            let s = disc.sqrt();
            for t in [(-b - s) / a, (-b + s) / a] {
                let p = o + d * t;
                if p.z.abs() <= 1.0 {
                    consider(t, Vec3::new(p.x, p.y, 0.0), false);
                }
            }
        }
    }
    if d.z.abs() > 1e-12 {
        for cap in [-1.0f32, 1.0] {
            let t = (cap - o.z) / d.z;
            let p = o + d * t;
            if p.x * p.x + p.y * p.y <= 1.0 {
                consider(t, Vec3::new(0.0, 0.0, cap), cap > 0.0);
            }
        }
    }
    best
}

fn cube_hit(o: Vec3, d: Vec3, t_min: f32, t_max: f32) -> Option<(f32, Vec3, bool)> {
    let (mut t_near, mut t_far) = (f32::NEG_INFINITY, f32::INFINITY);
    let (mut axis_near, mut axis_far) = (0usize, 0usize);
    let oa = [o.x, o.y, o.z];
    let da = [d.x, d.y, d.z];
    for k in 0..3 {
        if da[k].abs() < 1e-12 {
            if oa[k].abs() > 1.0 {
                return None;
            }
            continue;
        }
        let (mut t0, mut t1) = ((-1.0 - oa[k]) / da[k], (1.0 - oa[k]) / da[k]);
        if t0 > t1 {
            std::mem::swap(&mut t0, &mut t1);
        }
        if t0 > t_near {
            t_near = t0;
            axis_near = k;
        }
        if t1 < t_far {
            t_far = t1;
            axis_far = k;
        }
    }
    if t_near > t_far {
        return None;
    }
    let (t, axis) = if t_near > t_min { (t_near, axis_near) } else { (t_far, axis_far) };
    if t <= t_min || t >= t_max {
        return None;
    }
    let p = o + d * t;
    let pa = [p.x, p.y, p.z];
    let mut n = [0.0f32; 3];
    n[axis] = pa[axis].signum();
    Some((t, Vec3::new(n[0], n[1], n[2]), axis == 2 && pa[2] > 0.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaled_sphere_is_hit_at_its_surface() {
        let p = Primitive::new(Shape::Sphere, Vec3::new(0.0, 0.0, 2.0), Vec3::new(0.5, 0.5, 0.5), Mat3::IDENTITY);
        let h = p.intersect(Vec3::default(), Vec3::new(0.0, 0.0, 1.0), 0.0, 10.0).unwrap();
        assert!((h.t - 1.5).abs() < 1e-5);
        assert!((h.normal - Vec3::new(0.0, 0.0, -1.0)).length() < 1e-5);
    }

    #[test]
    fn rotated_cube_and_cylinder_caps() {
        let cube = Primitive::new(Shape::Cube, Vec3::new(0.0, 0.0, 5.0), Vec3::new(1.0, 1.0, 1.0), Mat3::rot_z(0.4));
        let h = cube.intersect(Vec3::default(), Vec3::new(0.0, 0.0, 1.0), 0.0, 100.0).unwrap();
        assert!((h.t - 4.0).abs() < 1e-5);
        let cyl = Primitive::new(Shape::Cylinder, Vec3::new(0.0, 0.0, 0.0), Vec3::new(0.1, 0.1, 0.2), Mat3::IDENTITY);
        let top = cyl.intersect(Vec3::new(0.0, 0.0, 1.0), Vec3::new(0.0, 0.0, -1.0), 0.0, 10.0).unwrap();
        assert!(top.top && (top.t - 0.8).abs() < 1e-5);
        let side = cyl.intersect(Vec3::new(1.0, 0.0, 0.0), Vec3::new(-1.0, 0.0, 0.0), 0.0, 10.0).unwrap();
        assert!(!side.top && (side.t - 0.9).abs() < 1e-5);
    }

    #[test]
    fn bowl_is_open_at_the_top() {
        let bowl = Primitive::new(Shape::Bowl, Vec3::default(), Vec3::new(1.0, 1.0, 1.0), Mat3::IDENTITY);
        // From above, the ray passes the open rim and hits the inside bottom.
        let h = bowl.intersect(Vec3::new(0.0, 0.0, 3.0), Vec3::new(0.0, 0.0, -1.0), 0.0, 10.0).unwrap();
        assert!(h.top && (h.t - 4.0).abs() < 1e-5);
        // From below it hits the outside.
        let h = bowl.intersect(Vec3::new(0.0, 0.0, -3.0), Vec3::new(0.0, 0.0, 1.0), 0.0, 10.0).unwrap();
        assert!(!h.top && (h.t - 2.0).abs() < 1e-5);
    }
}
