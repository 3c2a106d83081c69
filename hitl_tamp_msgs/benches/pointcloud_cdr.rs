//! CDR serialization speed of a 5 MB `sensor_msgs/PointCloud2`: the generated type (whose
//! `uint8[] data` goes through the bulk `byte_seq` path) against ros2-interfaces-jazzy-serde's
//! (plain `Vec<u8>`, serialized element by element).
//!
//! `cargo bench -p hitl_tamp_msgs --bench pointcloud_cdr [-- --iterations N]`; prints one line
//! per case and, as its last line, one JSON object with the figures (median times in ms and
//! throughput in MB/s). A benchmark, not a test: it asserts only that both encodings agree.

use std::time::Instant;

use byteorder::LittleEndian;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde as jazzy;
use hitl_tamp_msgs::std_ext::sensor_msgs::msg as ext;
use serde::{de::DeserializeOwned, Serialize};

const WIDTH: u32 = 640;
const HEIGHT: u32 = 512;
const POINT_STEP: u32 = 16;

fn fields() -> Vec<(&'static str, u32, u8)> {
    vec![
        ("x", 0, ext::PointField::FLOAT32),
        ("y", 4, ext::PointField::FLOAT32),
        ("z", 8, ext::PointField::FLOAT32),
        ("rgb", 12, ext::PointField::FLOAT32),
    ]
}

fn payload() -> Vec<u8> {
    let len = (WIDTH * HEIGHT * POINT_STEP) as usize;
    // Deterministic, not all-equal bytes.
    (0..len)
        .map(|i| (i.wrapping_mul(2654435761) >> 13) as u8)
        .collect()
}

fn fast_cloud(data: Vec<u8>) -> ext::PointCloud2 {
    ext::PointCloud2 {
        header: jazzy::std_msgs::msg::Header {
            stamp: jazzy::builtin_interfaces::msg::Time {
                sec: 12,
                nanosec: 345,
            },
            frame_id: "camera_front_optical".into(),
        },
        height: HEIGHT,
        width: WIDTH,
        fields: fields()
            .into_iter()
            .map(|(name, offset, datatype)| ext::PointField {
                name: name.into(),
                offset,
                datatype,
                count: 1,
            })
            .collect(),
        is_bigendian: false,
        point_step: POINT_STEP,
        row_step: POINT_STEP * WIDTH,
        data,
        is_dense: true,
    }
}

fn plain_cloud(data: Vec<u8>) -> jazzy::sensor_msgs::msg::PointCloud2 {
    let fast = fast_cloud(Vec::new());
    jazzy::sensor_msgs::msg::PointCloud2 {
        header: fast.header,
        height: fast.height,
        width: fast.width,
        fields: fast
            .fields
            .into_iter()
            .map(|f| jazzy::sensor_msgs::msg::PointField {
                name: f.name,
                offset: f.offset,
                datatype: f.datatype,
                count: f.count,
            })
            .collect(),
        is_bigendian: fast.is_bigendian,
        point_step: fast.point_step,
        row_step: fast.row_step,
        data,
        is_dense: fast.is_dense,
    }
}

fn median_ms(mut samples: Vec<f64>) -> f64 {
    samples.sort_by(f64::total_cmp);
    samples[samples.len() / 2]
}

struct Figures {
    serialize_ms: f64,
    deserialize_ms: f64,
    bytes: usize,
}

fn measure<T: Serialize + DeserializeOwned>(value: &T, iterations: usize) -> (Figures, Vec<u8>) {
    let mut ser = Vec::with_capacity(iterations);
    let mut de = Vec::with_capacity(iterations);
    let mut encoded = Vec::new();
    for _ in 0..iterations {
        let t = Instant::now();
        encoded = cdr_encoding::to_vec::<T, LittleEndian>(value).expect("serialize");
        ser.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        let (decoded, _) =
            cdr_encoding::from_bytes::<T, LittleEndian>(&encoded).expect("deserialize");
        de.push(t.elapsed().as_secs_f64() * 1e3);
        std::hint::black_box(decoded);
    }
    (
        Figures {
            serialize_ms: median_ms(ser),
            deserialize_ms: median_ms(de),
            bytes: encoded.len(),
        },
        encoded,
    )
}

fn main() {
    let mut iterations = 20usize;
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        if arg == "--iterations" {
            iterations = args
                .next()
                .and_then(|v| v.parse().ok())
                .filter(|n| *n > 0)
                .expect("--iterations needs a positive integer");
        }
        // `cargo bench` passes `--bench`; other flags are ignored.
    }

    let data = payload();
    let fast = fast_cloud(data.clone());
    let plain = plain_cloud(data);
    let (fast_fig, fast_bytes) = measure(&fast, iterations);
    let (plain_fig, plain_bytes) = measure(&plain, iterations);
    assert_eq!(fast_bytes, plain_bytes, "both encodings must be identical");

    let mb = fast_fig.bytes as f64 / 1e6;
    for (name, f) in [("fast_path", &fast_fig), ("plain_vec_u8", &plain_fig)] {
        println!(
            "{name:>13}: serialize {:8.3} ms ({:8.1} MB/s)   deserialize {:8.3} ms ({:8.1} MB/s)",
            f.serialize_ms,
            mb / (f.serialize_ms / 1e3),
            f.deserialize_ms,
            mb / (f.deserialize_ms / 1e3),
        );
    }
    println!(
        "{{\"bench\":\"pointcloud2_cdr\",\"cdr_bytes\":{},\"iterations\":{iterations},\
         \"fast_serialize_ms\":{:.4},\"fast_deserialize_ms\":{:.4},\
         \"plain_serialize_ms\":{:.4},\"plain_deserialize_ms\":{:.4},\
         \"fast_serialize_mb_per_s\":{:.1},\"fast_deserialize_mb_per_s\":{:.1},\
         \"plain_serialize_mb_per_s\":{:.1},\"plain_deserialize_mb_per_s\":{:.1}}}",
        fast_fig.bytes,
        fast_fig.serialize_ms,
        fast_fig.deserialize_ms,
        plain_fig.serialize_ms,
        plain_fig.deserialize_ms,
        mb / (fast_fig.serialize_ms / 1e3),
        mb / (fast_fig.deserialize_ms / 1e3),
        mb / (plain_fig.serialize_ms / 1e3),
        mb / (plain_fig.deserialize_ms / 1e3),
    );
}
