//! Voxel-grid downsampling: one point per occupied voxel, at the centroid of its points, with
//! their mean colour.

use crate::util::{cell_key, IntMap};
use crate::{Cloud, PerceptionError};

/// Downsamples `cloud` on a grid of cubic voxels of edge `voxel_size_m` (metres, > 0), aligned
/// at the frame origin. Non-finite points are dropped. Output order follows the first point of
/// each voxel, so the result is deterministic.
///
/// # Errors
/// [`PerceptionError::InvalidParameter`] for a non-positive or non-finite voxel size.
pub fn voxel_downsample(cloud: &Cloud, voxel_size_m: f64) -> Result<Cloud, PerceptionError> {
    if !(voxel_size_m.is_finite() && voxel_size_m > 0.0) {
        return Err(PerceptionError::InvalidParameter {
            name: "voxel_size_m",
            reason: format!("must be a positive number of metres, got {voxel_size_m}"),
        });
    }
    let inv = (1.0 / voxel_size_m) as f32;
    let mut map: IntMap<u64, u32> = IntMap::default();
    map.reserve(cloud.len() / 4);
    // Per voxel: sum x, y, z (f64 keeps the centroid exact for big voxels), sum r, g, b, count.
    let mut sums: Vec<([f64; 3], [u32; 3], u32)> = Vec::new();
    for i in 0..cloud.len() {
        if !cloud.is_finite(i) {
            continue;
        }
        let p = cloud.point(i);
        let key = cell_key(
            (p[0] * inv).floor() as i32,
            (p[1] * inv).floor() as i32,
            (p[2] * inv).floor() as i32,
        );
        let slot = *map.entry(key).or_insert_with(|| {
            sums.push(([0.0; 3], [0; 3], 0));
            (sums.len() - 1) as u32
        });
        let s = &mut sums[slot as usize];
        s.0[0] += f64::from(p[0]);
        s.0[1] += f64::from(p[1]);
        s.0[2] += f64::from(p[2]);
        s.1[0] += u32::from(cloud.r[i]);
        s.1[1] += u32::from(cloud.g[i]);
        s.1[2] += u32::from(cloud.b[i]);
        s.2 += 1;
    }
    let mut out = Cloud::with_capacity(sums.len());
    out.has_color = cloud.has_color;
    for (p, c, n) in sums {
        let nf = f64::from(n);
        let half = n / 2;
        out.push(
            [(p[0] / nf) as f32, (p[1] / nf) as f32, (p[2] / nf) as f32],
            [
                ((c[0] + half) / n) as u8,
                ((c[1] + half) / n) as u8,
                ((c[2] + half) / n) as u8,
            ],
        );
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_point_per_voxel_at_the_centroid() {
        let mut c = Cloud::with_capacity(4);
        c.push([0.001, 0.001, 0.001], [10, 20, 30]);
        c.push([0.003, 0.003, 0.003], [30, 40, 50]);
        c.push([0.011, 0.001, 0.001], [0, 0, 0]);
        c.push([f32::NAN, 0.0, 0.0], [0, 0, 0]);
        let d = voxel_downsample(&c, 0.01).unwrap();
        assert_eq!(d.len(), 2);
        assert!((d.x[0] - 0.002).abs() < 1e-6 && (d.z[0] - 0.002).abs() < 1e-6);
        assert_eq!(d.color(0), [20, 30, 40]);
        assert!((d.x[1] - 0.011).abs() < 1e-6);
    }

    #[test]
    fn negative_coordinates_fall_in_their_own_voxels() {
        let mut c = Cloud::with_capacity(2);
        c.push([-0.001, 0.0, 0.0], [0; 3]);
        c.push([0.001, 0.0, 0.0], [0; 3]);
        assert_eq!(voxel_downsample(&c, 0.01).unwrap().len(), 2);
    }

    #[test]
    fn rejects_bad_voxel_size() {
        let c = Cloud::with_capacity(0);
        for v in [0.0, -1.0, f64::NAN] {
            assert!(matches!(
                voxel_downsample(&c, v),
                Err(PerceptionError::InvalidParameter { .. })
            ));
        }
    }
}
