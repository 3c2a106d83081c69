//! A small reader of NumPy `.npz` files: a ZIP archive of `.npy` arrays.
//!
//! It reads what `bags::npz` writes (stored members, `.npy` v1.0 headers) and what
//! `numpy.savez` writes (stored members, ZIP64 extra fields, `.npy` v1.0–3.0). Compressed
//! members (`numpy.savez_compressed`) are refused with an error naming the member. Every
//! member's CRC-32 is checked. Element types: `<f8`, `<f4`, `|u1`, byte strings `|S{n}` and
//! unicode strings `<U{n}` (UTF-32 little-endian), C order only.

use std::collections::BTreeMap;
use std::path::Path;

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

/// The members of an `.npz`: arrays keyed by name without the `.npy` suffix (as `numpy.load`
/// names them), other files (such as `attributes.json`) by their full name.
#[derive(Debug, Default, Clone)]
pub struct Npz {
    /// Arrays (members ending in `.npy`), by key.
    pub arrays: BTreeMap<String, NpyArray>,
    /// Other members, by file name.
    pub files: BTreeMap<String, Vec<u8>>,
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

impl Npz {
    /// Reads `path`.
    pub fn read(path: &Path) -> Result<Npz, Error> {
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_owned(),
            source,
        })?;
        Npz::parse(&bytes).map_err(|e| match e {
            Error::Npz { member, reason } if member.is_empty() => Error::Npz {
                member: path.display().to_string(),
                reason,
            },
            e => e,
        })
    }

    /// Parses the bytes of an `.npz` (errors about the archive itself name the member "").
    pub fn parse(b: &[u8]) -> Result<Npz, Error> {
        if b.is_empty() {
            return Err(bad("", "empty file (not an .npz)"));
        }
        // End of central directory: the last signature within the last 64 KiB + 22 bytes.
        let lo = b.len().saturating_sub(22 + 65_535);
        let eocd = (lo..=b.len().saturating_sub(22))
            .rev()
            .find(|&i| u32_at(b, i) == Some(0x0605_4b50))
            .ok_or_else(|| bad("", "no ZIP end-of-central-directory record (not an .npz)"))?;
        let mut count = u64::from(u16_at(b, eocd + 10).unwrap_or(0));
        let mut dir_offset = u64::from(u32_at(b, eocd + 16).unwrap_or(0));
        // ZIP64 end record, through its locator just before the classic one.
        if eocd >= 20 && u32_at(b, eocd - 20) == Some(0x0706_4b50) {
            let z64 = u64_at(b, eocd - 12).unwrap_or(0) as usize;
            if u32_at(b, z64) == Some(0x0606_4b50) {
                count = u64_at(b, z64 + 32).unwrap_or(count);
                dir_offset = u64_at(b, z64 + 48).unwrap_or(dir_offset);
            }
        }
        let mut out = Npz::default();
        let mut at = dir_offset as usize;
        for _ in 0..count {
            if u32_at(b, at) != Some(0x0201_4b50) {
                return Err(bad("", "corrupt ZIP central directory"));
            }
            let field = |off: usize| u16_at(b, at + off).map(usize::from);
            let (Some(method), Some(name_len), Some(extra_len), Some(comment_len)) =
                (field(10), field(28), field(30), field(32))
            else {
                return Err(bad("", "truncated ZIP central directory"));
            };
            let crc = u32_at(b, at + 16).unwrap_or(0);
            let mut comp_size = u64::from(u32_at(b, at + 20).unwrap_or(0));
            let mut size = u64::from(u32_at(b, at + 24).unwrap_or(0));
            let mut local = u64::from(u32_at(b, at + 42).unwrap_or(0));
            let name_bytes = b
                .get(at + 46..at + 46 + name_len)
                .ok_or_else(|| bad("", "truncated ZIP central directory"))?;
            let name = String::from_utf8_lossy(name_bytes).into_owned();
            // ZIP64 extra field: the 0xFFFFFFFF values, in order size, compressed, offset.
            let extra = b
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
            at += 46 + name_len + extra_len + comment_len;
            if method != 0 {
                return Err(bad(
                    &name,
                    format!(
                        "compressed member (method {method}); write the file with numpy.savez \
                         or hitl_bags export, not savez_compressed"
                    ),
                ));
            }
            let l = local as usize;
            if u32_at(b, l) != Some(0x0403_4b50) {
                return Err(bad(&name, "corrupt ZIP local header"));
            }
            let start = l
                + 30
                + usize::from(u16_at(b, l + 26).unwrap_or(0))
                + usize::from(u16_at(b, l + 28).unwrap_or(0));
            let data = b
                .get(start..start + size as usize)
                .ok_or_else(|| bad(&name, "member data runs past the end of the file"))?;
            if crc32fast::hash(data) != crc {
                return Err(bad(&name, "CRC-32 mismatch (corrupt file)"));
            }
            match name.strip_suffix(".npy") {
                Some(key) => {
                    let arr = parse_npy(data).map_err(|reason| bad(key, reason))?;
                    out.arrays.insert(key.to_owned(), arr);
                }
                None => {
                    out.files.insert(name, data.to_vec());
                }
            }
        }
        Ok(out)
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
        assert!(Npz::parse(&[]).unwrap_err().to_string().contains("empty"));
        assert!(Npz::parse(b"hello world, not a zip at all......")
            .unwrap_err()
            .to_string()
            .contains("end-of-central-directory"));
    }
}
