//! Minimal PLY reading and writing for point clouds: the vertex element's scalar properties
//! (`x y z`, optionally `nx ny nz` and `red green blue`), in `ascii`, `binary_little_endian` or
//! `binary_big_endian` format. Elements after the vertices (faces) are ignored.

use std::io::Write;
use std::path::Path;

use crate::PerceptionError;

/// The vertex data of a PLY file.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PlyPoints {
    /// Positions (x, y, z), in the file's units (metres here).
    pub points: Vec<[f32; 3]>,
    /// Normals (nx, ny, nz), when the file has them.
    pub normals: Option<Vec<[f32; 3]>>,
    /// Colours (red, green, blue; 0–255), when the file has them.
    pub colors: Option<Vec<[u8; 3]>>,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Format {
    Ascii,
    Le,
    Be,
}

#[derive(Clone, Copy)]
enum Ty {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Ty {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }
    fn read(self, b: &[u8], be: bool) -> f64 {
        let mut a = [0u8; 8];
        let n = self.size();
        a[..n].copy_from_slice(&b[..n]);
        if be {
            a[..n].reverse();
        }
        match self {
            Self::I8 => f64::from(a[0] as i8),
            Self::U8 => f64::from(a[0]),
            Self::I16 => f64::from(i16::from_le_bytes([a[0], a[1]])),
            Self::U16 => f64::from(u16::from_le_bytes([a[0], a[1]])),
            Self::I32 => f64::from(i32::from_le_bytes([a[0], a[1], a[2], a[3]])),
            Self::U32 => f64::from(u32::from_le_bytes([a[0], a[1], a[2], a[3]])),
            Self::F32 => f64::from(f32::from_le_bytes([a[0], a[1], a[2], a[3]])),
            Self::F64 => f64::from_le_bytes(a),
        }
    }
}

struct Element {
    name: String,
    count: usize,
    /// Scalar properties (name, type); `None` type marks a list property.
    props: Vec<(String, Option<Ty>)>,
}

/// Reads a PLY file.
///
/// # Errors
/// [`PerceptionError::Io`] if the file cannot be read, [`PerceptionError::Ply`] if it is not a
/// PLY point cloud this reader understands (no `x`/`y`/`z`, list properties before the
/// vertices, truncated data, …).
pub fn read_ply(path: &Path) -> Result<PlyPoints, PerceptionError> {
    let bytes = std::fs::read(path).map_err(|e| PerceptionError::io(path, e))?;
    parse_ply(&bytes, &path.display().to_string())
}

/// Parses PLY bytes; `origin` names the source in errors.
///
/// # Errors
/// As [`read_ply`].
pub fn parse_ply(bytes: &[u8], origin: &str) -> Result<PlyPoints, PerceptionError> {
    let err = |reason: String| PerceptionError::Ply {
        origin: origin.to_owned(),
        reason,
    };
    let marker = b"end_header";
    let pos = bytes
        .windows(marker.len())
        .position(|w| w == marker)
        .ok_or_else(|| err("no end_header".into()))?;
    let mut body = pos + marker.len();
    // The header ends with "end_header" and a newline (LF or CRLF).
    if bytes.get(body) == Some(&b'\r') {
        body += 1;
    }
    if bytes.get(body) == Some(&b'\n') {
        body += 1;
    }
    let header =
        std::str::from_utf8(&bytes[..pos]).map_err(|_| err("header is not text".into()))?;
    let mut lines = header.lines();
    if lines.next().map(str::trim) != Some("ply") {
        return Err(err("missing 'ply' magic".into()));
    }
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    for line in lines {
        let t: Vec<&str> = line.split_whitespace().collect();
        match t.as_slice() {
            ["format", f, _] => {
                format = Some(match *f {
                    "ascii" => Format::Ascii,
                    "binary_little_endian" => Format::Le,
                    "binary_big_endian" => Format::Be,
                    other => return Err(err(format!("unknown format {other}"))),
                })
            }
            ["element", name, count] => elements.push(Element {
                name: (*name).to_owned(),
                count: count
                    .parse()
                    .map_err(|_| err(format!("bad element count {count}")))?,
                props: Vec::new(),
            }),
            ["property", "list", ..] => {
                let name = t.last().copied().unwrap_or_default().to_owned();
                elements
                    .last_mut()
                    .ok_or_else(|| err("property before element".into()))?
                    .props
                    .push((name, None));
            }
            ["property", ty, name] => {
                let ty = Ty::parse(ty).ok_or_else(|| err(format!("unknown type {ty}")))?;
                elements
                    .last_mut()
                    .ok_or_else(|| err("property before element".into()))?
                    .props
                    .push(((*name).to_owned(), Some(ty)));
            }
            _ => {} // comment, obj_info, blank
        }
    }
    let format = format.ok_or_else(|| err("no format line".into()))?;
    let vi = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| err("no vertex element".into()))?;
    let data = &bytes[body..];
    let mut text_tokens = if format == Format::Ascii {
        Some(
            std::str::from_utf8(data)
                .map_err(|_| err("ascii body is not text".into()))?
                .split_ascii_whitespace(),
        )
    } else {
        None
    };
    let mut offset = 0usize;
    // Skip elements before the vertices (scalar properties only).
    for e in &elements[..vi] {
        for (name, ty) in &e.props {
            let ty = ty.ok_or_else(|| {
                err(format!(
                    "list property {name} before the vertices is not supported"
                ))
            })?;
            if let Some(tok) = text_tokens.as_mut() {
                for _ in 0..e.count {
                    tok.next();
                }
            } else {
                offset += ty.size() * e.count;
            }
        }
    }
    let v = &elements[vi];
    let idx = |n: &str| v.props.iter().position(|(p, _)| p == n);
    let (ix, iy, iz) = match (idx("x"), idx("y"), idx("z")) {
        (Some(a), Some(b), Some(c)) => (a, b, c),
        _ => return Err(err("vertex element lacks x, y or z".into())),
    };
    if v.props.iter().any(|(_, t)| t.is_none()) {
        return Err(err(
            "list properties in the vertex element are not supported".into(),
        ));
    }
    let normal_idx = match (idx("nx"), idx("ny"), idx("nz")) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    let color_idx = match (idx("red"), idx("green"), idx("blue")) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    let types: Vec<Ty> = v.props.iter().filter_map(|(_, t)| *t).collect();
    let stride: usize = types.iter().map(|t| t.size()).sum();
    let mut out = PlyPoints {
        points: Vec::with_capacity(v.count),
        normals: normal_idx.map(|_| Vec::with_capacity(v.count)),
        colors: color_idx.map(|_| Vec::with_capacity(v.count)),
    };
    let mut vals = vec![0.0f64; types.len()];
    let mut offsets = Vec::with_capacity(types.len());
    let mut acc = 0;
    for t in &types {
        offsets.push(acc);
        acc += t.size();
    }
    for k in 0..v.count {
        if let Some(tok) = text_tokens.as_mut() {
            for val in vals.iter_mut() {
                let s = tok
                    .next()
                    .ok_or_else(|| err(format!("truncated at vertex {k}")))?;
                *val = s
                    .parse()
                    .map_err(|_| err(format!("bad number {s:?} at vertex {k}")))?;
            }
        } else {
            let rec = data
                .get(offset + k * stride..offset + (k + 1) * stride)
                .ok_or_else(|| err(format!("truncated at vertex {k} of {}", v.count)))?;
            for (j, t) in types.iter().enumerate() {
                vals[j] = t.read(&rec[offsets[j]..], format == Format::Be);
            }
        }
        out.points
            .push([vals[ix] as f32, vals[iy] as f32, vals[iz] as f32]);
        if let (Some(n), Some(ni)) = (out.normals.as_mut(), normal_idx) {
            n.push(ni.map(|i| vals[i] as f32));
        }
        if let (Some(c), Some(ci)) = (out.colors.as_mut(), color_idx) {
            c.push(ci.map(|i| vals[i].round().clamp(0.0, 255.0) as u8));
        }
    }
    Ok(out)
}

/// Writes a binary little-endian PLY with `x y z` float32, optional `nx ny nz` float32 and
/// optional `red green blue` uchar (the layouts of the bench's scene and model files).
///
/// # Errors
/// [`PerceptionError::Io`] on a write failure, [`PerceptionError::InvalidParameter`] if the
/// normal or colour arrays are not as long as the points.
pub fn write_ply(
    path: &Path,
    points: &[[f32; 3]],
    normals: Option<&[[f32; 3]]>,
    colors: Option<&[[u8; 3]]>,
) -> Result<(), PerceptionError> {
    if normals.is_some_and(|n| n.len() != points.len())
        || colors.is_some_and(|c| c.len() != points.len())
    {
        return Err(PerceptionError::InvalidParameter {
            name: "normals/colors",
            reason: "length differs from points".into(),
        });
    }
    let mut buf = Vec::with_capacity(points.len() * 27 + 256);
    let _ = write!(buf, "ply\nformat binary_little_endian 1.0\ncomment written by the perception crate\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n", points.len());
    if normals.is_some() {
        buf.extend_from_slice(b"property float nx\nproperty float ny\nproperty float nz\n");
    }
    if colors.is_some() {
        buf.extend_from_slice(b"property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    buf.extend_from_slice(b"end_header\n");
    for (i, p) in points.iter().enumerate() {
        for v in p {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        if let Some(n) = normals {
            for v in n[i] {
                buf.extend_from_slice(&v.to_le_bytes());
            }
        }
        if let Some(c) = colors {
            buf.extend_from_slice(&c[i]);
        }
    }
    std::fs::write(path, buf).map_err(|e| PerceptionError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn binary_round_trip() {
        let dir = std::env::temp_dir().join(format!("perc-ply-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.ply");
        let pts = vec![[0.0, 1.0, 2.0], [f32::NAN, 0.5, -0.25]];
        let nrm = vec![[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]];
        let col = vec![[1, 2, 3], [250, 251, 252]];
        write_ply(&path, &pts, Some(&nrm), Some(&col)).unwrap();
        let r = read_ply(&path).unwrap();
        assert_eq!(r.points[0], pts[0]);
        assert!(r.points[1][0].is_nan() && r.points[1][2] == -0.25);
        assert_eq!(r.normals.unwrap(), nrm);
        assert_eq!(r.colors.unwrap(), col);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn ascii_with_faces_and_big_endian() {
        let text = "ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\nproperty double y\nproperty double z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n1 2 3 10 20 30\n4 5 6 40 50 60\n3 0 1 1\n";
        let r = parse_ply(text.as_bytes(), "t").unwrap();
        assert_eq!(r.points, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        assert_eq!(r.colors.unwrap()[1], [40, 50, 60]);
        assert!(r.normals.is_none());
        let mut be = b"ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
        for v in [1.5f32, -2.0, 0.25] {
            be.extend_from_slice(&v.to_be_bytes());
        }
        assert_eq!(
            parse_ply(&be, "be").unwrap().points,
            vec![[1.5, -2.0, 0.25]]
        );
    }

    #[test]
    fn errors() {
        assert!(matches!(
            parse_ply(b"hello", "x"),
            Err(PerceptionError::Ply { .. })
        ));
        let no_z = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n";
        assert!(parse_ply(no_z, "x").is_err());
        let short = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n\0\0\0\0";
        assert!(parse_ply(short, "x").is_err());
    }
}
