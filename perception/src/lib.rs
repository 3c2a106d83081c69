//! Object pose estimation from coloured point clouds.
//!
//! Not implemented yet (issue 7): RANSAC plane fitting, DBSCAN clustering, colour association,
//! ICP and the `perception` node will live here.
