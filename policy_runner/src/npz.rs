//! A small reader of NumPy `.npz` files: a ZIP archive of `.npy` arrays.
//!
//! It reads what `bags::npz` writes (stored members, `.npy` v1.0 headers) and what
//! `numpy.savez` writes (stored members, ZIP64 extra fields, `.npy` v1.0–3.0). Compressed
//! members (`numpy.savez_compressed`) are refused with an error naming the member. Only the
//! directory is read when the file is opened; a member is read, CRC-checked and parsed when it
//! is asked for. Element types: `<f8`, `<f4`, `|u1`, byte strings `|S{n}` and
//! unicode strings `<U{n}` (UTF-32 little-endian), C order only.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use crate::Error;

/// The element type and raw little-endian data of one array.
#[derive(Debug, Clone, PartialEq)]
pub enum NpyData {
    /// `<f8`.
    F64(Vec<f64>),
    /// `<f4`.
    F32(Vec<f32>),
    /// `|u1`.
    U8(Vec<u8>),
    /// `|S{n}` or `<U{n}`: strings (trailing NULs removed).
    Str(Vec<String>),
}

impl NpyData {
    /// The numpy name of the element type (`float64`, `float32`, `uint8`, `str`).
    pub fn type_name(&self) -> &'static str {
        match self {
            NpyData::F64(_) => "float64",
            NpyData::F32(_) => "float32",
            NpyData::U8(_) => "uint8",
            NpyData::Str(_) => "str",
        }
    }
}

/// One array of an `.npz`.
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    /// The shape (C order).
    pub shape: Vec<usize>,
    /// The values.
    pub data: NpyData,
}

impl NpyArray {
    /// The values as `f64`, when the array holds floats.
    pub fn to_f64(&self) -> Option<Vec<f64>> {
        match &self.data {
            NpyData::F64(v) => Some(v.clone()),
            NpyData::F32(v) => Some(v.iter().map(|&x| f64::from(x)).collect()),
            _ => None,
        }
    }
}

/// Where a member's bytes are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Member {
    /// Offset of its local header.
    local: u64,
    /// Stored size.
    size: u64,
    /// CRC-32.
    crc: u32,
    /// Compression method (0: stored).
    method: u16,
}

#[derive(Debug, Clone)]
enum Source {
    Bytes(Vec<u8>),
    File(PathBuf),
}

/// An `.npz` archive: its directory, with each member read (CRC-checked) and parsed only when
/// asked for, so that the images an export may hold are never read. Arrays are keyed by name
/// without the `.npy` suffix (as `numpy.load` names them), other files (such as
/// `attributes.json`) by their full name.
#[derive(Debug, Clone)]
pub struct Npz {
    source: Source,
    /// What errors about the archive itself name.
    label: String,
    members: BTreeMap<String, Member>,
}

fn u16_at(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(at..at + 2)?.try_into().ok()?))
}
fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}
fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

fn bad(member: &str, reason: impl Into<String>) -> Error {
    Error::Npz {
        member: member.to_owned(),
        reason: reason.into(),
    }
}

impl Source {
    fn len(&self) -> Result<u64, std::io::Error> {
        match self {
            Source::Bytes(b) => Ok(b.len() as u64),
            Source::File(p) => Ok(std::fs::metadata(p)?.len()),
        }
    }

    /// `len` bytes at `offset`; `None` when the source is shorter.
    fn read(&self, offset: u64, len: usize) -> Result<Option<Vec<u8>>, std::io::Error> {
        match self {
            Source::Bytes(b) => Ok(usize::try_from(offset)
                .ok()
                .and_then(|o| b.get(o..o.checked_add(len)?))
                .map(<[u8]>::to_vec)),
            Source::File(p) => {
                let mut f = File::open(p)?;
                if offset.saturating_add(len as u64) > f.metadata()?.len() {
                    return Ok(None);
                }
                f.seek(SeekFrom::Start(offset))?;
                let mut buf = vec![0u8; len];
                f.read_exact(&mut buf)?;
                Ok(Some(buf))
            }
        }
    }
}

impl Npz {
    /// Opens `path`, reading only its directory.
    pub fn open(path: &Path) -> Result<Npz, Error> {
        Npz::new(Source::File(path.to_owned()), path.display().to_string())
    }

    /// An `.npz` held in memory (errors about the archive itself name `<memory>`).
    pub fn from_bytes(bytes: Vec<u8>) -> Result<Npz, Error> {
        Npz::new(Source::Bytes(bytes), "<memory>".into())
    }

    fn new(source: Source, label: String) -> Result<Npz, Error> {
        let io = |e: std::io::Error| bad(&label, e.to_string());
        let len = source.len().map_err(io)?;
        if len == 0 {
            return Err(bad(&label, "empty file (not an .npz)"));
        }
        // End of central directory: the last signature within the last 64 KiB + 22 bytes.
        let tail_len = len.min(22 + 65_535 + 20) as usize;
        let tail_at = len - tail_len as u64;
        let tail = source
            .read(tail_at, tail_len)
            .map_err(io)?
            .unwrap_or_default();
        let eocd = (0..=tail.len().saturating_sub(22))
            .rev()
            .find(|&i| u32_at(&tail, i) == Some(0x0605_4b50))
            .ok_or_else(|| {
                bad(
                    &label,
                    "no ZIP end-of-central-directory record (not an .npz)",
                )
            })?;
        let mut count = u64::from(u16_at(&tail, eocd + 10).unwrap_or(0));
        let mut dir_size = u64::from(u32_at(&tail, eocd + 12).unwrap_or(0));
        let mut dir_offset = u64::from(u32_at(&tail, eocd + 16).unwrap_or(0));
        // ZIP64 end record, through its locator just before the classic one.
        if eocd >= 20 && u32_at(&tail, eocd - 20) == Some(0x0706_4b50) {
            let z64 = u64_at(&tail, eocd - 12).unwrap_or(0);
            if let Some(rec) = source.read(z64, 56).map_err(io)? {
                if u32_at(&rec, 0) == Some(0x0606_4b50) {
                    count = u64_at(&rec, 32).unwrap_or(count);
                    dir_size = u64_at(&rec, 40).unwrap_or(dir_size);
                    dir_offset = u64_at(&rec, 48).unwrap_or(dir_offset);
                }
            }
        }
        let dir = usize::try_from(dir_size)
            .ok()
            .and_then(|n| source.read(dir_offset, n).transpose())
            .transpose()
            .map_err(io)?
            .ok_or_else(|| bad(&label, "the ZIP central directory runs past the end"))?;
        let mut members = BTreeMap::new();
        let mut at = 0usize;
        for _ in 0..count {
            if u32_at(&dir, at) != Some(0x0201_4b50) {
                return Err(bad(&label, "corrupt ZIP central directory"));
            }
            let field = |off: usize| u16_at(&dir, at + off);
            let (Some(method), Some(name_len), Some(extra_len), Some(comment_len)) =
                (field(10), field(28), field(30), field(32))
            else {
                return Err(bad(&label, "truncated ZIP central directory"));
            };
            let (name_len, extra_len) = (usize::from(name_len), usize::from(extra_len));
            let crc = u32_at(&dir, at + 16).unwrap_or(0);
            let mut comp_size = u64::from(u32_at(&dir, at + 20).unwrap_or(0));
            let mut size = u64::from(u32_at(&dir, at + 24).unwrap_or(0));
            let mut local = u64::from(u32_at(&dir, at + 42).unwrap_or(0));
            let name_bytes = dir
                .get(at + 46..at + 46 + name_len)
                .ok_or_else(|| bad(&label, "truncated ZIP central directory"))?;
            let name = String::from_utf8_lossy(name_bytes).into_owned();
            // ZIP64 extra field: the 0xFFFFFFFF values, in order size, compressed, offset.
            let extra = dir
                .get(at + 46 + name_len..at + 46 + name_len + extra_len)
                .unwrap_or(&[]);
            let mut e = 0;
            while e + 4 <= extra.len() {
                let id = u16_at(extra, e).unwrap_or(0);
                let len = usize::from(u16_at(extra, e + 2).unwrap_or(0));
                if id == 1 {
                    let mut p = e + 4;
                    for v in [&mut size, &mut comp_size, &mut local] {
                        if *v == 0xFFFF_FFFF {
                            *v = u64_at(extra, p).ok_or_else(|| bad(&name, "bad ZIP64 field"))?;
                            p += 8;
                        }
                    }
                }
                e += 4 + len;
            }
            at += 46 + name_len + extra_len + usize::from(comment_len);
            let key = name.strip_suffix(".npy").unwrap_or(&name).to_owned();
            members.insert(
                key,
                Member {
                    local,
                    size: comp_size.max(size),
                    crc,
                    method,
                },
            );
        }
        Ok(Npz {
            source,
            label,
            members,
        })
    }

    /// Whether the archive has the member `key` (an array key or a file name).
    pub fn contains(&self, key: &str) -> bool {
        self.members.contains_key(key)
    }

    /// Member keys, sorted.
    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.members.keys().map(String::as_str)
    }

    /// The bytes of member `key` (CRC-checked); `None` when there is no such member.
    pub fn bytes(&self, key: &str) -> Result<Option<Vec<u8>>, Error> {
        let Some(m) = self.members.get(key) else {
            return Ok(None);
        };
        if m.method != 0 {
            return Err(bad(
                key,
                format!(
                    "compressed member (method {}); write the file with numpy.savez or \
                     hitl_bags export, not savez_compressed",
                    m.method
                ),
            ));
        }
        let io = |e: std::io::Error| bad(key, e.to_string());
        let header = self
            .source
            .read(m.local, 30)
            .map_err(io)?
            .filter(|h| u32_at(h, 0) == Some(0x0403_4b50))
            .ok_or_else(|| bad(key, "corrupt ZIP local header"))?;
        let start = m.local
            + 30
            + u64::from(u16_at(&header, 26).unwrap_or(0))
            + u64::from(u16_at(&header, 28).unwrap_or(0));
        let size = usize::try_from(m.size).map_err(|_| bad(key, "member too large"))?;
        let data = self
            .source
            .read(start, size)
            .map_err(io)?
            .ok_or_else(|| bad(key, "member data runs past the end of the file"))?;
        if crc32fast::hash(&data) != m.crc {
            return Err(bad(key, "CRC-32 mismatch (corrupt file)"));
        }
        Ok(Some(data))
    }

    /// The array `key` (stored as `key.npy`); `None` when there is no such member.
    pub fn array(&self, key: &str) -> Result<Option<NpyArray>, Error> {
        match self.bytes(key)? {
            None => Ok(None),
            Some(b) => parse_npy(&b).map(Some).map_err(|reason| bad(key, reason)),
        }
    }

    /// What errors about the archive itself name (the file).
    pub fn label(&self) -> &str {
        &self.label
    }
}

/// Parses one `.npy` file.
pub fn parse_npy(b: &[u8]) -> Result<NpyArray, String> {
    if b.get(..6) != Some(b"\x93NUMPY") {
        return Err("not an .npy array (no magic)".into());
    }
    let major = b.get(6).copied().unwrap_or(0);
    let (header_len, start) = match major {
        1 => (usize::from(u16_at(b, 8).unwrap_or(0)), 10),
        2 | 3 => (u32_at(b, 8).unwrap_or(0) as usize, 12),
        v => return Err(format!(".npy format version {v} is not supported")),
    };
    let header = b
        .get(start..start + header_len)
        .ok_or("truncated .npy header")?;
    let header = std::str::from_utf8(header).map_err(|_| "the .npy header is not text")?;
    let descr = dict_value(header, "descr").ok_or("the .npy header has no 'descr'")?;
    let descr = descr.trim_matches(|c| c == '\'' || c == '"');
    let fortran = dict_value(header, "fortran_order").ok_or("no 'fortran_order'")?;
    if fortran.trim() != "False" {
        return Err("Fortran-ordered arrays are not supported".into());
    }
    let shape_text = dict_value(header, "shape").ok_or("the .npy header has no 'shape'")?;
    let shape: Vec<usize> = shape_text
        .trim_matches(|c| c == '(' || c == ')')
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| format!("bad shape {shape_text}"))
        })
        .collect::<Result<_, _>>()?;
    let n: usize = shape.iter().product();
    let raw = &b[start + header_len..];
    let need = |size: usize| -> Result<&[u8], String> {
        raw.get(..n * size)
            .ok_or_else(|| format!("data too short for shape {shape:?} ({} bytes)", raw.len()))
    };
    let data = match descr {
        "<f8" => NpyData::F64(
            need(8)?
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                .collect(),
        ),
        "<f4" => NpyData::F32(
            need(4)?
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap_or([0; 4])))
                .collect(),
        ),
        "|u1" => NpyData::U8(need(1)?.to_vec()),
        d if d.starts_with("|S") => {
            let w: usize = d[2..].parse().map_err(|_| format!("bad dtype {d}"))?;
            NpyData::Str(
                need(w)?
                    .chunks(w.max(1))
                    .take(n)
                    .map(|c| {
                        let end = c.iter().position(|&x| x == 0).unwrap_or(c.len());
                        String::from_utf8_lossy(&c[..end]).into_owned()
                    })
                    .collect(),
            )
        }
        d if d.starts_with("<U") => {
            let w: usize = d[2..].parse().map_err(|_| format!("bad dtype {d}"))?;
            NpyData::Str(
                need(4 * w)?
                    .chunks((4 * w).max(1))
                    .take(n)
                    .map(|c| {
                        c.chunks_exact(4)
                            .map(|u| u32::from_le_bytes(u.try_into().unwrap_or([0; 4])))
                            .take_while(|&u| u != 0)
                            .map(|u| char::from_u32(u).unwrap_or('\u{fffd}'))
                            .collect()
                    })
                    .collect(),
            )
        }
        d => return Err(format!("element type {d} is not supported")),
    };
    Ok(NpyArray { shape, data })
}

/// The text of the value of `key` in a Python dict literal (the `.npy` header).
fn dict_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let k = header
        .find(&format!("'{key}'"))
        .or_else(|| header.find(&format!("\"{key}\"")))?;
    let rest = &header[k + key.len() + 2..];
    let rest = rest[rest.find(':')? + 1..].trim_start();
    let end = if rest.starts_with('(') {
        rest.find(')')? + 1
    } else {
        rest.find(',').or_else(|| rest.find('}'))?
    };
    Some(rest[..end].trim())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_headers_of_numpy() {
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        let h = "{'descr': '<U3', 'fortran_order': False, 'shape': (2,), }          \n";
        b.extend_from_slice(&(h.len() as u16).to_le_bytes());
        b.extend_from_slice(h.as_bytes());
        for s in ["ab", "xyz"] {
            let mut cs: Vec<u32> = s.chars().map(|c| c as u32).collect();
            cs.resize(3, 0);
            for c in cs {
                b.extend_from_slice(&c.to_le_bytes());
            }
        }
        let a = parse_npy(&b).unwrap();
        assert_eq!(a.shape, vec![2]);
        assert_eq!(a.data, NpyData::Str(vec!["ab".into(), "xyz".into()]));
        assert_eq!(dict_value("{'shape': (3, 4), }", "shape"), Some("(3, 4)"));
        assert_eq!(dict_value("{'shape': (), }", "shape"), Some("()"));
    }

    #[test]
    fn empty_and_garbage_are_refused() {
        assert!(Npz::from_bytes(Vec::new())
            .unwrap_err()
            .to_string()
            .contains("empty"));
        assert!(
            Npz::from_bytes(b"hello world, not a zip at all......".to_vec())
                .unwrap_err()
                .to_string()
                .contains("end-of-central-directory")
        );
    }
}
