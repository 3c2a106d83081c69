//! Workspace cropping: transform a camera-frame cloud into the world frame and keep the points
//! inside an axis-aligned box (the table and the space above it).

use nalgebra::Isometry3;

use crate::cloud::{CloudLayout, Decoder};
use crate::{Cloud, PerceptionError};

/// An axis-aligned box in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Workspace {
    /// Lower corner (x, y, z), metres, world frame.
    pub min_m: [f64; 3],
    /// Upper corner (x, y, z), metres, world frame.
    pub max_m: [f64; 3],
}

impl Workspace {
    /// The box over a table of `size_xy_m` centred at `center_xy_m` with its top at
    /// `top_z_m`: from `below_m` under the top to `above_m` over it, shrunk by `edge_margin_m`
    /// on each side (so the table edge and what lies past it are cut).
    pub fn above_table(
        center_xy_m: [f64; 2],
        size_xy_m: [f64; 2],
        top_z_m: f64,
        below_m: f64,
        above_m: f64,
        edge_margin_m: f64,
    ) -> Self {
        let hx = 0.5 * size_xy_m[0] - edge_margin_m;
        let hy = 0.5 * size_xy_m[1] - edge_margin_m;
        Self {
            min_m: [center_xy_m[0] - hx, center_xy_m[1] - hy, top_z_m - below_m],
            max_m: [center_xy_m[0] + hx, center_xy_m[1] + hy, top_z_m + above_m],
        }
    }

    /// Whether a world point lies inside.
    #[inline]
    pub fn contains(&self, p: [f64; 3]) -> bool {
        (0..3).all(|d| p[d] >= self.min_m[d] && p[d] <= self.max_m[d])
    }
}

/// Transforms the finite points of `cloud` (camera frame) by `world_from_camera` and keeps those
/// inside `workspace`. The result is an unorganised world-frame cloud.
///
/// # Errors
/// [`PerceptionError::EmptyCloud`] if the input is empty, [`PerceptionError::AllNan`] if no point
/// is finite. An empty result (nothing inside the box) is not an error here; the plane fit
/// reports it.
pub fn crop_to_world(
    cloud: &Cloud,
    world_from_camera: &Isometry3<f64>,
    workspace: &Workspace,
) -> Result<Cloud, PerceptionError> {
    if cloud.is_empty() {
        return Err(PerceptionError::EmptyCloud);
    }
    let mut crop = Cropper::new(world_from_camera, workspace, cloud.len());
    crop.out.has_color = cloud.has_color;
    for i in 0..cloud.len() {
        crop.push(cloud.x[i], cloud.y[i], cloud.z[i], cloud.color(i));
    }
    crop.finish(cloud.len())
}

/// Decodes a `PointCloud2`-style buffer, transforms it and crops it in one pass (no
/// full-resolution camera-frame copy): [`crate::cloud::parse_pointcloud2`] followed by
/// [`crop_to_world`], with the errors of both.
///
/// # Errors
/// As [`crate::cloud::parse_pointcloud2`].
pub fn crop_pointcloud2_to_world(
    layout: &CloudLayout,
    data: &[u8],
    world_from_camera: &Isometry3<f64>,
    workspace: &Workspace,
) -> Result<Cloud, PerceptionError> {
    let dec = Decoder::new(layout, data)?;
    let mut crop = Cropper::new(world_from_camera, workspace, dec.len());
    crop.out.has_color = dec.has_color();
    dec.for_each(data, |x, y, z, rgb| crop.push(x, y, z, rgb));
    crop.finish(dec.len())
}

struct Cropper {
    r: [[f32; 4]; 3],
    lo: [f32; 3],
    hi: [f32; 3],
    finite: usize,
    out: Cloud,
}

impl Cropper {
    fn new(world_from_camera: &Isometry3<f64>, workspace: &Workspace, n: usize) -> Self {
        let m = world_from_camera.to_homogeneous();
        Self {
            r: std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)] as f32)),
            lo: workspace.min_m.map(|v| v as f32),
            hi: workspace.max_m.map(|v| v as f32),
            finite: 0,
            out: Cloud::with_capacity(n / 2),
        }
    }

    #[inline]
    fn push(&mut self, x: f32, y: f32, z: f32, rgb: [u8; 3]) {
        if !(x.is_finite() && y.is_finite() && z.is_finite()) {
            return;
        }
        self.finite += 1;
        let r = &self.r;
        let wx = r[0][0] * x + r[0][1] * y + r[0][2] * z + r[0][3];
        let wy = r[1][0] * x + r[1][1] * y + r[1][2] * z + r[1][3];
        let wz = r[2][0] * x + r[2][1] * y + r[2][2] * z + r[2][3];
        let (lo, hi) = (self.lo, self.hi);
        if wx >= lo[0] && wx <= hi[0] && wy >= lo[1] && wy <= hi[1] && wz >= lo[2] && wz <= hi[2] {
            let o = &mut self.out;
            o.x.push(wx);
            o.y.push(wy);
            o.z.push(wz);
            o.r.push(rgb[0]);
            o.g.push(rgb[1]);
            o.b.push(rgb[2]);
        }
    }

    fn finish(self, n: usize) -> Result<Cloud, PerceptionError> {
        let finite = self.finite;
        let mut out = self.out;
        if finite == 0 {
            return Err(PerceptionError::AllNan { points: n });
        }
        out.width = out.len();
        out.height = 1;
        Ok(out)
    }
}
