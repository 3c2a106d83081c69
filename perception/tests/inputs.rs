//! Cloud input: every supported layout parses to the same cloud, and every bad input gives
//! its own error variant.

use perception::cloud::{parse_pointcloud2, CloudLayout, Datatype, PointField};
use perception::pipeline::{Pipeline, PipelineParams, TablePrior};
use perception::{Cloud, PerceptionError};

fn sample_cloud() -> Cloud {
    let mut c = Cloud::with_capacity(6);
    for (i, p) in [
        [0.1f32, 0.2, 1.0],
        [f32::NAN, f32::NAN, f32::NAN],
        [-0.3, 0.05, 0.9],
        [0.0, 0.0, 1.2],
        [0.2, -0.1, 1.1],
        [0.01, 0.02, 0.8],
    ]
    .iter()
    .enumerate()
    {
        c.push(*p, [10 * i as u8, 200 - 7 * i as u8, 33 + i as u8]);
    }
    c.width = 3;
    c.height = 2;
    c
}

/// Writes `cloud` with an arbitrary layout: fields at the given offsets, `point_step`, row
/// padding and endianness; `color` says how colour is stored.
#[derive(Clone, Copy)]
enum ColorMode {
    PackedRgbFloat,
    RgbaUint32,
    SeparateU8,
    SeparateF32,
    None,
}

fn encode(
    cloud: &Cloud,
    order: [&str; 3],
    point_step: u32,
    row_pad: u32,
    big: bool,
    color: ColorMode,
) -> (CloudLayout, Vec<u8>) {
    // Coordinates at 4-byte slots in `order`, after a 4-byte pad; colour after them.
    let mut fields: Vec<PointField> = order
        .iter()
        .enumerate()
        .map(|(k, n)| PointField::new(n, 4 + 4 * k as u32, Datatype::Float32))
        .collect();
    match color {
        ColorMode::PackedRgbFloat => fields.push(PointField::new("rgb", 16, Datatype::Float32)),
        ColorMode::RgbaUint32 => fields.push(PointField::new("rgba", 16, Datatype::Uint32)),
        ColorMode::SeparateU8 => {
            for (k, n) in ["b", "g", "r"].iter().enumerate() {
                fields.push(PointField::new(n, 16 + k as u32, Datatype::Uint8));
            }
        }
        ColorMode::SeparateF32 => {
            for (k, n) in ["r", "g", "b"].iter().enumerate() {
                fields.push(PointField::new(n, 20 + 4 * k as u32, Datatype::Float32));
            }
        }
        ColorMode::None => {}
    }
    fields.reverse(); // any field order
    let (w, h) = (cloud.width, cloud.height);
    let row_step = w as u32 * point_step + row_pad;
    let mut data = vec![0xAAu8; (row_step * h as u32) as usize];
    let put4 = |data: &mut Vec<u8>, at: usize, v: [u8; 4]| {
        let v = if big { [v[3], v[2], v[1], v[0]] } else { v };
        data[at..at + 4].copy_from_slice(&v);
    };
    for r in 0..h {
        for c in 0..w {
            let i = r * w + c;
            let base = r * row_step as usize + c * point_step as usize;
            let p = cloud.point(i);
            for (k, n) in order.iter().enumerate() {
                let v = match *n {
                    "x" => p[0],
                    "y" => p[1],
                    _ => p[2],
                };
                put4(&mut data, base + 4 + 4 * k, v.to_le_bytes());
            }
            let [cr, cg, cb] = cloud.color(i);
            let packed = (u32::from(cr) << 16) | (u32::from(cg) << 8) | u32::from(cb);
            match color {
                ColorMode::PackedRgbFloat => {
                    put4(&mut data, base + 16, f32::from_bits(packed).to_le_bytes())
                }
                ColorMode::RgbaUint32 => {
                    put4(&mut data, base + 16, (packed | 0xFF00_0000).to_le_bytes())
                }
                ColorMode::SeparateU8 => data[base + 16..base + 19].copy_from_slice(&[cb, cg, cr]),
                ColorMode::SeparateF32 => {
                    for (k, ch) in [cr, cg, cb].iter().enumerate() {
                        put4(
                            &mut data,
                            base + 20 + 4 * k,
                            (f32::from(*ch) / 255.0).to_le_bytes(),
                        );
                    }
                }
                ColorMode::None => {}
            }
        }
    }
    let layout = CloudLayout {
        width: w as u32,
        height: h as u32,
        fields,
        is_bigendian: big,
        point_step,
        row_step,
    };
    (layout, data)
}

fn same_points(a: &Cloud, b: &Cloud) -> bool {
    a.len() == b.len()
        && (0..a.len()).all(|i| {
            a.point(i)
                .iter()
                .zip(b.point(i))
                .all(|(x, y)| x.to_bits() == y.to_bits())
        })
}

#[test]
fn every_layout_decodes_to_the_same_cloud() {
    let c = sample_cloud();
    for order in [["x", "y", "z"], ["z", "x", "y"], ["y", "z", "x"]] {
        for big in [false, true] {
            for pad in [0, 12] {
                for color in [
                    ColorMode::PackedRgbFloat,
                    ColorMode::RgbaUint32,
                    ColorMode::SeparateU8,
                    ColorMode::SeparateF32,
                    ColorMode::None,
                ] {
                    let (layout, data) = encode(&c, order, 32, pad, big, color);
                    let p = parse_pointcloud2(&layout, &data).unwrap();
                    assert!(same_points(&p, &c), "{order:?} big={big} pad={pad}");
                    assert_eq!((p.width, p.height), (3, 2));
                    if matches!(color, ColorMode::None) {
                        assert!(!p.has_color);
                    } else {
                        assert!(p.has_color);
                        assert_eq!(p.r, c.r);
                        assert_eq!(p.g, c.g);
                        assert_eq!(p.b, c.b);
                    }
                }
            }
        }
    }
    // The standard layout round-trips, and an unorganised cloud stays unorganised.
    let (layout, data) = c.to_pointcloud2();
    assert!(same_points(&parse_pointcloud2(&layout, &data).unwrap(), &c));
    let mut flat = c.clone();
    flat.width = 6;
    flat.height = 1;
    let (layout, data) = flat.to_pointcloud2();
    assert!(!parse_pointcloud2(&layout, &data).unwrap().is_organised());
}

#[test]
fn float64_coordinates_are_accepted() {
    let layout = CloudLayout {
        width: 1,
        height: 1,
        fields: vec![
            PointField::new("x", 0, Datatype::Float64),
            PointField::new("y", 8, Datatype::Float64),
            PointField::new("z", 16, Datatype::Float64),
        ],
        is_bigendian: false,
        point_step: 24,
        row_step: 24,
    };
    let mut data = Vec::new();
    for v in [1.5f64, -0.25, 2.0] {
        data.extend_from_slice(&v.to_le_bytes());
    }
    assert_eq!(
        parse_pointcloud2(&layout, &data).unwrap().point(0),
        [1.5, -0.25, 2.0]
    );
}

#[test]
fn bad_inputs_give_their_own_errors() {
    let c = sample_cloud();
    let (layout, data) = c.to_pointcloud2();

    let mut empty = layout.clone();
    empty.width = 0;
    assert_eq!(
        parse_pointcloud2(&empty, &[]),
        Err(PerceptionError::EmptyCloud)
    );

    let mut nan = Cloud::with_capacity(3);
    for _ in 0..3 {
        nan.push([f32::NAN; 3], [0; 3]);
    }
    let (l, d) = nan.to_pointcloud2();
    assert_eq!(
        parse_pointcloud2(&l, &d),
        Err(PerceptionError::AllNan { points: 3 })
    );

    let mut no_z = layout.clone();
    no_z.fields.retain(|f| f.name != "z");
    assert_eq!(
        parse_pointcloud2(&no_z, &data),
        Err(PerceptionError::MissingField { field: "z".into() })
    );

    let mut beyond = layout.clone();
    beyond.fields[3].offset = 14; // rgb would end at byte 18 of a 16-byte point
    assert!(matches!(
        parse_pointcloud2(&beyond, &data),
        Err(PerceptionError::BadLayout { .. })
    ));

    assert!(matches!(
        parse_pointcloud2(&layout, &data[..data.len() - 1]),
        Err(PerceptionError::BadLayout { .. })
    ));

    let mut short_rows = layout.clone();
    short_rows.row_step -= 16;
    assert!(matches!(
        parse_pointcloud2(&short_rows, &data),
        Err(PerceptionError::BadLayout { .. })
    ));

    let mut bad_type = layout.clone();
    bad_type.fields[0].datatype = 42;
    assert!(matches!(
        parse_pointcloud2(&bad_type, &data),
        Err(PerceptionError::BadLayout { .. })
    ));

    let mut zero_step = layout.clone();
    zero_step.point_step = 0;
    assert!(matches!(
        parse_pointcloud2(&zero_step, &data),
        Err(PerceptionError::BadLayout { .. })
    ));
}

#[test]
fn pipeline_errors_on_clouds_without_a_table() {
    let table = TablePrior {
        top_z_m: 0.8,
        center_xy_m: [0.0, 0.0],
        size_xy_m: [0.8, 0.8],
    };
    let pipeline = Pipeline::new(
        perception::synth::task_models(perception::synth::Task::StackThree),
        PipelineParams::default(),
    );
    let eye = nalgebra::Isometry3::identity();
    // Nothing in front of the camera falls in the workspace box (it is 0.8 m below it).
    let c = sample_cloud();
    assert!(matches!(
        pipeline.estimate(&c, &eye, &table),
        Err(PerceptionError::NoPlane { .. })
    ));
    // A camera over the table that sees only a vertical wall: points in the workspace, no
    // horizontal plane at the table height.
    let mut wall = Cloud::with_capacity(4000);
    let mut rng = perception::util::Rng::new(1);
    for _ in 0..4000 {
        wall.push(
            [
                0.1,
                rng.range(-0.3, 0.3) as f32,
                rng.range(0.78, 1.05) as f32,
            ],
            [90, 90, 90],
        );
    }
    assert!(matches!(
        pipeline.estimate(&wall, &eye, &table),
        Err(PerceptionError::NoPlane { .. })
    ));
    // Empty and all-NaN clouds.
    assert_eq!(
        pipeline
            .estimate(&Cloud::default(), &eye, &table)
            .unwrap_err(),
        PerceptionError::EmptyCloud
    );
    let mut nan = Cloud::with_capacity(2);
    nan.push([f32::NAN; 3], [0; 3]);
    assert!(matches!(
        pipeline.estimate(&nan, &eye, &table),
        Err(PerceptionError::AllNan { .. })
    ));
}
