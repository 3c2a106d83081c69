//! A small synthetic depth camera: pinhole intrinsics, ray casting against a table, a floor and
//! objects made of boxes and cylinders, Lambertian shading, and a depth-noise model, producing
//! an organised camera-frame [`Cloud`] with NaN where a ray hits nothing (or the sensor drops
//! the pixel). Test data for every stage without a simulator.

use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::model::{Part, Shape};
use crate::util::Rng;
use crate::Cloud;

/// Pinhole intrinsics (OpenCV convention: pixel (u, v) looks along ((u − cx)/fx, (v − cy)/fy, 1)).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
}

impl Intrinsics {
    /// Square pixels with a vertical field of view of `fovy_rad` and the principal point at the
    /// image centre.
    pub fn from_fovy(width: usize, height: usize, fovy_rad: f64) -> Self {
        let f = 0.5 * height as f64 / (0.5 * fovy_rad).tan();
        Self {
            width,
            height,
            fx: f,
            fy: f,
            cx: 0.5 * (width as f64 - 1.0),
            cy: 0.5 * (height as f64 - 1.0),
        }
    }
}

/// The camera pose (world-from-camera, OpenCV axes: x right, y down, z forward) that looks from
/// `eye_m` at `target_m` with world +z up.
pub fn look_at(eye_m: [f64; 3], target_m: [f64; 3]) -> Isometry3<f64> {
    let eye = Vector3::from(eye_m);
    let f = (Vector3::from(target_m) - eye).normalize();
    let x = f.cross(&Vector3::z()).normalize();
    let y = f.cross(&x);
    let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, f]));
    Isometry3::from_parts(
        nalgebra::Translation3::from(eye),
        nalgebra::UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// Depth-sensor noise and failure model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthNoise {
    /// Depth noise σ at 0.4 m, metres (σ(z) = base + quadratic · (z − 0.4)², a structured-light
    /// sensor's model).
    pub sigma_base_m: f64,
    /// Quadratic growth of σ, metres per m².
    pub sigma_quadratic_per_m2: f64,
    /// Probability that a valid pixel is dropped (NaN) anyway.
    pub dropout_probability: f64,
    /// Pixels seen at an incidence cosine below this are dropped (grazing angles).
    pub min_incidence_cos: f64,
    /// Pixels farther than this are dropped, metres.
    pub max_range_m: f64,
    /// Colour noise σ, 0–255 levels per channel.
    pub color_sigma: f64,
}

impl Default for DepthNoise {
    fn default() -> Self {
        Self {
            sigma_base_m: 0.0012,
            sigma_quadratic_per_m2: 0.0019,
            dropout_probability: 0.01,
            min_incidence_cos: 0.1,
            max_range_m: 3.0,
            color_sigma: 3.0,
        }
    }
}

impl DepthNoise {
    /// No noise at all (exact depths and colours, nothing dropped but grazing rays).
    pub fn none() -> Self {
        Self {
            sigma_base_m: 0.0,
            sigma_quadratic_per_m2: 0.0,
            dropout_probability: 0.0,
            min_incidence_cos: 0.0,
            max_range_m: 100.0,
            color_sigma: 0.0,
        }
    }
}

/// One object in a rendered scene.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderObject {
    /// A label (the model id).
    pub label: String,
    /// Its solids, in the object frame.
    pub parts: Vec<Part>,
    /// World-from-object pose.
    pub pose_world: Isometry3<f64>,
    /// Albedo, 0–255.
    pub color_rgb: [u8; 3],
}

/// A tabletop scene.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderScene {
    /// Table top height, metres.
    pub table_top_z_m: f64,
    /// Table top centre (x, y), metres.
    pub table_center_xy_m: [f64; 2],
    /// Table top size (x, y), metres.
    pub table_size_xy_m: [f64; 2],
    /// Table thickness, metres.
    pub table_thickness_m: f64,
    /// Table albedo.
    pub table_color_rgb: [u8; 3],
    /// Height of an infinite floor, if any, metres.
    pub floor_z_m: Option<f64>,
    /// Floor albedo.
    pub floor_color_rgb: [u8; 3],
    /// Objects on the table.
    pub objects: Vec<RenderObject>,
    /// Direction toward a distant light, world frame (normalised when used).
    pub light_direction_world: Vector3<f64>,
    /// Ambient light fraction, 0–1.
    pub ambient: f64,
}

/// The rendered cloud and per-object pixel counts.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOutput {
    /// Organised cloud (height rows of width points), camera frame, NaN where nothing was seen.
    pub cloud: Cloud,
    /// Pixels where each object is the nearest surface.
    pub visible_pixels: Vec<usize>,
    /// Pixels whose ray hits each object at all (its unoccluded footprint).
    pub footprint_pixels: Vec<usize>,
    /// Per pixel (the cloud's order): the object that is the nearest surface there, if any.
    pub pixel_objects: Vec<Option<usize>>,
}

impl RenderOutput {
    /// Visible fraction of object `k` (visible / footprint; 0 when out of view).
    pub fn visible_fraction(&self, k: usize) -> f64 {
        if self.footprint_pixels[k] == 0 {
            0.0
        } else {
            self.visible_pixels[k] as f64 / self.footprint_pixels[k] as f64
        }
    }
}

/// Ray–primitive intersection in the primitive's frame: the smallest `t > 0` with `o + t d` on
/// the surface, and the outward normal there.
fn intersect(shape: &Shape, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<(f64, Vector3<f64>)> {
    match *shape {
        Shape::Box { half_extents_m: h } => {
            let (mut tmin, mut tmax) = (f64::NEG_INFINITY, f64::INFINITY);
            let mut axis = 0;
            for k in 0..3 {
                if d[k].abs() < 1e-15 {
                    if o[k].abs() > h[k] {
                        return None;
                    }
                    continue;
                }
                let t1 = (-h[k] - o[k]) / d[k];
                let t2 = (h[k] - o[k]) / d[k];
                let (a, b) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
                if a > tmin {
                    tmin = a;
                    axis = k;
                }
                tmax = tmax.min(b);
            }
            if tmax < tmin.max(0.0) || tmin <= 0.0 {
                return None;
            }
            let mut n = Vector3::zeros();
            n[axis] = -d[axis].signum();
            Some((tmin, n))
        }
        Shape::Cylinder {
            radius_m: r,
            half_height_m: hh,
        } => {
            let mut best: Option<(f64, Vector3<f64>)> = None;
            let a = d.x * d.x + d.y * d.y;
            if a > 1e-15 {
                let b = 2.0 * (o.x * d.x + o.y * d.y);
                let c = o.x * o.x + o.y * o.y - r * r;
                let disc = b * b - 4.0 * a * c;
                if disc >= 0.0 {
                    let t = (-b - disc.sqrt()) / (2.0 * a);
                    let z = o.z + t * d.z;
                    if t > 0.0 && z.abs() <= hh {
                        let p = o + d * t;
                        best = Some((t, Vector3::new(p.x / r, p.y / r, 0.0)));
                    }
                }
            }
            if d.z.abs() > 1e-15 {
                for s in [-1.0, 1.0] {
                    let t = (s * hh - o.z) / d.z;
                    let p = o + d * t;
                    if t > 0.0
                        && p.x * p.x + p.y * p.y <= r * r
                        && best.is_none_or(|(bt, _)| t < bt)
                    {
                        best = Some((t, Vector3::new(0.0, 0.0, s)));
                    }
                }
            }
            best
        }
    }
}

/// The nearest hit so far: (depth t, normal, albedo, object index or `None` for table/floor).
type Hit = (f64, Vector3<f64>, [u8; 3], Option<usize>);

struct WorldPart {
    inv: Isometry3<f64>,
    pose: Isometry3<f64>,
    shape: Shape,
}

/// Renders `scene` from a camera at `world_from_camera` with `intrinsics`, adding `noise`
/// (seeded: the same seed gives the same cloud).
pub fn render(
    scene: &RenderScene,
    intrinsics: &Intrinsics,
    world_from_camera: &Isometry3<f64>,
    noise: &DepthNoise,
    seed: u64,
) -> RenderOutput {
    let mut rng = Rng::new(seed);
    let (w, h) = (intrinsics.width, intrinsics.height);
    let eye = world_from_camera.translation.vector;
    let rot = world_from_camera.rotation.to_rotation_matrix();
    let light = scene.light_direction_world.normalize();
    let table = WorldPart {
        pose: Isometry3::translation(
            scene.table_center_xy_m[0],
            scene.table_center_xy_m[1],
            scene.table_top_z_m - 0.5 * scene.table_thickness_m,
        ),
        inv: Isometry3::identity(),
        shape: Shape::Box {
            half_extents_m: [
                0.5 * scene.table_size_xy_m[0],
                0.5 * scene.table_size_xy_m[1],
                0.5 * scene.table_thickness_m,
            ],
        },
    };
    let table = WorldPart {
        inv: table.pose.inverse(),
        ..table
    };
    // Objects: world parts and a bounding sphere each.
    let objects: Vec<(Vec<WorldPart>, Vector3<f64>, f64)> = scene
        .objects
        .iter()
        .map(|o| {
            let parts: Vec<WorldPart> = o
                .parts
                .iter()
                .map(|p: &Part| {
                    let pose = o.pose_world * p.pose;
                    WorldPart {
                        inv: pose.inverse(),
                        pose,
                        shape: p.shape,
                    }
                })
                .collect();
            let center = o.pose_world.translation.vector;
            let radius = parts
                .iter()
                .map(|p| {
                    let r = match p.shape {
                        Shape::Box { half_extents_m: e } => {
                            (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt()
                        }
                        Shape::Cylinder {
                            radius_m,
                            half_height_m,
                        } => radius_m.hypot(half_height_m),
                    };
                    (p.pose.translation.vector - center).norm() + r
                })
                .fold(0.0, f64::max);
            (parts, center, radius)
        })
        .collect();
    let hit_part =
        |p: &WorldPart, o: &Vector3<f64>, d: &Vector3<f64>| -> Option<(f64, Vector3<f64>)> {
            let ol = p.inv * Point3::from(*o);
            let dl = p.inv.rotation * d;
            intersect(&p.shape, &ol.coords, &dl).map(|(t, n)| (t, p.pose.rotation * n))
        };
    let mut cloud = Cloud {
        width: w,
        height: h,
        has_color: true,
        ..Cloud::default()
    };
    for v in [&mut cloud.x, &mut cloud.y, &mut cloud.z] {
        v.reserve(w * h);
    }
    let mut visible = vec![0usize; objects.len()];
    let mut footprint = vec![0usize; objects.len()];
    let mut pixel_objects = Vec::with_capacity(w * h);
    for v in 0..h {
        for u in 0..w {
            let dc = Vector3::new(
                (u as f64 - intrinsics.cx) / intrinsics.fx,
                (v as f64 - intrinsics.cy) / intrinsics.fy,
                1.0,
            );
            // t along d is the camera-frame depth z.
            let d = rot * dc;
            let mut best: Option<Hit> = None;
            if let Some((t, n)) = hit_part(&table, &eye, &d) {
                best = Some((t, n, scene.table_color_rgb, None));
            }
            if let Some(fz) = scene.floor_z_m {
                if d.z < 0.0 {
                    let t = (fz - eye.z) / d.z;
                    if t > 0.0 && best.is_none_or(|b| t < b.0) {
                        best = Some((t, Vector3::z(), scene.floor_color_rgb, None));
                    }
                }
            }
            let dn = d.normalize();
            for (k, (parts, center, radius)) in objects.iter().enumerate() {
                // Ray–sphere rejection.
                let oc = center - eye;
                let along = oc.dot(&dn);
                if oc.norm_squared() - along * along > radius * radius {
                    continue;
                }
                let mut obj_best: Option<(f64, Vector3<f64>)> = None;
                for p in parts {
                    if let Some((t, n)) = hit_part(p, &eye, &d) {
                        if obj_best.is_none_or(|b| t < b.0) {
                            obj_best = Some((t, n));
                        }
                    }
                }
                if let Some((t, n)) = obj_best {
                    footprint[k] += 1;
                    if best.is_none_or(|b| t < b.0) {
                        best = Some((t, n, scene.objects[k].color_rgb, Some(k)));
                    }
                }
            }
            let mut point = [f32::NAN; 3];
            let mut rgb = [0u8; 3];
            pixel_objects.push(best.and_then(|b| b.3));
            if let Some((t, n, albedo, obj)) = best {
                if let Some(k) = obj {
                    visible[k] += 1;
                }
                let cos_inc = -n.dot(&dn);
                let drop = t > noise.max_range_m
                    || cos_inc < noise.min_incidence_cos
                    || rng.uniform() < noise.dropout_probability;
                if !drop {
                    let sigma =
                        noise.sigma_base_m + noise.sigma_quadratic_per_m2 * (t - 0.4).powi(2);
                    let z = t + sigma * rng.normal();
                    point = [(dc.x * z) as f32, (dc.y * z) as f32, z as f32];
                    let shade = scene.ambient + (1.0 - scene.ambient) * n.dot(&light).max(0.0);
                    rgb = albedo.map(|c| {
                        (f64::from(c) * shade + noise.color_sigma * rng.normal())
                            .round()
                            .clamp(0.0, 255.0) as u8
                    });
                }
            }
            cloud.x.push(point[0]);
            cloud.y.push(point[1]);
            cloud.z.push(point[2]);
            cloud.r.push(rgb[0]);
            cloud.g.push(rgb[1]);
            cloud.b.push(rgb[2]);
        }
    }
    RenderOutput {
        cloud,
        visible_pixels: visible,
        footprint_pixels: footprint,
        pixel_objects,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::pose_xyz_yaw;

    fn scene_with_cube() -> RenderScene {
        RenderScene {
            table_top_z_m: 0.8,
            table_center_xy_m: [0.0, 0.0],
            table_size_xy_m: [0.8, 0.8],
            table_thickness_m: 0.05,
            table_color_rgb: [190, 180, 150],
            floor_z_m: Some(0.0),
            floor_color_rgb: [90, 90, 90],
            objects: vec![RenderObject {
                label: "cube".into(),
                parts: vec![Part::at(
                    Shape::Box {
                        half_extents_m: [0.02; 3],
                    },
                    [0.0; 3],
                )],
                pose_world: pose_xyz_yaw([0.0, 0.0, 0.82], 0.3),
                color_rgb: [200, 30, 30],
            }],
            light_direction_world: Vector3::new(0.3, 0.2, 1.0),
            ambient: 0.4,
        }
    }

    #[test]
    fn noiseless_depths_lie_on_the_surfaces() {
        let intr = Intrinsics::from_fovy(160, 120, 0.9);
        let cam = look_at([0.0, 0.0, 1.5], [0.0, 0.001, 0.8]);
        let out = render(&scene_with_cube(), &intr, &cam, &DepthNoise::none(), 1);
        assert_eq!(out.cloud.len(), 160 * 120);
        assert!(out.visible_pixels[0] > 50 && out.visible_pixels[0] == out.footprint_pixels[0]);
        // Every point is on the table top, the floor, the cube's top (z = 0.84) or its sides.
        for i in 0..out.cloud.len() {
            if !out.cloud.is_finite(i) {
                continue;
            }
            let p = cam * Point3::from(crate::util::v64(out.cloud.point(i)));
            let on_table = (p.z - 0.8).abs() < 1e-5 || p.z.abs() < 1e-5; // or the floor
            let on_cube =
                p.z > 0.8 - 1e-5 && p.z < 0.84 + 1e-5 && p.x.abs() < 0.03 && p.y.abs() < 0.03;
            assert!(on_table || on_cube, "{p:?}");
            if on_cube && (p.z - 0.84).abs() < 1e-6 {
                let shade = 0.4 + 0.6 * Vector3::new(0.3, 0.2, 1.0).normalize().z;
                assert_eq!(out.cloud.color(i)[1], (30.0f64 * shade).round() as u8);
            }
        }
    }

    #[test]
    fn noise_and_occlusion_are_modelled() {
        let intr = Intrinsics::from_fovy(160, 120, 0.9);
        let cam = look_at([0.8, 0.0, 1.2], [0.0, 0.0, 0.8]);
        let mut scene = scene_with_cube();
        // A big box between the camera and the cube hides part of it.
        scene.objects.push(RenderObject {
            label: "wall".into(),
            parts: vec![Part::at(
                Shape::Box {
                    half_extents_m: [0.01, 0.03, 0.05],
                },
                [0.0; 3],
            )],
            pose_world: pose_xyz_yaw([0.15, 0.02, 0.85], 0.0),
            color_rgb: [50, 50, 50],
        });
        let out = render(&scene, &intr, &cam, &DepthNoise::default(), 2);
        let f = out.visible_fraction(0);
        assert!(f > 0.0 && f < 0.9, "visible fraction {f}");
        let nan = (0..out.cloud.len())
            .filter(|&i| !out.cloud.is_finite(i))
            .count();
        // Dropouts plus the sky above the floor's horizon; most pixels stay valid.
        assert!(nan > 0 && nan < out.cloud.len() / 2, "{nan}");
        // Same seed, same cloud (bit for bit; NaN != NaN under ==).
        let again = render(&scene, &intr, &cam, &DepthNoise::default(), 2);
        let bits = |c: &Cloud| {
            c.x.iter()
                .chain(&c.y)
                .chain(&c.z)
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        };
        assert!(bits(&out.cloud) == bits(&again.cloud) && out.cloud.r == again.cloud.r);
        assert_eq!(out.visible_pixels, again.visible_pixels);
    }
}
