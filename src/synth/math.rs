//! Small 3-vector and 3×3-matrix types for the ray caster: just what scene building and
//! intersection need, kept here so the renderer has no linear-algebra dependency.

use std::ops::{Add, Mul, Neg, Sub};

pub(crate) use crate::hash::hash32;

/// A point or direction in metres.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Vec3 {
    /// First coordinate.
    pub x: f32,
    /// Second coordinate.
    pub y: f32,
    /// Third coordinate.
    pub z: f32,
}

impl Vec3 {
    /// Builds a vector from its coordinates.
    pub const fn new(x: f32, y: f32, z: f32) -> Self {
        Self { x, y, z }
    }
    /// Dot product.
    pub fn dot(self, o: Self) -> f32 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    /// Cross product.
    pub fn cross(self, o: Self) -> Self {
        Self::new(self.y * o.z - self.z * o.y, self.z * o.x - self.x * o.z, self.x * o.y - self.y * o.x)
    }
    /// Euclidean length.
    pub fn length(self) -> f32 {
        self.dot(self).sqrt()
    }
    /// The unit vector in the same direction (zero stays zero).
    pub fn normalize(self) -> Self {
        let l = self.length();
        if l > 0.0 {
            self * (1.0 / l)
        } else {
            self
        }
    }
    /// Component-wise product (colours).
    pub fn hadamard(self, o: Self) -> Self {
        Self::new(self.x * o.x, self.y * o.y, self.z * o.z)
    }
    /// Largest component.
    pub fn max_component(self) -> f32 {
        self.x.max(self.y).max(self.z)
    }
}

impl Add for Vec3 {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}
impl Sub for Vec3 {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        Self::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}
impl Mul<f32> for Vec3 {
    type Output = Self;
    fn mul(self, s: f32) -> Self {
        Self::new(self.x * s, self.y * s, self.z * s)
    }
}
impl Neg for Vec3 {
    type Output = Self;
    fn neg(self) -> Self {
        Self::new(-self.x, -self.y, -self.z)
    }
}

/// A row-major 3×3 matrix.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mat3 {
    /// The three rows.
    pub rows: [Vec3; 3],
}

impl Mat3 {
    /// Matrix from rows.
    pub const fn from_rows(a: Vec3, b: Vec3, c: Vec3) -> Self {
        Self { rows: [a, b, c] }
    }
    /// Matrix whose columns are the given vectors.
    pub fn from_cols(a: Vec3, b: Vec3, c: Vec3) -> Self {
        Self::from_rows(a, b, c).transpose()
    }
    /// The identity.
    pub const IDENTITY: Mat3 = Mat3::from_rows(Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0), Vec3::new(0.0, 0.0, 1.0));
    /// Transpose.
    pub fn transpose(self) -> Self {
        let [a, b, c] = self.rows;
        Self::from_rows(Vec3::new(a.x, b.x, c.x), Vec3::new(a.y, b.y, c.y), Vec3::new(a.z, b.z, c.z))
    }
    /// Matrix × vector.
    pub fn apply(self, v: Vec3) -> Vec3 {
        Vec3::new(self.rows[0].dot(v), self.rows[1].dot(v), self.rows[2].dot(v))
    }
    /// Matrix × matrix.
    pub fn matmul(self, o: Mat3) -> Mat3 {
        let t = o.transpose();
        let r = |row: Vec3| Vec3::new(row.dot(t.rows[0]), row.dot(t.rows[1]), row.dot(t.rows[2]));
        Mat3::from_rows(r(self.rows[0]), r(self.rows[1]), r(self.rows[2]))
    }
    /// Rotation about the world z axis (yaw), radians.
    pub fn rot_z(a: f32) -> Mat3 {
        let (s, c) = a.sin_cos();
        Mat3::from_rows(Vec3::new(c, -s, 0.0), Vec3::new(s, c, 0.0), Vec3::new(0.0, 0.0, 1.0))
    }
    /// Rotation about the y axis, radians.
    pub fn rot_y(a: f32) -> Mat3 {
        let (s, c) = a.sin_cos();
        Mat3::from_rows(Vec3::new(c, 0.0, s), Vec3::new(0.0, 1.0, 0.0), Vec3::new(-s, 0.0, c))
    }
    /// Diagonal scale matrix.
    pub fn scale(s: Vec3) -> Mat3 {
        Mat3::from_rows(Vec3::new(s.x, 0.0, 0.0), Vec3::new(0.0, s.y, 0.0), Vec3::new(0.0, 0.0, s.z))
    }
}

/// Uniform value in [0, 1) from a seed and an index.
pub(crate) fn hash_unit(seed: u32, i: u32) -> f32 {
    (hash32(seed ^ hash32(i)) >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Approximately standard-normal value (Irwin–Hall with 4 terms) from a seed and an index.
pub(crate) fn hash_normal(seed: u32, i: u32) -> f32 {
    let h = hash32(seed ^ hash32(i));
    let h2 = hash32(h);
    let s = (h & 0xffff) as f32 + (h >> 16) as f32 + (h2 & 0xffff) as f32 + (h2 >> 16) as f32;
    // Sum of 4 U(0,1) has mean 2 and variance 1/3.
    (s / 65_536.0 - 2.0) * 1.732_050_8
}

/// Smooth value noise in 2-D, in [0, 1): bilinear interpolation of hashed lattice values.
pub(crate) fn value_noise(seed: u32, x: f32, y: f32) -> f32 {
    let (xi, yi) = (x.floor(), y.floor());
    let (fx, fy) = (x - xi, y - yi);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let at = |dx: i32, dy: i32| {
        let k = ((xi as i32 + dx) as u32).wrapping_mul(0x9e37_79b1) ^ ((yi as i32 + dy) as u32).wrapping_mul(0x85eb_ca77);
        hash_unit(seed, k)
    };
    let a = at(0, 0) + (at(1, 0) - at(0, 0)) * sx;
    let b = at(0, 1) + (at(1, 1) - at(0, 1)) * sx;
    a + (b - a) * sy
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotations_are_orthonormal_and_compose() {
        let r = Mat3::rot_z(0.3).matmul(Mat3::rot_y(-0.7));
        let i = r.matmul(r.transpose());
        for (k, row) in i.rows.iter().enumerate() {
            let e = Mat3::IDENTITY.rows[k];
            assert!((*row - e).length() < 1e-5);
        }
        let v = Mat3::rot_z(std::f32::consts::FRAC_PI_2).apply(Vec3::new(1.0, 0.0, 0.0));
        assert!((v - Vec3::new(0.0, 1.0, 0.0)).length() < 1e-6);
    }

    #[test]
    fn hashed_normal_has_unit_variance() {
        let n = 20_000;
        let xs: Vec<f32> = (0..n).map(|i| hash_normal(7, i)).collect();
        let mean = xs.iter().sum::<f32>() / n as f32;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / n as f32;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "var {var}");
    }
}
