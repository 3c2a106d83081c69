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
    downsample(cloud, voxel_size_m, None::<fn([u8; 3]) -> u64>)
}

/// As [`voxel_downsample`], but points of different colours do not share a voxel: the voxel
/// key is the cell and the rg-chromaticity bin (bins of `chromaticity_bin` on r and g; dark
/// points, whose chromaticity is noise, form a bin of their own). Where two objects of
/// different colours touch, a plain voxel grid averages their colours in the voxels on the
/// contact, and those voxels of intermediate colour bridge the objects in a colour-aware
/// DBSCAN; here every voxel keeps one object's colour. An object whose colour lies on a bin
/// edge gets two voxels in some cells (DBSCAN joins them again).
///
/// # Errors
/// [`PerceptionError::InvalidParameter`] for a non-finite voxel size or one ≤ 0, and a bin
/// that is not finite or is below 1/30 (at most 30 bins per channel).
pub fn voxel_downsample_by_color(
    cloud: &Cloud,
    voxel_size_m: f64,
    chromaticity_bin: f64,
) -> Result<Cloud, PerceptionError> {
    if !(chromaticity_bin.is_finite() && chromaticity_bin >= 1.0 / 30.0) {
        return Err(PerceptionError::InvalidParameter {
            name: "chromaticity_bin",
            reason: format!("must be a chromaticity step of at least 1/30, got {chromaticity_bin}"),
        });
    }
    let step = chromaticity_bin;
    downsample(
        cloud,
        voxel_size_m,
        Some(move |rgb: [u8; 3]| match crate::color::chromaticity(rgb) {
            None => 1,
            Some([r, g]) => {
                let q = |v: f32| (f64::from(v) / step).floor().clamp(0.0, 31.0) as u64;
                2 + q(r) * 32 + q(g)
            }
        }),
    )
}

/// As [`voxel_downsample`], but points of different colour classes do not share a voxel: a
/// point's class is the nearest of `class_chromaticities` in rg chromaticity (e.g. the task's
/// model colours; at most 1000), dark points a class of their own. Unlike fixed bins, one
/// object's colour noise stays in one class unless its colour lies halfway between two of
/// them, so noisy colours do not multiply the voxels.
///
/// # Errors
/// [`PerceptionError::InvalidParameter`] for a bad voxel size or more than 1000 classes.
pub fn voxel_downsample_by_class(
    cloud: &Cloud,
    voxel_size_m: f64,
    class_chromaticities: &[[f32; 2]],
) -> Result<Cloud, PerceptionError> {
    if class_chromaticities.len() > 1000 {
        return Err(PerceptionError::InvalidParameter {
            name: "class_chromaticities",
            reason: format!("at most 1000 classes, got {}", class_chromaticities.len()),
        });
    }
    downsample(
        cloud,
        voxel_size_m,
        Some(|rgb: [u8; 3]| match crate::color::chromaticity(rgb) {
            None => 1,
            Some([r, g]) => {
                let d2 = |c: &[f32; 2]| (c[0] - r).powi(2) + (c[1] - g).powi(2);
                class_chromaticities
                    .iter()
                    .enumerate()
                    .min_by(|a, b| d2(a.1).total_cmp(&d2(b.1)))
                    .map_or(0, |(k, _)| 2 + k as u64)
            }
        }),
    )
}

/// A voxel and colour-bin key: 18 bits per cell index (±131 072 cells, ±524 m at 4 mm, wrapping
/// beyond), 10 bits of colour bin.
fn cell_bin_key(ix: i32, iy: i32, iz: i32, bin: u64) -> u64 {
    const OFF: i64 = 1 << 17;
    const MASK: u64 = (1 << 18) - 1;
    (((i64::from(ix) + OFF) as u64 & MASK) << 46)
        | (((i64::from(iy) + OFF) as u64 & MASK) << 28)
        | (((i64::from(iz) + OFF) as u64 & MASK) << 10)
        | (bin & 1023)
}

fn downsample(
    cloud: &Cloud,
    voxel_size_m: f64,
    class_of: Option<impl Fn([u8; 3]) -> u64>,
) -> Result<Cloud, PerceptionError> {
    if !(voxel_size_m.is_finite() && voxel_size_m > 0.0) {
        return Err(PerceptionError::InvalidParameter {
            name: "voxel_size_m",
            reason: format!("must be a positive number of metres, got {voxel_size_m}"),
        });
    }
    let inv = (1.0 / voxel_size_m) as f32;
    // Colour classes (0 without): below 1024, 10 bits.
    let binned = class_of.is_some();
    let bin_of = |i: usize| -> u64 {
        match &class_of {
            Some(f) if cloud.has_color => f(cloud.color(i)),
            _ => 0,
        }
    };
    let mut map: IntMap<u64, u32> = IntMap::default();
    map.reserve(cloud.len() / 4);
    // Per voxel: sum x, y, z (f64 keeps the centroid exact for big voxels), sum r, g, b, count.
    let mut sums: Vec<([f64; 3], [u32; 3], u32)> = Vec::new();
    for i in 0..cloud.len() {
        if !cloud.is_finite(i) {
            continue;
        }
        let p = cloud.point(i);
        let (ix, iy, iz) = (
            (p[0] * inv).floor() as i32,
            (p[1] * inv).floor() as i32,
            (p[2] * inv).floor() as i32,
        );
        let key = if binned {
            cell_bin_key(ix, iy, iz, bin_of(i))
        } else {
            cell_key(ix, iy, iz)
        };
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
    fn colours_do_not_share_a_voxel_when_binned() {
        let mut c = Cloud::with_capacity(3);
        c.has_color = true;
        c.push([0.001, 0.001, 0.001], [200, 40, 40]);
        c.push([0.002, 0.001, 0.001], [40, 40, 200]);
        c.push([0.003, 0.001, 0.001], [190, 38, 40]);
        assert_eq!(voxel_downsample(&c, 0.01).unwrap().len(), 1);
        let d = voxel_downsample_by_color(&c, 0.01, 0.06).unwrap();
        assert_eq!(d.len(), 2);
        // The two reds averaged, the blue alone.
        assert_eq!(d.color(0), [195, 39, 40]);
        assert_eq!(d.color(1), [40, 40, 200]);
        assert!(voxel_downsample_by_color(&c, 0.01, 0.0).is_err());
        assert!(voxel_downsample_by_color(&c, 0.01, 0.01).is_err());
    }

    #[test]
    fn colour_classes_keep_objects_apart_without_splitting_noisy_ones() {
        let mut c = Cloud::with_capacity(4);
        c.has_color = true;
        c.push([0.001, 0.001, 0.001], [200, 40, 40]);
        c.push([0.002, 0.001, 0.001], [40, 40, 200]);
        // Noisy reds either side of a 0.06 bin edge (r chromaticity 0.74 and 0.67).
        c.push([0.003, 0.001, 0.001], [200, 35, 35]);
        c.push([0.004, 0.001, 0.001], [180, 45, 45]);
        let classes = [[0.71, 0.14], [0.14, 0.14]];
        let d = voxel_downsample_by_class(&c, 0.01, &classes).unwrap();
        assert_eq!(d.len(), 2);
        assert_eq!(voxel_downsample_by_color(&c, 0.01, 0.06).unwrap().len(), 3);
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
