//! Cloud input: a `sensor_msgs/PointCloud2`-style byte buffer parsed into [`Cloud`], a plain
//! struct-of-arrays cloud.
//!
//! The layout description ([`CloudLayout`], [`PointField`]) mirrors the ROS message fields without
//! depending on any ROS crate: a node converts its message into these at its edge.
//!
//! Supported: any field order and padding, little- or big-endian data, `x`/`y`/`z` of any numeric
//! datatype, colour as a packed `rgb` (FLOAT32 whose bits are `0x00RRGGBB`, as PCL writes it, or
//! UINT32), a packed `rgba` UINT32 (`0xAARRGGBB`), or separate `r`/`g`/`b` fields (UINT8 0–255
//! or FLOAT32/FLOAT64 0–1). Organised clouds (height > 1) keep their NaN points so pixel indices
//! stay valid; every later stage skips non-finite points.

use crate::PerceptionError;

/// A `sensor_msgs/PointField` datatype code.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Datatype {
    /// `INT8 = 1`.
    Int8 = 1,
    /// `UINT8 = 2`.
    Uint8 = 2,
    /// `INT16 = 3`.
    Int16 = 3,
    /// `UINT16 = 4`.
    Uint16 = 4,
    /// `INT32 = 5`.
    Int32 = 5,
    /// `UINT32 = 6`.
    Uint32 = 6,
    /// `FLOAT32 = 7`.
    Float32 = 7,
    /// `FLOAT64 = 8`.
    Float64 = 8,
}

impl Datatype {
    /// The datatype for a ROS code, `None` for unknown codes.
    pub fn from_code(code: u8) -> Option<Self> {
        Some(match code {
            1 => Self::Int8,
            2 => Self::Uint8,
            3 => Self::Int16,
            4 => Self::Uint16,
            5 => Self::Int32,
            6 => Self::Uint32,
            7 => Self::Float32,
            8 => Self::Float64,
            _ => return None,
        })
    }

    /// Size of one element in bytes.
    pub fn size_bytes(self) -> usize {
        match self {
            Self::Int8 | Self::Uint8 => 1,
            Self::Int16 | Self::Uint16 => 2,
            Self::Int32 | Self::Uint32 | Self::Float32 => 4,
            Self::Float64 => 8,
        }
    }
}

/// One field of a point, as in `sensor_msgs/PointField`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PointField {
    /// Field name (`x`, `y`, `z`, `rgb`, `rgba`, `r`, …).
    pub name: String,
    /// Byte offset of the field inside one point.
    pub offset: u32,
    /// ROS datatype code (1–8, see [`Datatype`]).
    pub datatype: u8,
    /// Number of elements (1 for scalars; 0 is read as 1, as several drivers write it).
    pub count: u32,
}

impl PointField {
    /// A scalar field.
    pub fn new(name: &str, offset: u32, datatype: Datatype) -> Self {
        Self {
            name: name.to_owned(),
            offset,
            datatype: datatype as u8,
            count: 1,
        }
    }
}

/// The layout of a `PointCloud2` buffer (everything but the data).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CloudLayout {
    /// Points per row (organised) or number of points (unorganised, `height == 1`).
    pub width: u32,
    /// Number of rows; 1 for an unorganised cloud.
    pub height: u32,
    /// The fields of one point, in any order.
    pub fields: Vec<PointField>,
    /// Whether multi-byte values are big-endian.
    pub is_bigendian: bool,
    /// Bytes per point.
    pub point_step: u32,
    /// Bytes per row (≥ `width × point_step`; rows may be padded).
    pub row_step: u32,
}

impl CloudLayout {
    /// The common layout of depth cameras and simulators: `x, y, z` FLOAT32 at 0, 4, 8 and a
    /// packed `rgb` FLOAT32 at 12; 16 bytes per point, little-endian.
    pub fn xyz_rgb_packed(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            fields: vec![
                PointField::new("x", 0, Datatype::Float32),
                PointField::new("y", 4, Datatype::Float32),
                PointField::new("z", 8, Datatype::Float32),
                PointField::new("rgb", 12, Datatype::Float32),
            ],
            is_bigendian: false,
            point_step: 16,
            row_step: 16 * width,
        }
    }
}

/// A coloured point cloud as a struct of arrays. All vectors have the same length.
///
/// Coordinates are metres in whatever frame the producer used (the camera's optical frame for a
/// parsed cloud, the world frame after [`crate::workspace::crop_to_world`]). Colour channels are
/// 0–255; a cloud without colour has them all 0 and `has_color == false`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Cloud {
    /// x coordinates, metres.
    pub x: Vec<f32>,
    /// y coordinates, metres.
    pub y: Vec<f32>,
    /// z coordinates, metres.
    pub z: Vec<f32>,
    /// Red, 0–255.
    pub r: Vec<u8>,
    /// Green, 0–255.
    pub g: Vec<u8>,
    /// Blue, 0–255.
    pub b: Vec<u8>,
    /// Width of the organised grid (`len()` for an unorganised cloud).
    pub width: usize,
    /// Height of the organised grid (1 for an unorganised cloud).
    pub height: usize,
    /// Whether the source had colour.
    pub has_color: bool,
}

impl Cloud {
    /// An empty unorganised cloud with room for `n` points.
    pub fn with_capacity(n: usize) -> Self {
        Self {
            x: Vec::with_capacity(n),
            y: Vec::with_capacity(n),
            z: Vec::with_capacity(n),
            r: Vec::with_capacity(n),
            g: Vec::with_capacity(n),
            b: Vec::with_capacity(n),
            width: 0,
            height: 1,
            has_color: true,
        }
    }

    /// Number of points (including non-finite ones of an organised cloud).
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// Whether the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Appends a point (keeps the cloud unorganised: `width = len`, `height = 1`).
    pub fn push(&mut self, p: [f32; 3], rgb: [u8; 3]) {
        self.x.push(p[0]);
        self.y.push(p[1]);
        self.z.push(p[2]);
        self.r.push(rgb[0]);
        self.g.push(rgb[1]);
        self.b.push(rgb[2]);
        self.width = self.x.len();
        self.height = 1;
    }

    /// Point `i`.
    #[inline]
    pub fn point(&self, i: usize) -> [f32; 3] {
        [self.x[i], self.y[i], self.z[i]]
    }

    /// Colour of point `i`.
    #[inline]
    pub fn color(&self, i: usize) -> [u8; 3] {
        [self.r[i], self.g[i], self.b[i]]
    }

    /// Whether point `i` has finite coordinates.
    #[inline]
    pub fn is_finite(&self, i: usize) -> bool {
        self.x[i].is_finite() && self.y[i].is_finite() && self.z[i].is_finite()
    }

    /// Number of points with finite coordinates.
    pub fn finite_count(&self) -> usize {
        (0..self.len()).filter(|&i| self.is_finite(i)).count()
    }

    /// Whether the cloud is organised (an image-shaped grid, `height > 1`).
    pub fn is_organised(&self) -> bool {
        self.height > 1
    }

    /// The points with the given indices, as an unorganised cloud.
    pub fn select(&self, indices: &[usize]) -> Cloud {
        let mut out = Cloud::with_capacity(indices.len());
        for &i in indices {
            out.push(self.point(i), self.color(i));
        }
        out.has_color = self.has_color;
        out
    }

    /// Serialises the cloud in the [`CloudLayout::xyz_rgb_packed`] layout (what a simulator or
    /// a depth-camera driver publishes). Returns the layout and the data bytes.
    pub fn to_pointcloud2(&self) -> (CloudLayout, Vec<u8>) {
        let (w, h) = if self.width * self.height == self.len() {
            (self.width, self.height)
        } else {
            (self.len(), 1)
        };
        let layout = CloudLayout::xyz_rgb_packed(w as u32, h as u32);
        let mut data = Vec::with_capacity(self.len() * 16);
        for i in 0..self.len() {
            data.extend_from_slice(&self.x[i].to_le_bytes());
            data.extend_from_slice(&self.y[i].to_le_bytes());
            data.extend_from_slice(&self.z[i].to_le_bytes());
            let packed =
                (u32::from(self.r[i]) << 16) | (u32::from(self.g[i]) << 8) | u32::from(self.b[i]);
            data.extend_from_slice(&f32::from_bits(packed).to_le_bytes());
        }
        (layout, data)
    }
}

/// How to read one field: where it is and how it is encoded.
#[derive(Clone, Copy)]
struct FieldReader {
    offset: usize,
    datatype: Datatype,
    big_endian: bool,
}

impl FieldReader {
    #[inline]
    fn bytes<const N: usize>(&self, point: &[u8]) -> [u8; N] {
        let mut a = [0u8; N];
        a.copy_from_slice(&point[self.offset..self.offset + N]);
        if self.big_endian {
            a.reverse();
        }
        a
    }

    /// The value as f64 (numeric conversion).
    #[inline]
    fn f64(&self, point: &[u8]) -> f64 {
        match self.datatype {
            Datatype::Int8 => f64::from(point[self.offset] as i8),
            Datatype::Uint8 => f64::from(point[self.offset]),
            Datatype::Int16 => f64::from(i16::from_le_bytes(self.bytes(point))),
            Datatype::Uint16 => f64::from(u16::from_le_bytes(self.bytes(point))),
            Datatype::Int32 => f64::from(i32::from_le_bytes(self.bytes(point))),
            Datatype::Uint32 => f64::from(u32::from_le_bytes(self.bytes(point))),
            Datatype::Float32 => f64::from(f32::from_le_bytes(self.bytes(point))),
            Datatype::Float64 => f64::from_le_bytes(self.bytes(point)),
        }
    }

    /// The value as f32, with a fast path for FLOAT32.
    #[inline]
    fn f32(&self, point: &[u8]) -> f32 {
        if self.datatype == Datatype::Float32 {
            f32::from_le_bytes(self.bytes(point))
        } else {
            self.f64(point) as f32
        }
    }

    /// The raw 32 bits (for packed colours stored as FLOAT32 or (U)INT32).
    #[inline]
    fn bits32(&self, point: &[u8]) -> u32 {
        u32::from_le_bytes(self.bytes(point))
    }
}

/// How colour is stored.
#[derive(Clone, Copy)]
enum ColorSource {
    None,
    /// `rgb` or `rgba` packed in 32 bits: `0x??RRGGBB`.
    Packed(FieldReader),
    /// Separate channels; `scale` maps the stored value to 0–255.
    Separate([FieldReader; 3], f64),
}

fn reader(layout: &CloudLayout, field: &PointField) -> Result<FieldReader, PerceptionError> {
    let datatype =
        Datatype::from_code(field.datatype).ok_or_else(|| PerceptionError::BadLayout {
            reason: format!(
                "field {:?} has unknown datatype {}",
                field.name, field.datatype
            ),
        })?;
    let size = datatype.size_bytes() * field.count.max(1) as usize;
    if field.offset as usize + size > layout.point_step as usize {
        return Err(PerceptionError::BadLayout {
            reason: format!(
                "field {:?} at offset {} ({} bytes) does not fit in point_step {}",
                field.name, field.offset, size, layout.point_step
            ),
        });
    }
    Ok(FieldReader {
        offset: field.offset as usize,
        datatype,
        big_endian: layout.is_bigendian,
    })
}

fn find<'a>(layout: &'a CloudLayout, name: &str) -> Option<&'a PointField> {
    layout.fields.iter().find(|f| f.name == name)
}

/// A validated buffer layout, ready to decode points.
#[derive(Clone, Copy)]
pub(crate) struct Decoder {
    xyz: [FieldReader; 3],
    color: ColorSource,
    width: usize,
    height: usize,
    step: usize,
    row_step: usize,
    /// Little-endian FLOAT32 coordinates and packed or no colour: no per-field dispatch.
    fast: bool,
}

impl Decoder {
    /// Validates `layout` against `data` (see [`parse_pointcloud2`] for the errors).
    pub(crate) fn new(layout: &CloudLayout, data: &[u8]) -> Result<Self, PerceptionError> {
        let (w, h) = (layout.width as usize, layout.height as usize);
        if w * h == 0 {
            return Err(PerceptionError::EmptyCloud);
        }
        if layout.point_step == 0 {
            return Err(PerceptionError::BadLayout {
                reason: "point_step is 0".into(),
            });
        }
        let step = layout.point_step as usize;
        let row_step = layout.row_step as usize;
        if row_step < w * step {
            return Err(PerceptionError::BadLayout {
                reason: format!("row_step {row_step} < width {w} × point_step {step}"),
            });
        }
        if data.len() != row_step * h {
            return Err(PerceptionError::BadLayout {
                reason: format!(
                    "data has {} bytes, row_step {row_step} × height {h} = {} expected",
                    data.len(),
                    row_step * h
                ),
            });
        }
        let mut xyz = Vec::with_capacity(3);
        for name in ["x", "y", "z"] {
            let f = find(layout, name)
                .ok_or_else(|| PerceptionError::MissingField { field: name.into() })?;
            xyz.push(reader(layout, f)?);
        }
        let xyz = [xyz[0], xyz[1], xyz[2]];
        let color = if let Some(f) = find(layout, "rgb").or_else(|| find(layout, "rgba")) {
            let r = reader(layout, f)?;
            if r.datatype.size_bytes() != 4 {
                return Err(PerceptionError::BadLayout {
                    reason: format!("packed colour field {:?} must be 4 bytes wide", f.name),
                });
            }
            ColorSource::Packed(r)
        } else if let (Some(fr), Some(fg), Some(fb)) =
            (find(layout, "r"), find(layout, "g"), find(layout, "b"))
        {
            let rs = [
                reader(layout, fr)?,
                reader(layout, fg)?,
                reader(layout, fb)?,
            ];
            let scale = match rs[0].datatype {
                Datatype::Float32 | Datatype::Float64 => 255.0,
                _ => 1.0,
            };
            ColorSource::Separate(rs, scale)
        } else {
            ColorSource::None
        };
        let fast = !layout.is_bigendian
            && xyz.iter().all(|r| r.datatype == Datatype::Float32)
            && !matches!(color, ColorSource::Separate(..));
        Ok(Self {
            xyz,
            color,
            width: w,
            height: h,
            step,
            row_step,
            fast,
        })
    }

    /// Whether the buffer has colour.
    pub(crate) fn has_color(&self) -> bool {
        !matches!(self.color, ColorSource::None)
    }

    /// Number of points.
    pub(crate) fn len(&self) -> usize {
        self.width * self.height
    }

    /// Calls `f(x, y, z, rgb)` for every point in row order (NaNs included).
    #[inline]
    pub(crate) fn for_each(&self, data: &[u8], mut f: impl FnMut(f32, f32, f32, [u8; 3])) {
        let (w, step, row_step) = (self.width, self.step, self.row_step);
        if self.fast {
            let [ox, oy, oz] = self.xyz.map(|r| r.offset);
            let oc = match self.color {
                ColorSource::Packed(c) => Some(c.offset),
                _ => None,
            };
            let rd = |p: &[u8], o: usize| [p[o], p[o + 1], p[o + 2], p[o + 3]];
            for row in 0..self.height {
                let row_data = &data[row * row_step..row * row_step + w * step];
                for point in row_data.chunks_exact(step) {
                    let x = f32::from_le_bytes(rd(point, ox));
                    let y = f32::from_le_bytes(rd(point, oy));
                    let z = f32::from_le_bytes(rd(point, oz));
                    let v = oc.map_or(0, |o| u32::from_le_bytes(rd(point, o)));
                    f(x, y, z, [(v >> 16) as u8, (v >> 8) as u8, v as u8]);
                }
            }
            return;
        }
        let [rx, ry, rz] = self.xyz;
        for row in 0..self.height {
            let row_data = &data[row * row_step..row * row_step + w * step];
            for point in row_data.chunks_exact(step) {
                let rgb = match self.color {
                    ColorSource::None => [0, 0, 0],
                    ColorSource::Packed(c) => {
                        let v = c.bits32(point);
                        [(v >> 16) as u8, (v >> 8) as u8, v as u8]
                    }
                    ColorSource::Separate(cs, scale) => {
                        let ch = |r: &FieldReader| {
                            (r.f64(point) * scale).round().clamp(0.0, 255.0) as u8
                        };
                        [ch(&cs[0]), ch(&cs[1]), ch(&cs[2])]
                    }
                };
                f(rx.f32(point), ry.f32(point), rz.f32(point), rgb);
            }
        }
    }
}

/// Parses a `PointCloud2`-style buffer into a [`Cloud`].
///
/// The result keeps the organisation (`width × height` points, NaNs where depth is missing).
///
/// # Errors
/// - [`PerceptionError::EmptyCloud`] for `width × height == 0`,
/// - [`PerceptionError::BadLayout`] for a field that does not fit in `point_step`, an unknown
///   datatype, a packed colour field that is not 4 bytes wide, `point_step == 0`,
///   `row_step < width × point_step`, or `data.len() != row_step × height`,
/// - [`PerceptionError::MissingField`] when `x`, `y` or `z` is not described,
/// - [`PerceptionError::AllNan`] when no point has finite coordinates.
pub fn parse_pointcloud2(layout: &CloudLayout, data: &[u8]) -> Result<Cloud, PerceptionError> {
    let dec = Decoder::new(layout, data)?;
    let n = dec.len();
    let mut cloud = Cloud {
        x: Vec::with_capacity(n),
        y: Vec::with_capacity(n),
        z: Vec::with_capacity(n),
        r: Vec::with_capacity(n),
        g: Vec::with_capacity(n),
        b: Vec::with_capacity(n),
        width: dec.width,
        height: dec.height,
        has_color: dec.has_color(),
    };
    let mut finite = 0usize;
    dec.for_each(data, |x, y, z, rgb| {
        finite += usize::from(x.is_finite() && y.is_finite() && z.is_finite());
        cloud.x.push(x);
        cloud.y.push(y);
        cloud.z.push(z);
        cloud.r.push(rgb[0]);
        cloud.g.push(rgb[1]);
        cloud.b.push(rgb[2]);
    });
    if finite == 0 {
        return Err(PerceptionError::AllNan { points: n });
    }
    Ok(cloud)
}
