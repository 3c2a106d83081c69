//! NumPy `.npz` files (a ZIP archive of `.npy` arrays, stored uncompressed), written without any
//! C library: what `numpy.load` reads.
//!
//! `.npy` is format version 1.0: the magic `\x93NUMPY`, version `01 00`, a little-endian `u16`
//! header length, the header (a Python dict literal with `descr`, `fortran_order`, `shape`)
//! padded with spaces and a newline so the data starts at a multiple of 64 bytes, then the data
//! in C order, little-endian. The archive uses the ZIP "stored" method (no compression) with
//! CRC-32s, local headers, a central directory and the end record (no ZIP64: each member and
//! the whole file must stay under 4 GiB, checked).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// Errors of writing an `.npz`.
#[derive(Debug, thiserror::Error)]
pub enum NpzError {
    /// The file cannot be written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The data does not fill the shape.
    #[error("array {name}: shape {shape:?} needs {expected} values, got {got}")]
    Shape {
        /// The member.
        name: String,
        /// The shape.
        shape: Vec<usize>,
        /// Values the shape needs.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// A member or the archive would need ZIP64 (4 GiB or more), or too many members.
    #[error("{0}: too large for a ZIP archive without ZIP64")]
    TooLarge(String),
}

/// An element type of an array.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    /// `<f8`.
    F64,
    /// `<f4`.
    F32,
    /// `|u1`.
    U8,
    /// `|S{n}`: fixed-length byte strings of `n` bytes (NUL padded), as `numpy.array(list,
    /// dtype='S')` makes.
    Bytes(usize),
}

impl Dtype {
    fn descr(self) -> String {
        match self {
            Dtype::F64 => "<f8".into(),
            Dtype::F32 => "<f4".into(),
            Dtype::U8 => "|u1".into(),
            Dtype::Bytes(n) => format!("|S{n}"),
        }
    }

    fn size(self) -> usize {
        match self {
            Dtype::F64 => 8,
            Dtype::F32 => 4,
            Dtype::U8 => 1,
            Dtype::Bytes(n) => n,
        }
    }
}

/// The bytes of one `.npy` file: `dtype`, `shape` and the raw little-endian data.
pub fn npy_bytes(dtype: Dtype, shape: &[usize], data: &[u8]) -> Vec<u8> {
    let shape_text = match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {shape_text}, }}",
        dtype.descr()
    );
    // 10 bytes of magic, version and length, then the header ending in '\n', to a multiple of 64.
    let total = (10 + header.len() + 1).div_ceil(64) * 64;
    while 10 + header.len() + 1 < total {
        header.push(' ');
    }
    header.push('\n');
    let mut out = Vec::with_capacity(total + data.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(
        &u16::try_from(header.len())
            .unwrap_or(u16::MAX)
            .to_le_bytes(),
    );
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

struct Entry {
    name: String,
    crc: u32,
    size: u32,
    offset: u32,
}

/// Writes an `.npz` member by member.
pub struct NpzWriter {
    path: PathBuf,
    out: BufWriter<File>,
    offset: u64,
    entries: Vec<Entry>,
}

impl std::fmt::Debug for NpzWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NpzWriter")
            .field("path", &self.path)
            .field("members", &self.entries.len())
            .finish()
    }
}

// DOS date and time of every member: 1980-01-01 00:00 (the archive is reproducible).
const DOS_TIME: u16 = 0;
const DOS_DATE: u16 = (1 << 5) | 1;

impl NpzWriter {
    /// Creates (or truncates) `path`.
    pub fn create(path: &Path) -> Result<Self, NpzError> {
        let file = File::create(path).map_err(|source| NpzError::Io {
            path: path.to_owned(),
            source,
        })?;
        Ok(Self {
            path: path.to_owned(),
            out: BufWriter::new(file),
            offset: 0,
            entries: Vec::new(),
        })
    }

    fn io(&self, source: std::io::Error) -> NpzError {
        NpzError::Io {
            path: self.path.clone(),
            source,
        }
    }

    fn put(&mut self, bytes: &[u8]) -> Result<(), NpzError> {
        self.out.write_all(bytes).map_err(|e| self.io(e))?;
        self.offset += bytes.len() as u64;
        Ok(())
    }

    /// Adds a member `name` (any file name; `numpy.load` strips a `.npy` suffix from the key)
    /// holding `bytes`.
    pub fn add_file(&mut self, name: &str, bytes: &[u8]) -> Result<(), NpzError> {
        let too_large = || NpzError::TooLarge(name.to_owned());
        let size = u32::try_from(bytes.len()).map_err(|_| too_large())?;
        let offset = u32::try_from(self.offset).map_err(|_| too_large())?;
        let name_len = u16::try_from(name.len()).map_err(|_| too_large())?;
        let crc = crc32fast::hash(bytes);
        let mut h = Vec::with_capacity(30 + name.len());
        h.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
        h.extend_from_slice(&20u16.to_le_bytes()); // version needed: 2.0
        h.extend_from_slice(&0u16.to_le_bytes()); // flags
        h.extend_from_slice(&0u16.to_le_bytes()); // method: stored
        h.extend_from_slice(&DOS_TIME.to_le_bytes());
        h.extend_from_slice(&DOS_DATE.to_le_bytes());
        h.extend_from_slice(&crc.to_le_bytes());
        h.extend_from_slice(&size.to_le_bytes());
        h.extend_from_slice(&size.to_le_bytes());
        h.extend_from_slice(&name_len.to_le_bytes());
        h.extend_from_slice(&0u16.to_le_bytes()); // extra length
        h.extend_from_slice(name.as_bytes());
        self.put(&h)?;
        self.put(bytes)?;
        self.entries.push(Entry {
            name: name.to_owned(),
            crc,
            size,
            offset,
        });
        Ok(())
    }

    /// Adds the array `name` (stored as `name.npy`).
    pub fn add_array(
        &mut self,
        name: &str,
        dtype: Dtype,
        shape: &[usize],
        data: &[u8],
    ) -> Result<(), NpzError> {
        let expected = shape.iter().product::<usize>();
        if expected * dtype.size() != data.len() {
            return Err(NpzError::Shape {
                name: name.to_owned(),
                shape: shape.to_vec(),
                expected,
                got: data.len() / dtype.size().max(1),
            });
        }
        self.add_file(&format!("{name}.npy"), &npy_bytes(dtype, shape, data))
    }

    /// Adds a float64 array.
    pub fn add_f64(&mut self, name: &str, shape: &[usize], v: &[f64]) -> Result<(), NpzError> {
        let data: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.add_array(name, Dtype::F64, shape, &data)
    }

    /// Adds a float32 array.
    pub fn add_f32(&mut self, name: &str, shape: &[usize], v: &[f32]) -> Result<(), NpzError> {
        let data: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.add_array(name, Dtype::F32, shape, &data)
    }

    /// Adds a uint8 array.
    pub fn add_u8(&mut self, name: &str, shape: &[usize], v: &[u8]) -> Result<(), NpzError> {
        self.add_array(name, Dtype::U8, shape, v)
    }

    /// Adds a 1-D array of byte strings, as `numpy.array(strings, dtype='S')`: the item size is
    /// the longest string (at least 1).
    pub fn add_strings(&mut self, name: &str, strings: &[String]) -> Result<(), NpzError> {
        let n = strings.iter().map(String::len).max().unwrap_or(0).max(1);
        let mut data = Vec::with_capacity(n * strings.len());
        for s in strings {
            data.extend_from_slice(s.as_bytes());
            data.resize(data.len() + n - s.len(), 0);
        }
        self.add_array(name, Dtype::Bytes(n), &[strings.len()], &data)
    }

    /// Writes the central directory and closes the file.
    pub fn finish(mut self) -> Result<(), NpzError> {
        let too_large = || NpzError::TooLarge(self.path.display().to_string());
        let count = u16::try_from(self.entries.len()).map_err(|_| too_large())?;
        let dir_offset = u32::try_from(self.offset).map_err(|_| too_large())?;
        let mut dir = Vec::new();
        for e in &self.entries {
            dir.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
            dir.extend_from_slice(&20u16.to_le_bytes()); // made by: 2.0
            dir.extend_from_slice(&20u16.to_le_bytes()); // needed: 2.0
            dir.extend_from_slice(&0u16.to_le_bytes()); // flags
            dir.extend_from_slice(&0u16.to_le_bytes()); // stored
            dir.extend_from_slice(&DOS_TIME.to_le_bytes());
            dir.extend_from_slice(&DOS_DATE.to_le_bytes());
            dir.extend_from_slice(&e.crc.to_le_bytes());
            dir.extend_from_slice(&e.size.to_le_bytes());
            dir.extend_from_slice(&e.size.to_le_bytes());
            let name_len = u16::try_from(e.name.len()).unwrap_or(u16::MAX);
            dir.extend_from_slice(&name_len.to_le_bytes());
            dir.extend_from_slice(&0u16.to_le_bytes()); // extra
            dir.extend_from_slice(&0u16.to_le_bytes()); // comment
            dir.extend_from_slice(&0u16.to_le_bytes()); // disk
            dir.extend_from_slice(&0u16.to_le_bytes()); // internal attributes
            dir.extend_from_slice(&0u32.to_le_bytes()); // external attributes
            dir.extend_from_slice(&e.offset.to_le_bytes());
            dir.extend_from_slice(e.name.as_bytes());
        }
        let dir_size = u32::try_from(dir.len()).map_err(|_| too_large())?;
        dir.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
        dir.extend_from_slice(&0u16.to_le_bytes()); // this disk
        dir.extend_from_slice(&0u16.to_le_bytes()); // disk of the directory
        dir.extend_from_slice(&count.to_le_bytes());
        dir.extend_from_slice(&count.to_le_bytes());
        dir.extend_from_slice(&dir_size.to_le_bytes());
        dir.extend_from_slice(&dir_offset.to_le_bytes());
        dir.extend_from_slice(&0u16.to_le_bytes()); // comment length
        self.put(&dir)?;
        self.out.flush().map_err(|e| self.io(e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_header_is_padded_to_64_bytes() {
        let b = npy_bytes(Dtype::F32, &[2, 3], &[0u8; 24]);
        assert_eq!(&b[..8], b"\x93NUMPY\x01\x00");
        let len = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + len) % 64, 0);
        let header = std::str::from_utf8(&b[10..10 + len]).unwrap();
        assert!(header.starts_with("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }"));
        assert!(header.ends_with('\n'));
        assert_eq!(b.len(), 10 + len + 24);
        let one = npy_bytes(Dtype::U8, &[5], &[0u8; 5]);
        assert!(std::str::from_utf8(&one[10..])
            .unwrap()
            .contains("'shape': (5,)"));
    }

    #[test]
    fn archive_lists_members_with_crcs() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("a.npz");
        let mut w = NpzWriter::create(&path).unwrap();
        w.add_f64("x/y", &[2], &[1.0, 2.0]).unwrap();
        w.add_strings("names", &["demo_0".into(), "demo_10".into()])
            .unwrap();
        assert!(matches!(
            w.add_f32("bad", &[3], &[1.0]),
            Err(NpzError::Shape {
                expected: 3,
                got: 1,
                ..
            })
        ));
        w.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        // End record: two members, directory right after the data.
        let end = &bytes[bytes.len() - 22..];
        assert_eq!(&end[..4], &0x0605_4b50u32.to_le_bytes());
        assert_eq!(u16::from_le_bytes([end[10], end[11]]), 2);
        // The first member's stored data has the CRC its header says.
        let name_len = u16::from_le_bytes([bytes[26], bytes[27]]) as usize;
        let size = u32::from_le_bytes(bytes[18..22].try_into().unwrap()) as usize;
        let crc = u32::from_le_bytes(bytes[14..18].try_into().unwrap());
        assert_eq!(&bytes[30..30 + name_len], b"x/y.npy");
        let data = &bytes[30 + name_len..30 + name_len + size];
        assert_eq!(crc32fast::hash(data), crc);
        assert_eq!(
            &data[data.len() - 16..],
            &[1.0f64.to_le_bytes(), 2.0f64.to_le_bytes()].concat()[..]
        );
    }
}
