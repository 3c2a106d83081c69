//! Object pose estimation from coloured point clouds (issue 7): the perception pipeline of the
//! paper's appendix — RANSAC table plane, DBSCAN clusters, colour association, ICP — as a
//! DDS-free library, plus a synthetic depth-camera renderer for test data and the bench's scene
//! format.
//!
//! Every stage is usable on its own:
//!
//! | stage | entry point |
//! |---|---|
//! | PointCloud2-style buffer → [`Cloud`] | [`cloud::parse_pointcloud2`] |
//! | camera → world, workspace box | [`workspace::crop_to_world`] |
//! | voxel grid | [`voxel::voxel_downsample`] |
//! | RANSAC plane + least squares, table prior | [`plane::fit_plane_ransac`] |
//! | plane / height-band removal | [`plane::remove_plane`] |
//! | DBSCAN on a voxel hash grid | [`dbscan::dbscan`] |
//! | colour statistics (rg chromaticity, HSV) | [`color::ColorStats`] |
//! | assignment (Hungarian) | [`associate::hungarian`] |
//! | ICP point-to-point / point-to-plane, k-d tree | [`icp::icp`] |
//! | multi-hypothesis pose + coverage | [`pose::estimate_pose`] |
//! | everything, with timings | [`pipeline::Pipeline`] |
//! | models + table prior from a `hitl_core` task | [`task::task_models`] |
//! | what the node publishes (statuses, last poses) | [`report::Reporter`] |
//!
//! Object models ([`model::ObjectModel`]) carry their symmetry rotations; errors to ground
//! truth are symmetry-aware ([`model::Symmetry::rotation_error_rad`]).
//!
//! Units: metres, radians, colours 0–255; the camera frame is OpenCV's (x right, y down,
//! z forward); quaternions are (x, y, z, w).

pub mod associate;
pub mod cloud;
pub mod color;
pub mod dbscan;
mod error;
pub mod eval;
pub mod icp;
pub mod kdtree;
pub mod model;
pub mod pipeline;
pub mod plane;
pub mod ply;
pub mod pose;
pub mod render;
pub mod report;
pub mod scene;
pub mod synth;
pub mod task;
pub mod util;
pub mod voxel;
pub mod workspace;

pub use cloud::Cloud;
pub use error::PerceptionError;
