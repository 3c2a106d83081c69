//! Cameras: a depth camera's coloured point cloud and small RGB images, both ray cast against
//! the physics world's colliders (the task's shapes, the table and the robot's collision
//! geometry). Nothing is rendered unless asked for.
//!
//! # Camera model
//! A pinhole camera with square pixels, principal point at the image centre, and vertical
//! field of view `fov_y_rad`. Its pose is that of its *optical frame* (x right, y down,
//! z forward, the ROS `_optical_frame` convention). Rays that hit nothing within
//! `max_range_m` give no return.
//!
//! # Depth noise
//! Axial noise grows with the square of the distance, as measured for structured-light depth
//! cameras (Nguyen, Izadi and Lovell, 3DIMPVT 2012): σ(z) = 0.0012 + 0.0019 (z − 0.4)² m, with
//! z the depth along the optical axis. Each return is moved along its ray by a Gaussian sample
//! of that σ. Surfaces seen at grazing angles (|cos| between ray and normal below
//! `grazing_cos`) give no return, as on real sensors. Samples come from a seeded stream, so a
//! frame is reproducible.
//!
//! # Colour
//! Point colours are the object colours as they are (perception associates clusters by
//! colour); images are shaded with one directional light (ambient 0.35 + diffuse 0.65).

use hitl_core::se3::Pose;
use nalgebra::{Point3, Rotation3, UnitQuaternion, Vector3};
use rapier3d::prelude::{ColliderHandle, QueryFilter, Ray, RayIntersection};

use crate::convert::vec_to_rapier;
use crate::noise::Gaussian;
use crate::world::Owner;

/// What a camera renders: the world itself ([`crate::world::SimWorld`]) or a copy of it taken
/// between steps ([`crate::world::RenderScene`]), which another thread can render while the
/// world steps on (issue 15: the control loop never waits for a camera).
pub trait RayScene {
    /// The hand's world pose (for hand-mounted cameras).
    fn hand_pose(&self) -> Pose;
    /// The hand link's index (a hand camera does not see the hand itself).
    fn hand_link(&self) -> Option<usize>;
    /// The first collider `ray` hits within `max_toi`, with the hit's normal.
    fn cast_ray_and_get_normal<'a>(
        &'a self,
        ray: &Ray,
        max_toi: f32,
        filter: QueryFilter<'a>,
    ) -> Option<(ColliderHandle, RayIntersection)>;
    /// The colour of a collider.
    fn rgba(&self, collider: ColliderHandle) -> [f64; 4];
}

/// Where a camera is mounted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CameraMount {
    /// Fixed in the world: the optical frame's pose in the world.
    World(Pose),
    /// On the hand: the optical frame's pose in the `panda_hand` frame. The hand link's own
    /// colliders are not seen (the camera sits on them); the fingers are.
    Hand(Pose),
}

/// A camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraSpec {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Vertical field of view, rad.
    pub fov_y_rad: f64,
    /// Returns beyond this are dropped, m.
    pub max_range_m: f64,
    /// Where it is.
    pub mount: CameraMount,
}

/// Depth noise model parameters (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthNoise {
    /// Whether to add noise at all.
    pub enabled: bool,
    /// σ at the reference depth, m.
    pub sigma0_m: f64,
    /// Quadratic growth, 1/m.
    pub quadratic_per_m: f64,
    /// Reference depth, m.
    pub reference_m: f64,
    /// Returns with |cos(angle between ray and surface normal)| below this are dropped.
    pub grazing_cos: f64,
}

impl Default for DepthNoise {
    fn default() -> Self {
        Self {
            enabled: true,
            sigma0_m: 0.0012,
            quadratic_per_m: 0.0019,
            reference_m: 0.4,
            grazing_cos: 0.08,
        }
    }
}

impl DepthNoise {
    /// σ at depth `z_m`, m.
    pub fn sigma_m(&self, z_m: f64) -> f64 {
        self.sigma0_m + self.quadratic_per_m * (z_m - self.reference_m).powi(2)
    }
}

/// An organized point cloud (row-major, `width × height`), points in the frame the caller
/// asked for; pixels without a return are NaN.
#[derive(Debug, Clone, PartialEq)]
pub struct PointCloud {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// x, y, z per pixel, m.
    pub points: Vec<[f32; 3]>,
    /// r, g, b per pixel (0 where there is no return).
    pub colors: Vec<[u8; 3]>,
}

impl PointCloud {
    /// Number of pixels with a return.
    pub fn valid_count(&self) -> usize {
        self.points.iter().filter(|p| p[0].is_finite()).count()
    }
}

/// An RGB image, row-major, 3 bytes per pixel (rgb8).
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Pixel data, `width × height × 3` bytes.
    pub data: Vec<u8>,
}

/// The optical-frame pose of a camera at `eye` looking at `target` with world z up.
pub fn look_at(eye: Point3<f64>, target: Point3<f64>) -> Pose {
    let f = (target - eye).normalize();
    let mut r = f.cross(&Vector3::z());
    if r.norm() < 1e-9 {
        r = f.cross(&Vector3::x());
    }
    let r = r.normalize();
    let d = f.cross(&r);
    let rot = Rotation3::from_basis_unchecked(&[r, d, f]);
    Pose::from_parts(
        eye.coords.into(),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// A hit: distance along the ray, unit normal, colour.
struct Hit {
    toi: f64,
    normal: Vector3<f64>,
    rgba: [f64; 4],
}

fn to_u8(v: f64) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

impl CameraSpec {
    /// The optical frame's world pose in `world` now.
    pub fn world_pose<S: RayScene + ?Sized>(&self, world: &S) -> Pose {
        match self.mount {
            CameraMount::World(p) => p,
            CameraMount::Hand(p) => world.hand_pose() * p,
        }
    }

    fn focal_px(&self) -> f64 {
        f64::from(self.height) / 2.0 / (self.fov_y_rad / 2.0).tan()
    }

    /// Ray direction of pixel (u, v) in the optical frame (not normalised: z = 1).
    fn pixel_dir(&self, u: u32, v: u32) -> Vector3<f64> {
        let f = self.focal_px();
        let cx = f64::from(self.width) / 2.0;
        let cy = f64::from(self.height) / 2.0;
        Vector3::new(
            (f64::from(u) + 0.5 - cx) / f,
            (f64::from(v) + 0.5 - cy) / f,
            1.0,
        )
    }

    fn cast<S: RayScene + ?Sized>(
        &self,
        world: &S,
        origin: &Point3<f64>,
        dir: &Vector3<f64>,
    ) -> Option<Hit> {
        let hand = match self.mount {
            CameraMount::Hand(_) => world.hand_link(),
            CameraMount::World(_) => None,
        };
        let pred = move |_h, c: &rapier3d::prelude::Collider| {
            hand.is_none_or(|l| Owner::decode(c.user_data) != Some(Owner::RobotLink(l)))
        };
        let filter = QueryFilter::default().predicate(&pred);
        let ray = Ray::new(vec_to_rapier(&origin.coords), vec_to_rapier(dir));
        let (h, hit) = world.cast_ray_and_get_normal(&ray, self.max_range_m as f32, filter)?;
        Some(Hit {
            toi: f64::from(hit.time_of_impact),
            normal: Vector3::new(
                f64::from(hit.normal.x),
                f64::from(hit.normal.y),
                f64::from(hit.normal.z),
            ),
            rgba: world.rgba(h),
        })
    }

    /// Renders the point cloud, points expressed in `frame` (a pose in the world, e.g. the
    /// robot base), with depth noise drawn from a stream seeded by `noise_seed`.
    pub fn render_cloud<S: RayScene + ?Sized>(
        &self,
        world: &S,
        frame: &Pose,
        noise: &DepthNoise,
        noise_seed: u64,
    ) -> PointCloud {
        let cam = self.world_pose(world);
        let to_frame = frame.inverse() * cam;
        let origin = Point3::from(cam.translation.vector);
        let mut gauss = Gaussian::new(noise_seed);
        let n = (self.width * self.height) as usize;
        let mut points = Vec::with_capacity(n);
        let mut colors = Vec::with_capacity(n);
        for v in 0..self.height {
            for u in 0..self.width {
                let d_cam = self.pixel_dir(u, v);
                let d_world = (cam.rotation * d_cam).normalize();
                let Some(hit) = self.cast(world, &origin, &d_world) else {
                    points.push([f32::NAN; 3]);
                    colors.push([0; 3]);
                    continue;
                };
                let cos = hit.normal.dot(&d_world).abs();
                if cos < noise.grazing_cos {
                    points.push([f32::NAN; 3]);
                    colors.push([0; 3]);
                    continue;
                }
                // Depth along the optical axis, noisy, then back to a point on the same ray.
                let z = hit.toi / d_cam.norm();
                let z_noisy = if noise.enabled {
                    z + noise.sigma_m(z) * gauss.sample()
                } else {
                    z
                };
                let p_cam = Point3::from(d_cam * z_noisy);
                let p = to_frame * p_cam;
                points.push([p.x as f32, p.y as f32, p.z as f32]);
                colors.push([to_u8(hit.rgba[0]), to_u8(hit.rgba[1]), to_u8(hit.rgba[2])]);
            }
        }
        PointCloud {
            width: self.width,
            height: self.height,
            points,
            colors,
        }
    }

    /// Renders a shaded RGB image.
    pub fn render_rgb<S: RayScene + ?Sized>(&self, world: &S) -> RgbImage {
        const BACKGROUND: [f64; 3] = [0.32, 0.34, 0.38];
        let light = Vector3::new(-0.3, 0.2, -1.0).normalize();
        let cam = self.world_pose(world);
        let origin = Point3::from(cam.translation.vector);
        let mut data = Vec::with_capacity((self.width * self.height * 3) as usize);
        for v in 0..self.height {
            for u in 0..self.width {
                let d_world = (cam.rotation * self.pixel_dir(u, v)).normalize();
                let rgb = match self.cast(world, &origin, &d_world) {
                    Some(hit) => {
                        let shade = 0.35 + 0.65 * (-hit.normal.dot(&light)).max(0.0);
                        [
                            hit.rgba[0] * shade,
                            hit.rgba[1] * shade,
                            hit.rgba[2] * shade,
                        ]
                    }
                    None => BACKGROUND,
                };
                data.extend(rgb.iter().map(|c| to_u8(*c)));
            }
        }
        RgbImage {
            width: self.width,
            height: self.height,
            data,
        }
    }
}
