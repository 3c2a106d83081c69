//! Object shapes: grids and tubes expand to exactly the solids they describe, and the task
//! geometry has the clearances the tasks are about (nut over peg, pod in holder, pieces in
//! the base, rod in the stand, wrench ring on the hook), so that the contact-rich steps need
//! real alignment; the coffee machine's lid swings without entering the machine and closes
//! over the holder.

use hitl_core::geometry::Shape;
use hitl_core::se3::{pose_from_xyz_rpy, Pose};
use hitl_core::task::{self, ObjectDef, TaskDef};
use nalgebra::{Point3, Vector3};
use std::collections::BTreeMap;

fn load(name: &str) -> TaskDef {
    task::builtin(name).unwrap().unwrap()
}

/// Points on the surface of a shape (local frame), dense enough for millimetre clearances of
/// the objects here.
fn surface_points(s: &Shape) -> Vec<Point3<f64>> {
    let mut out = Vec::new();
    match *s {
        Shape::Cuboid { half_extents_m: h } => {
            let n = 24;
            for axis in 0..3 {
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                for sign in [-1.0, 1.0] {
                    for i in 0..=n {
                        for j in 0..=n {
                            let mut p = Vector3::zeros();
                            p[axis] = sign * h[axis];
                            p[u] = h[u] * (2.0 * i as f64 / n as f64 - 1.0);
                            p[v] = h[v] * (2.0 * j as f64 / n as f64 - 1.0);
                            out.push(Point3::from(p));
                        }
                    }
                }
            }
        }
        Shape::Cylinder {
            radius_m: r,
            half_length_m: h,
        } => {
            let (na, nz, nr) = (360, 16, 8);
            for a in 0..na {
                let t = std::f64::consts::TAU * a as f64 / na as f64;
                for k in 0..=nz {
                    let z = h * (2.0 * k as f64 / nz as f64 - 1.0);
                    out.push(Point3::new(r * t.cos(), r * t.sin(), z));
                }
                for k in 0..nr {
                    let rr = r * k as f64 / nr as f64;
                    out.push(Point3::new(rr * t.cos(), rr * t.sin(), h));
                    out.push(Point3::new(rr * t.cos(), rr * t.sin(), -h));
                }
            }
        }
        Shape::Sphere { radius_m } | Shape::Capsule { radius_m, .. } => {
            // Not used by the task objects' fit tests; a coarse cover keeps this total.
            for i in 0..200 {
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / 200.0;
                let t = i as f64 * 2.399963;
                let r = (1.0 - z * z).sqrt();
                out.push(Point3::new(
                    radius_m * r * t.cos(),
                    radius_m * r * t.sin(),
                    radius_m * z,
                ));
            }
        }
    }
    out
}

type Placed = Vec<(Pose, Shape)>;

fn placed(o: &ObjectDef, pose: &Pose, joints: &BTreeMap<String, f64>) -> Placed {
    o.shapes_at(joints)
        .into_iter()
        .map(|(p, s)| (pose * p, s))
        .collect()
}

/// Smallest signed distance from sampled surface points of either side to the other side:
/// negative when they interpenetrate, else about their clearance.
fn clearance(a: &Placed, b: &Placed) -> f64 {
    let one_way = |a: &Placed, b: &Placed| {
        let mut best = f64::INFINITY;
        for (pa, sa) in a {
            for p in surface_points(sa) {
                let w = pa * p;
                for (pb, sb) in b {
                    best = best.min(sb.signed_distance(&(pb.inverse() * w)));
                }
            }
        }
        best
    };
    one_way(a, b).min(one_way(b, a))
}

fn none() -> BTreeMap<String, f64> {
    BTreeMap::new()
}

#[test]
fn grids_merge_into_boxes_covering_exactly_their_cells() {
    let t = load("three_piece_assembly");
    for (name, cells) in [("base", 16), ("piece_1", 19), ("piece_2", 17)] {
        let o = t.object(name).unwrap();
        let g = &o.grids[0];
        assert_eq!(g.cells().len(), cells, "{name}");
        let boxes = g.boxes();
        assert!(
            boxes.len() < cells,
            "{name}: {} boxes for {cells} cells",
            boxes.len()
        );
        let u = g.unit_half_m;
        let volume: f64 = boxes
            .iter()
            .map(|(_, s)| match s {
                Shape::Cuboid { half_extents_m: h } => 8.0 * h.x * h.y * h.z,
                _ => panic!("grids are boxes"),
            })
            .sum();
        assert!(
            (volume - cells as f64 * 8.0 * u * u * u).abs() < 1e-12,
            "{name}: no overlap, no gap"
        );
        let inside = |p: &Point3<f64>| {
            boxes
                .iter()
                .filter(|(bp, s)| s.signed_distance(&(bp.inverse() * p)) < 0.0)
                .count()
        };
        // Every solid cell's centre is in exactly one box, every empty cell's in none.
        let solid = g.cells();
        for l in 0..g.layers.len() {
            for r in 0..g.layers[0].len() {
                for c in 0..g.layers[0][0].len() {
                    let p = g.cell_center(l, r, c);
                    let want = usize::from(solid.contains(&[l, r, c]));
                    assert_eq!(inside(&p), want, "{name} cell {l} {r} {c}");
                }
            }
        }
    }
    // The base: 0.19 square, a 0.114 square hole through it; row 0 is +y, column 0 is -x.
    let base = t.object("base").unwrap();
    let g = &base.grids[0];
    let c = g.cell_center(0, 0, 0);
    assert!((c.x + 0.076).abs() < 1e-12 && (c.y - 0.076).abs() < 1e-12 && c.z.abs() < 1e-12);
    let boxes = base.shapes();
    let hit = |p: Point3<f64>| {
        boxes
            .iter()
            .any(|(bp, s)| s.signed_distance(&(bp.inverse() * p)) < 0.0)
    };
    assert!(!hit(Point3::new(0.056, 0.056, 0.0)), "inside the hole");
    assert!(hit(Point3::new(0.058, 0.0, 0.0)), "in the wall");
    assert!(!hit(Point3::new(0.096, 0.0, 0.0)), "outside");
}

#[test]
fn tubes_leave_the_bore_free_and_the_wall_without_gaps() {
    let coffee = load("coffee");
    let tool = load("tool_hang");
    for (o, k) in [
        (coffee.object("coffee_machine").unwrap(), 0),
        (tool.object("tool").unwrap(), 0),
        (tool.object("tool").unwrap(), 1),
    ] {
        let tube = o.tubes[k];
        let boxes = tube.boxes();
        assert_eq!(boxes.len(), tube.segments as usize);
        let centre = Point3::from(tube.xyz);
        let corner = tube.inner_radius_m / (std::f64::consts::PI / f64::from(tube.segments)).cos();
        let hit = |p: Point3<f64>| {
            boxes
                .iter()
                .any(|(bp, s)| s.signed_distance(&(bp.inverse() * p)) < 0.0)
        };
        for a in 0..720 {
            let t = std::f64::consts::TAU * f64::from(a) / 720.0;
            let dir = Vector3::new(t.cos(), t.sin(), 0.0);
            for z in [-0.9, 0.0, 0.9] {
                let zv = Vector3::new(0.0, 0.0, z * tube.half_length_m);
                // The bore: everything inside the inscribed circle is free.
                assert!(
                    !hit(centre + dir * (tube.inner_radius_m - 1e-6) + zv),
                    "{} bore",
                    o.name
                );
                // The wall: everything from the polygon's corners to the outer radius is solid.
                for f in [0.0, 0.5, 1.0] {
                    let r = corner + 1e-6 + f * (tube.outer_radius_m - corner - 2e-6);
                    assert!(
                        hit(centre + dir * r + zv),
                        "{} wall gap at {t} rad, r {r}",
                        o.name
                    );
                }
            }
        }
    }
    // The holder's bore holds the pod with at least 0.7 mm all round.
    let holder = coffee.object("coffee_machine").unwrap().tubes[0];
    assert!(holder.inner_radius_m - 0.0243 >= 0.0007 - 1e-12);
    // The wrench ring's bore (about the 21 mm: its flats within, its corners beyond) threads
    // over the frame's arm with the hook at its end, a face of its octagon on top, with room
    // above and below and beside: its flats farther apart than the arm and the hook are tall
    // (the arm box and the hook box, parts 0 and 2), and than the arm is wide.
    let ring = tool.object("tool").unwrap().tubes[0];
    let ring_corner = ring.inner_radius_m / (std::f64::consts::PI / 8.0).cos();
    assert!(2.0 * ring.inner_radius_m < 0.021 && 2.0 * ring_corner > 0.021);
    let frame = tool.object("frame").unwrap();
    let extent = |k: usize| match frame.parts[k] {
        task::PartDef::Box {
            half_extents_m: h,
            xyz,
            ..
        } => (xyz[2] - h[2], xyz[2] + h[2], h[1]),
        _ => panic!("the frame's part {k} is a box"),
    };
    let ((arm_bottom, _, arm_half_width), (_, hook_top, _)) = (extent(0), extent(2));
    let tall = hook_top - arm_bottom;
    assert!(
        2.0 * ring.inner_radius_m - tall >= 0.0002,
        "the ring's bore ({} across) over the arm and hook ({tall} tall)",
        2.0 * ring.inner_radius_m
    );
    assert!(ring.inner_radius_m * (std::f64::consts::PI / 8.0).tan() > arm_half_width);
}

#[test]
fn the_square_nut_fits_over_the_peg_only_when_aligned() {
    let t = load("square");
    let peg = t.object("square_peg").unwrap();
    let nut = t.object("square_nut").unwrap();
    let peg_p = placed(peg, &peg.pose.unwrap().pose(), &none());
    let at = |dx: f64, dy: f64| {
        let pose = pose_from_xyz_rpy([0.23 + dx, 0.10 + dy, t.table_top_z_m + 0.01], [0.0; 3]);
        placed(nut, &pose, &none())
    };
    let c = clearance(&at(0.0, 0.0), &peg_p);
    assert!((c - 0.00675).abs() < 1e-4, "clearance {c}");
    for (dx, dy) in [(0.0067, 0.0), (0.0, -0.0067), (0.005, 0.005)] {
        assert!(clearance(&at(dx, dy), &peg_p) > 0.0, "fits at {dx} {dy}");
    }
    for (dx, dy) in [(0.0075, 0.0), (0.0, -0.0075)] {
        assert!(
            clearance(&at(dx, dy), &peg_p) < 0.0,
            "hits the peg at {dx} {dy}"
        );
    }
    // The handle reaches 0.079 from the nut's centre.
    let reach = nut
        .shapes()
        .iter()
        .map(|(p, s)| s.max_along(p, &Vector3::x()))
        .fold(0.0, f64::max);
    assert!((reach - 0.079).abs() < 1e-12);
}

#[test]
fn the_pod_fits_the_holder_only_when_aligned_and_the_lid_closes_over_it() {
    let t = load("coffee");
    let machine = t.object("coffee_machine").unwrap();
    let pod = t.object("coffee_pod").unwrap();
    let m = machine.pose.unwrap().pose();
    let closed = BTreeMap::from([("lid_hinge".to_string(), 0.0)]);
    let open = BTreeMap::from([("lid_hinge".to_string(), 2.0943951023931953)]);
    let pod_at = |dx: f64, dy: f64, z: f64| {
        placed(
            pod,
            &(m * pose_from_xyz_rpy([-0.045 + dx, dy, z], [0.0; 3])),
            &none(),
        )
    };
    let rest_z = 0.096 + 0.0231;
    // Resting on the floor, centred: touching the floor, nothing else.
    let c = clearance(&pod_at(0.0, 0.0, rest_z), &placed(machine, &m, &closed));
    assert!(c > -1e-9 && c < 1e-6, "resting: {c}");
    // Lifted 1 mm: the wall is 0.7 mm away all round.
    let c = clearance(
        &pod_at(0.0, 0.0, rest_z + 0.001),
        &placed(machine, &m, &open),
    );
    assert!((c - 0.0007).abs() < 5e-5, "lateral clearance {c}");
    // 1.5 mm off the axis in any direction, the pod is in the wall: it cannot go in crooked.
    for k in 0..16 {
        let a = f64::from(k) * std::f64::consts::PI / 8.0;
        let c = clearance(
            &pod_at(0.0015 * a.cos(), 0.0015 * a.sin(), rest_z + 0.001),
            &placed(machine, &m, &open),
        );
        assert!(c < 0.0, "offset at {a} rad: {c}");
    }
    // The closed lid clears a pod pushed down (5.8 mm to spare) and hits one 1 mm proud.
    let c = clearance(&pod_at(0.0, 0.0, rest_z), &placed(machine, &m, &closed));
    assert!(c >= -1e-9);
    let proud = 0.148 - 0.0231 + 0.001;
    assert!(clearance(&pod_at(0.0, 0.0, proud), &placed(machine, &m, &closed)) < 0.0);
    assert!(clearance(&pod_at(0.0, 0.0, proud), &placed(machine, &m, &open)) > 0.0);
}

#[test]
fn the_lid_swings_over_its_range_without_entering_the_machine() {
    let t = load("coffee");
    let machine = t.object("coffee_machine").unwrap();
    let j = machine.joint("lid_hinge").unwrap();
    let body: Placed = machine.shapes();
    for k in 0..=24 {
        let q = j.range_rad[0] + (j.range_rad[1] - j.range_rad[0]) * f64::from(k) / 24.0;
        let link = j.link_pose(q);
        let lid: Placed = j.shapes().into_iter().map(|(p, s)| (link * p, s)).collect();
        let c = clearance(&lid, &body);
        assert!(c > -1e-9, "lid at {q} rad enters the machine by {c}");
        if k == 0 {
            assert!(c < 1e-6, "closed, the lid rests on the holder's rim ({c})");
        }
    }
    // Closed, the lid's underside site is over the holder axis at the rim's height.
    let s = BTreeMap::from([("lid_hinge".to_string(), 0.0)]);
    let (joint, site) = machine.site("lid_bottom").unwrap();
    let p = joint.unwrap().link_pose(s["lid_hinge"]) * site.pose();
    let v = p.translation.vector;
    assert!(
        (v.x + 0.045).abs() < 1e-9 && v.y.abs() < 1e-9 && (v.z - 0.148).abs() < 1e-9,
        "{v:?}"
    );
}

#[test]
fn the_pieces_fit_the_base_and_each_other_only_when_aligned() {
    let t = load("three_piece_assembly");
    let base = t.object("base").unwrap();
    let p1 = t.object("piece_1").unwrap();
    let p2 = t.object("piece_2").unwrap();
    let bz = base.pose.unwrap().xyz[2];
    let base_p = placed(base, &base.pose.unwrap().pose(), &none());
    let p1_at = |dx: f64, dy: f64| {
        placed(
            p1,
            &pose_from_xyz_rpy(
                [dx, dy, bz + 0.032],
                [0.0, 0.0, std::f64::consts::FRAC_PI_2],
            ),
            &none(),
        )
    };
    let c = clearance(&p1_at(0.0, 0.0), &base_p);
    assert!((c - 0.006).abs() < 1e-4, "piece 1 in the hole: {c}");
    assert!(clearance(&p1_at(0.0065, 0.0), &base_p) < 0.0);
    assert!(clearance(&p1_at(0.0, -0.0065), &base_p) < 0.0);
    // Piece 1 stands on the table (bottom at the table top) and 3 cm proud of the base.
    let low = p1.lowest_z_m(
        &pose_from_xyz_rpy([0.0, 0.0, bz + 0.032], [0.0; 3]),
        &none(),
    );
    assert!((low - t.table_top_z_m).abs() < 1e-12);
    // Piece 2 over piece 1's knob: resting on piece 1 without entering it, 3 mm around the
    // knob; 3.5 mm off, the ring hits the knob.
    let inserted = p1_at(0.0, 0.0);
    let p2_at = |dx: f64, dy: f64, dz: f64| {
        placed(
            p2,
            &pose_from_xyz_rpy(
                [dx, dy, bz + 0.089 + dz],
                [0.0, 0.0, std::f64::consts::FRAC_PI_2],
            ),
            &none(),
        )
    };
    let c = clearance(&p2_at(0.0, 0.0, 0.0), &inserted);
    assert!(c > -1e-9 && c < 1e-6, "piece 2 resting on piece 1: {c}");
    let c = clearance(&p2_at(0.0, 0.0, 0.004), &inserted);
    assert!((c - 0.003).abs() < 1e-4, "around the knob: {c}");
    assert!(clearance(&p2_at(0.0035, 0.0, 0.0), &inserted) < 0.0);
    assert!(
        clearance(&p2_at(0.0, 0.0, 0.0), &base_p) > 0.01,
        "piece 2 clears the base"
    );
}

#[test]
fn the_frame_rod_fits_the_stand_column_and_the_ring_rests_on_the_hook() {
    let t = load("tool_hang");
    let stand = t.object("stand").unwrap();
    let frame = t.object("frame").unwrap();
    let tool = t.object("tool").unwrap();
    let s = stand.pose.unwrap().pose();
    let stand_p = placed(stand, &s, &none());
    let frame_pose =
        |dx: f64, dy: f64, dz: f64| s * pose_from_xyz_rpy([dx, 0.045 + dy, 0.18625 + dz], [0.0; 3]);
    // The rod down the column to the base: 2.25 mm around it, tip on the base plate.
    let c = clearance(
        &placed(frame, &frame_pose(0.0, 0.0, 0.0), &none()),
        &stand_p,
    );
    assert!(c > -1e-9 && c < 1e-6, "tip on the base: {c}");
    let c = clearance(
        &placed(frame, &frame_pose(0.0, 0.0, 0.003), &none()),
        &stand_p,
    );
    assert!((c - 0.00225).abs() < 1e-4, "rod in the cavity: {c}");
    assert!(
        clearance(
            &placed(frame, &frame_pose(0.0025, 0.0, 0.003), &none()),
            &stand_p
        ) < 0.0
    );
    assert!(
        clearance(
            &placed(frame, &frame_pose(0.0, -0.0025, 0.003), &none()),
            &stand_p
        ) < 0.0
    );
    // Fully in, its tip is 4.5 mm inside the 5 cm of the stand base the check allows.
    let st = t.sample_initial_state(0).unwrap();
    let mut st = st;
    st.poses.insert("frame".into(), frame_pose(0.0, 0.0, 0.0));
    let tip = t.point("frame.tip", &st).unwrap();
    let base = t.point("stand.base", &st).unwrap();
    assert!(((tip - base).norm() - 0.045f64.hypot(0.005)).abs() < 1e-9);
    // The wrench ring on the arm (its axis along the arm, handle hanging down): resting (its
    // upper wall on the arm), the hole centre is 5.95 mm below the arm's axis, inside the
    // 6.75 mm check.
    let f = frame_pose(0.0, 0.0, 0.0);
    let frame_p = placed(frame, &f, &none());
    let ring_at = |below: f64| {
        let x = f.rotation * Vector3::z();
        let z = f.rotation * Vector3::x();
        let y = z.cross(&x);
        let rot = nalgebra::UnitQuaternion::from_rotation_matrix(
            &nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[
                x, y, z,
            ])),
        );
        let hole = f * Point3::new(0.0765, 0.0, -below);
        let origin = hole - rot * Vector3::new(0.094, 0.0, 0.0);
        let pose = Pose::from_parts(nalgebra::Translation3::from(origin.coords), rot);
        let ring: Placed = tool.tubes[0]
            .boxes()
            .into_iter()
            .map(|(p, s)| (pose * p, s))
            .collect();
        clearance(&ring, &frame_p)
    };
    let rest = 0.0105 * (std::f64::consts::PI / 8.0).cos() - 0.00375;
    assert!((rest - 0.00595).abs() < 1e-4);
    assert!(ring_at(rest - 0.0002) > 0.0, "resting just clear");
    assert!(ring_at(rest + 0.0002) < 0.0, "the ring cannot hang lower");
    // Centred on the arm: 4.4 mm of play round the arm, 3.75 mm to the end of the grip.
    let c = ring_at(0.0);
    assert!((c - 0.00375).abs() < 1e-4, "centred on the arm: {c}");
}
