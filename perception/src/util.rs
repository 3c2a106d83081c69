//! Small shared helpers: a seedable RNG (so every stage and the renderer are reproducible
//! without an external crate), a fast hasher for integer keys, and geometry conversions.

use std::hash::{BuildHasherDefault, Hasher};

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};

/// A small, fast, seedable PRNG (xoshiro256** seeded through SplitMix64). Not cryptographic;
/// the same seed gives the same stream on every platform.
#[derive(Debug, Clone)]
pub struct Rng {
    s: [u64; 4],
}

impl Rng {
    /// A generator for `seed`.
    pub fn new(seed: u64) -> Self {
        let mut z = seed;
        let mut next = || {
            z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut x = z;
            x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            x ^ (x >> 31)
        };
        Self {
            s: [next(), next(), next(), next()],
        }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Uniform integer in [0, n) (n > 0).
    pub fn below(&mut self, n: usize) -> usize {
        (((self.next_u64() >> 32) * n as u64) >> 32) as usize
    }

    /// Standard normal sample (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// A multiplicative hasher for integer keys (voxel and grid cell keys). Much faster than SipHash
/// and good enough for keys that are not adversarial.
#[derive(Default, Clone, Copy)]
pub struct IntHasher(u64);

impl Hasher for IntHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0.rotate_left(5) ^ u64::from(b)).wrapping_mul(0x51_7C_C1_B7_27_22_0A_95);
        }
    }
    fn write_u64(&mut self, k: u64) {
        // Fibonacci hashing; the high bits are mixed into the low ones hashbrown uses.
        let h = k.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        self.0 = h ^ (h >> 29);
    }
}

/// `HashMap` with [`IntHasher`].
pub type IntMap<K, V> = std::collections::HashMap<K, V, BuildHasherDefault<IntHasher>>;

/// Packs integer cell coordinates (each within ±2²⁰) into one key.
#[inline]
pub fn cell_key(ix: i32, iy: i32, iz: i32) -> u64 {
    const OFF: i64 = 1 << 20;
    const MASK: u64 = (1 << 21) - 1;
    (((i64::from(ix) + OFF) as u64 & MASK) << 42)
        | (((i64::from(iy) + OFF) as u64 & MASK) << 21)
        | ((i64::from(iz) + OFF) as u64 & MASK)
}

/// A pose (rigid transform) from a row-major 4×4 matrix. The rotation part is re-orthonormalised.
pub fn isometry_from_matrix(m: &[[f64; 4]; 4]) -> Isometry3<f64> {
    let m4 = Matrix4::from_fn(|r, c| m[r][c]);
    let rot = Matrix3::from_fn(|r, c| m4[(r, c)]);
    let rot = Rotation3::from_matrix(&rot);
    Isometry3::from_parts(
        Translation3::new(m4[(0, 3)], m4[(1, 3)], m4[(2, 3)]),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// A pose as a row-major 4×4 matrix.
pub fn isometry_to_matrix(p: &Isometry3<f64>) -> [[f64; 4]; 4] {
    let m = p.to_homogeneous();
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

/// A pose from a position and an `(x, y, z, w)` quaternion.
pub fn isometry_from_xyz_quat(p: [f64; 3], q_xyzw: [f64; 4]) -> Isometry3<f64> {
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2],
    ));
    Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), q)
}

/// The `(x, y, z, w)` quaternion of a pose (with w ≥ 0).
pub fn quat_xyzw(p: &Isometry3<f64>) -> [f64; 4] {
    let q = p.rotation.quaternion();
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    [s * q.i, s * q.j, s * q.k, s * q.w]
}

/// A rotation about z by `yaw_rad`.
pub fn rot_z(yaw_rad: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&Vector3::z_axis(), yaw_rad).matrix()
}

/// Converts a point to f64.
#[inline]
pub fn v64(p: [f32; 3]) -> Vector3<f64> {
    Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
}

/// Median of a slice (NaN-free); `None` when empty.
pub fn median(values: &[f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}
