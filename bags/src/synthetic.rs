//! Synthetic CDR messages of the standard types the recorder sees, for tests and the benchmark.
//!
//! The bytes are what a ROS 2 publisher puts on the wire (little-endian CDR with its 4-byte
//! encapsulation header), so bags written from them deserialize in any ROS 2 tool.

/// Little-endian plain CDR serializer (XCDR1, as ROS 2 uses).
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl CdrWriter {
    /// Starts a message with the CDR_LE encapsulation header.
    pub fn new() -> Self {
        Self {
            buf: vec![0, 1, 0, 0],
        }
    }

    fn align(&mut self, n: usize) {
        // Alignment counts from the end of the encapsulation header.
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }

    /// A `uint8`/`bool`.
    pub fn u8(&mut self, v: u8) -> &mut Self {
        self.buf.push(v);
        self
    }

    /// A `uint32`.
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// An `int32`.
    pub fn i32(&mut self, v: i32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// A `float64`.
    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// A `string`.
    pub fn string(&mut self, s: &str) -> &mut Self {
        self.u32(u32::try_from(s.len() + 1).unwrap_or(u32::MAX));
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        self
    }

    /// A sequence length.
    pub fn len(&mut self, n: usize) -> &mut Self {
        self.u32(u32::try_from(n).unwrap_or(u32::MAX))
    }

    /// A `uint8[]`.
    pub fn bytes(&mut self, data: &[u8]) -> &mut Self {
        self.len(data.len());
        self.buf.extend_from_slice(data);
        self
    }

    /// A `float64[]`.
    pub fn f64s(&mut self, data: &[f64]) -> &mut Self {
        self.len(data.len());
        for &v in data {
            self.f64(v);
        }
        self
    }

    /// A `std_msgs/Header`.
    pub fn header(&mut self, stamp_ns: u64, frame_id: &str) -> &mut Self {
        self.i32(i32::try_from(stamp_ns / 1_000_000_000).unwrap_or(i32::MAX));
        self.u32(u32::try_from(stamp_ns % 1_000_000_000).unwrap_or(0));
        self.string(frame_id)
    }

    /// The finished bytes.
    pub fn finish(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.buf)
    }
}

/// A `sensor_msgs/JointState` of the Panda's 9 joints (7 arm + 2 finger), `seq` in position 0.
pub fn joint_state(stamp_ns: u64, seq: u64) -> Vec<u8> {
    const NAMES: [&str; 9] = [
        "panda_joint1",
        "panda_joint2",
        "panda_joint3",
        "panda_joint4",
        "panda_joint5",
        "panda_joint6",
        "panda_joint7",
        "panda_finger_joint1",
        "panda_finger_joint2",
    ];
    let mut w = CdrWriter::new();
    w.header(stamp_ns, "panda_link0").len(NAMES.len());
    for n in NAMES {
        w.string(n);
    }
    let mut position = [0.1; 9];
    position[0] = seq as f64;
    w.f64s(&position).f64s(&[0.0; 9]).f64s(&[0.0; 9]);
    w.finish()
}

/// A `sensor_msgs/Image`, `rgb8`, filled with a pattern depending on `seq`.
pub fn image(stamp_ns: u64, seq: u64, width: u32, height: u32) -> Vec<u8> {
    let step = width * 3;
    let data: Vec<u8> = (0..(step * height) as u64)
        .map(|i| (i.wrapping_mul(31) ^ seq) as u8)
        .collect();
    let mut w = CdrWriter::new();
    w.header(stamp_ns, "camera")
        .u32(height)
        .u32(width)
        .string("rgb8")
        .u8(0)
        .u32(step)
        .bytes(&data);
    w.finish()
}

/// A `sensor_msgs/PointCloud2` with float32 x, y, z and packed rgb (16 bytes a point).
pub fn point_cloud(stamp_ns: u64, seq: u64, width: u32, height: u32) -> Vec<u8> {
    let point_step = 16u32;
    let mut data = Vec::with_capacity((width * height * point_step) as usize);
    for i in 0..width * height {
        let x = (i % width) as f32 * 0.001;
        let y = (i / width) as f32 * 0.001;
        let z = 1.0f32 + (seq % 7) as f32 * 0.01;
        for v in [x, y, z] {
            data.extend_from_slice(&v.to_le_bytes());
        }
        data.extend_from_slice(&(0x0080_4020u32 ^ i).to_le_bytes());
    }
    let mut w = CdrWriter::new();
    w.header(stamp_ns, "camera").u32(height).u32(width).len(4);
    for (k, name) in ["x", "y", "z", "rgb"].iter().enumerate() {
        // datatype 7 = FLOAT32, count 1.
        w.string(name).u32(4 * k as u32).u8(7).u32(1);
    }
    w.u8(0)
        .u32(point_step)
        .u32(point_step * width)
        .bytes(&data)
        .u8(1);
    w.finish()
}

/// A `std_msgs/String`.
pub fn string(s: &str) -> Vec<u8> {
    CdrWriter::new().string(s).finish()
}

/// The kind of a [`FleetMix`] topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// `sensor_msgs/JointState` at 100 Hz.
    JointState,
    /// `sensor_msgs/Image` at 20 Hz.
    Image,
    /// `sensor_msgs/PointCloud2` at 1 Hz.
    Cloud,
}

impl Kind {
    /// The ROS type name.
    pub fn type_name(self) -> &'static str {
        match self {
            Kind::JointState => "sensor_msgs/msg/JointState",
            Kind::Image => "sensor_msgs/msg/Image",
            Kind::Cloud => "sensor_msgs/msg/PointCloud2",
        }
    }

    /// Publication period in 10 ms ticks.
    pub fn period_ticks(self) -> u64 {
        match self {
            Kind::JointState => 1,
            Kind::Image => 5,
            Kind::Cloud => 100,
        }
    }
}

/// The recorded load of a fleet: per robot, joint states at 100 Hz, front and wrist images at
/// 20 Hz and a point cloud at 1 Hz, on the topic names of the system design.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FleetMix {
    /// Number of robots.
    pub robots: usize,
    /// Image width and height in pixels (84 in simulation).
    pub image_size: (u32, u32),
    /// Cloud width and height in points (640 × 480).
    pub cloud_size: (u32, u32),
}

/// The mix's time step: 10 ms.
pub const TICK_NS: u64 = 10_000_000;

impl FleetMix {
    /// 6 robots, 84×84 images, 640×480 clouds.
    pub fn paper_fleet() -> Self {
        Self {
            robots: 6,
            image_size: (84, 84),
            cloud_size: (640, 480),
        }
    }

    /// Topic names and kinds, robot by robot.
    pub fn topics(&self) -> Vec<(String, Kind)> {
        (0..self.robots)
            .flat_map(|r| {
                [
                    (format!("/robot_{r}/joint_states"), Kind::JointState),
                    (format!("/robot_{r}/camera/front/image_raw"), Kind::Image),
                    (format!("/robot_{r}/camera/wrist/image_raw"), Kind::Image),
                    (format!("/robot_{r}/camera/front/points"), Kind::Cloud),
                ]
            })
            .collect()
    }

    /// A message of `kind` with stamp `stamp_ns`; `seq` varies its content.
    pub fn message(&self, kind: Kind, stamp_ns: u64, seq: u64) -> Vec<u8> {
        match kind {
            Kind::JointState => joint_state(stamp_ns, seq),
            Kind::Image => image(stamp_ns, seq, self.image_size.0, self.image_size.1),
            Kind::Cloud => point_cloud(stamp_ns, seq, self.cloud_size.0, self.cloud_size.1),
        }
    }
}
