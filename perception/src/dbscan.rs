//! DBSCAN Euclidean clustering on a voxel hash grid (cells of edge `eps_m`), so each
//! neighbourhood query visits the 27 cells around a point: O(n) expected after an O(n log n)
//! sort, never O(n²).

use crate::color::chromaticity;
use crate::util::cell_key;
use crate::{Cloud, PerceptionError};

/// DBSCAN parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DbscanParams {
    /// Neighbourhood radius, metres.
    pub eps_m: f64,
    /// A point is a core point with at least this many neighbours within `eps_m` (itself
    /// included).
    pub min_points: usize,
    /// Clusters with fewer points are dropped (their points become noise).
    pub min_cluster_size: usize,
    /// If set, two points are neighbours only if their rg chromaticities differ by at most this
    /// much as well (splits touching objects of different colours). Dark points match anything.
    pub max_chromaticity_distance: Option<f32>,
}

impl Default for DbscanParams {
    fn default() -> Self {
        Self {
            eps_m: 0.008,
            min_points: 4,
            min_cluster_size: 20,
            max_chromaticity_distance: Some(0.08),
        }
    }
}

/// The result: clusters as lists of point indices, largest first.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Clustering {
    /// Point indices of each cluster, largest cluster first; indices ascending inside a cluster.
    pub clusters: Vec<Vec<usize>>,
    /// Cluster of each point (`None` for noise and for non-finite points).
    pub labels: Vec<Option<usize>>,
}

/// Clusters the finite points of `cloud`.
///
/// # Errors
/// [`PerceptionError::InvalidParameter`] for a non-positive `eps_m` or `min_points == 0`.
pub fn dbscan(cloud: &Cloud, params: &DbscanParams) -> Result<Clustering, PerceptionError> {
    if !(params.eps_m.is_finite() && params.eps_m > 0.0) {
        return Err(PerceptionError::InvalidParameter {
            name: "eps_m",
            reason: "must be > 0".into(),
        });
    }
    if params.min_points == 0 {
        return Err(PerceptionError::InvalidParameter {
            name: "min_points",
            reason: "must be ≥ 1".into(),
        });
    }
    let n = cloud.len();
    let inv = 1.0 / params.eps_m as f32;
    let eps2 = (params.eps_m * params.eps_m) as f32;
    let cell = |p: [f32; 3]| {
        [
            (p[0] * inv).floor() as i32,
            (p[1] * inv).floor() as i32,
            (p[2] * inv).floor() as i32,
        ]
    };

    // Sort the finite points by cell key; a cell is then a contiguous run. Everything below
    // works on sorted positions (cache-friendly) and maps back at the end.
    let mut order: Vec<(u64, u32)> = (0..n)
        .filter(|&i| cloud.is_finite(i))
        .map(|i| {
            let c = cell(cloud.point(i));
            (cell_key(c[0], c[1], c[2]), i as u32)
        })
        .collect();
    order.sort_unstable();
    let m = order.len();
    let pts: Vec<[f32; 3]> = order
        .iter()
        .map(|&(_, i)| cloud.point(i as usize))
        .collect();
    let chroma: Vec<Option<[f32; 2]>> =
        if params.max_chromaticity_distance.is_some() && cloud.has_color {
            order
                .iter()
                .map(|&(_, i)| chromaticity(cloud.color(i as usize)))
                .collect()
        } else {
            vec![None; m]
        };
    // Cells: (start, end) in sorted order, and each point's cell.
    let mut cells: Vec<(u32, u32)> = Vec::new();
    let mut cell_of = vec![0u32; m];
    let mut index: crate::util::IntMap<u64, u32> = crate::util::IntMap::default();
    let mut start = 0;
    while start < m {
        let key = order[start].0;
        let mut end = start + 1;
        while end < m && order[end].0 == key {
            end += 1;
        }
        index.insert(key, cells.len() as u32);
        cell_of[start..end].fill(cells.len() as u32);
        cells.push((start as u32, end as u32));
        start = end;
    }
    // Occupied neighbour cells of each cell (27 lookups per cell, not per point).
    let mut nb_cells: Vec<u32> = Vec::with_capacity(cells.len() * 9);
    let mut nb_start: Vec<u32> = Vec::with_capacity(cells.len() + 1);
    for &(s0, _) in &cells {
        nb_start.push(nb_cells.len() as u32);
        let c = cell(pts[s0 as usize]);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(&k) = index.get(&cell_key(c[0] + dx, c[1] + dy, c[2] + dz)) {
                        nb_cells.push(k);
                    }
                }
            }
        }
    }
    nb_start.push(nb_cells.len() as u32);

    let max_c2 = params
        .max_chromaticity_distance
        .map(|d| d * d)
        .unwrap_or(f32::INFINITY);
    // Chromaticity per point; `free` marks points that match any colour (dark, or no colour
    // check at all), so the test below is branch-free.
    let chroma_xy: Vec<[f32; 2]> = chroma.iter().map(|c| c.unwrap_or([0.0; 2])).collect();
    let free: Vec<bool> = chroma.iter().map(Option::is_none).collect();
    let neighbours = |i: usize, out: &mut Vec<u32>| {
        out.clear();
        let p = pts[i];
        let ci = cell_of[i] as usize;
        let (ch, fi) = (chroma_xy[i], free[i]);
        for &k in &nb_cells[nb_start[ci] as usize..nb_start[ci + 1] as usize] {
            let (s0, e0) = cells[k as usize];
            // Write every candidate, advance only past the accepted ones (no unpredictable
            // branch per candidate).
            let mut len = out.len();
            out.resize(len + (e0 - s0) as usize, 0);
            for j in s0..e0 {
                let q = pts[j as usize];
                let (ex, ey, ez) = (p[0] - q[0], p[1] - q[1], p[2] - q[2]);
                let c = chroma_xy[j as usize];
                let (d0, d1) = (ch[0] - c[0], ch[1] - c[1]);
                let near = ex * ex + ey * ey + ez * ez <= eps2;
                let same_colour = fi | free[j as usize] | (d0 * d0 + d1 * d1 <= max_c2);
                out[len] = j;
                len += usize::from(near & same_colour);
            }
            out.truncate(len);
        }
    };

    const UNVISITED: u32 = u32::MAX;
    const NOISE: u32 = u32::MAX - 1;
    let mut label = vec![UNVISITED; m];
    let mut n_clusters = 0u32;
    let mut nb = Vec::new();
    let mut queue = Vec::new();
    for i in 0..m {
        if label[i] != UNVISITED {
            continue;
        }
        neighbours(i, &mut nb);
        if nb.len() < params.min_points {
            label[i] = NOISE;
            continue;
        }
        let id = n_clusters;
        n_clusters += 1;
        label[i] = id;
        queue.clear();
        for &j in &nb {
            let l = &mut label[j as usize];
            if *l == NOISE {
                *l = id; // border point
            } else if *l == UNVISITED {
                *l = id;
                queue.push(j);
            }
        }
        while let Some(j) = queue.pop() {
            neighbours(j as usize, &mut nb);
            if nb.len() < params.min_points {
                continue; // border point: keeps its label, does not expand
            }
            for &k in &nb {
                let l = &mut label[k as usize];
                if *l == NOISE {
                    *l = id;
                } else if *l == UNVISITED {
                    *l = id;
                    queue.push(k);
                }
            }
        }
    }
    let mut clusters: Vec<Vec<usize>> = vec![Vec::new(); n_clusters as usize];
    for (s, &l) in label.iter().enumerate() {
        if l < NOISE {
            clusters[l as usize].push(order[s].1 as usize);
        }
    }
    for c in &mut clusters {
        c.sort_unstable();
    }
    clusters.retain(|c| c.len() >= params.min_cluster_size.max(1));
    clusters.sort_by(|a, b| b.len().cmp(&a.len()).then(a[0].cmp(&b[0])));
    let mut labels = vec![None; n];
    for (k, c) in clusters.iter().enumerate() {
        for &i in c {
            labels[i] = Some(k);
        }
    }
    Ok(Clustering { clusters, labels })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::Rng;

    fn blob(c: &mut Cloud, rng: &mut Rng, center: [f64; 3], radius: f64, n: usize, rgb: [u8; 3]) {
        for _ in 0..n {
            let p = [
                center[0] + rng.range(-radius, radius),
                center[1] + rng.range(-radius, radius),
                center[2] + rng.range(-radius, radius),
            ];
            c.push(p.map(|v| v as f32), rgb);
        }
    }

    #[test]
    fn finds_blobs_and_noise_with_exact_membership() {
        let mut rng = Rng::new(1);
        let mut c = Cloud::with_capacity(4000);
        blob(&mut c, &mut rng, [0.0, 0.0, 0.0], 0.02, 1500, [255, 0, 0]);
        blob(&mut c, &mut rng, [0.1, 0.0, 0.0], 0.02, 1000, [0, 255, 0]);
        blob(&mut c, &mut rng, [0.0, 0.1, 0.05], 0.015, 600, [0, 0, 255]);
        // Sparse noise far from everything.
        for k in 0..20 {
            c.push([0.5 + 0.05 * k as f32, 0.5, 0.5], [0; 3]);
        }
        let r = dbscan(
            &c,
            &DbscanParams {
                eps_m: 0.008,
                min_points: 4,
                min_cluster_size: 10,
                max_chromaticity_distance: None,
            },
        )
        .unwrap();
        assert_eq!(r.clusters.len(), 3);
        assert_eq!(r.clusters[0], (0..1500).collect::<Vec<_>>());
        assert_eq!(r.clusters[1], (1500..2500).collect::<Vec<_>>());
        assert_eq!(r.clusters[2], (2500..3100).collect::<Vec<_>>());
        assert!(r.labels[3100..].iter().all(Option::is_none));
    }

    #[test]
    fn colour_splits_touching_objects() {
        let mut rng = Rng::new(2);
        let mut c = Cloud::with_capacity(2000);
        blob(&mut c, &mut rng, [0.0, 0.0, 0.0], 0.02, 1000, [200, 30, 30]);
        blob(
            &mut c,
            &mut rng,
            [0.039, 0.0, 0.0],
            0.02,
            1000,
            [30, 30, 200],
        );
        let mut p = DbscanParams {
            eps_m: 0.008,
            min_points: 4,
            min_cluster_size: 10,
            max_chromaticity_distance: None,
        };
        assert_eq!(dbscan(&c, &p).unwrap().clusters.len(), 1);
        p.max_chromaticity_distance = Some(0.1);
        let r = dbscan(&c, &p).unwrap();
        assert_eq!(r.clusters.len(), 2);
        assert!(r
            .clusters
            .iter()
            .all(|cl| cl.iter().all(|&i| (i < 1000) == (cl[0] < 1000))));
    }

    #[test]
    fn rejects_bad_parameters() {
        let c = Cloud::with_capacity(0);
        assert!(dbscan(
            &c,
            &DbscanParams {
                eps_m: 0.0,
                ..DbscanParams::default()
            }
        )
        .is_err());
        assert!(dbscan(
            &c,
            &DbscanParams {
                min_points: 0,
                ..DbscanParams::default()
            }
        )
        .is_err());
        assert!(dbscan(&c, &DbscanParams::default())
            .unwrap()
            .clusters
            .is_empty());
    }
}
