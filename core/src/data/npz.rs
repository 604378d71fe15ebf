//! NumPy `.npz` archives in memory: a zip of `.npy` members, as written by `np.savez` and
//! `np.savez_compressed`.
//!
//! `scr-core` opens no files: readers take the archive's bytes and writers return them. The
//! zip layer is the `zip` crate and the `.npy` layer is `npyz`. Written archives are
//! deflate-compressed (like `np.savez_compressed`) and byte-for-byte deterministic (fixed
//! member timestamps, members in the order they were added).

use std::io::{Cursor, Read, Write};

use npyz::{DType, TypeChar, WriterBuilder};

/// What went wrong with an archive or one of its members.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum NpzError {
    /// The bytes are not a complete zip archive.
    #[error("not a readable .npz archive (truncated or corrupt file): {0}")]
    Archive(String),
    /// A required array is absent.
    #[error("missing array `{key}` (the file has: {available})")]
    MissingKey {
        /// The array name, without `.npy`.
        key: String,
        /// Comma-separated names that are present.
        available: String,
    },
    /// A member could not be decoded (truncated data, bad `.npy` header, ...).
    #[error("array `{key}` is unreadable (truncated or corrupt): {detail}")]
    Corrupt {
        /// The array name.
        key: String,
        /// Underlying error.
        detail: String,
    },
    /// A member has a dtype the reader does not accept.
    #[error("array `{key}` has dtype {found}, expected {expected}")]
    WrongDtype {
        /// The array name.
        key: String,
        /// The dtype in the file, in NumPy notation.
        found: String,
        /// What was expected.
        expected: String,
    },
    /// Writing failed (only on an internal zip error; memory writes cannot fail otherwise).
    #[error("could not write array `{key}`: {detail}")]
    Write {
        /// The array name.
        key: String,
        /// Underlying error.
        detail: String,
    },
}

/// Element data of an array read from an archive.
#[derive(Debug, Clone, PartialEq)]
pub enum ArrayData {
    /// `uint8`.
    U8(Vec<u8>),
    /// `float32`.
    F32(Vec<f32>),
    /// `float64`.
    F64(Vec<f64>),
}

impl ArrayData {
    /// Number of elements.
    pub fn len(&self) -> usize {
        match self {
            Self::U8(v) => v.len(),
            Self::F32(v) => v.len(),
            Self::F64(v) => v.len(),
        }
    }

    /// Whether there are no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// NumPy name of the dtype.
    pub fn dtype_name(&self) -> &'static str {
        match self {
            Self::U8(_) => "uint8",
            Self::F32(_) => "float32",
            Self::F64(_) => "float64",
        }
    }

    /// Converts floating-point data to `f64`; `None` for integer data.
    pub fn to_f64(&self) -> Option<Vec<f64>> {
        match self {
            Self::U8(_) => None,
            Self::F32(v) => Some(v.iter().map(|&x| x as f64).collect()),
            Self::F64(v) => Some(v.clone()),
        }
    }
}

/// An array read from an archive: C-order data and its shape.
#[derive(Debug, Clone, PartialEq)]
pub struct Array {
    /// Shape, outermost first.
    pub shape: Vec<usize>,
    /// Elements in C order.
    pub data: ArrayData,
}

/// Reads arrays from the bytes of an `.npz` archive.
pub struct NpzReader<'a> {
    zip: zip::ZipArchive<Cursor<&'a [u8]>>,
    names: Vec<String>,
}

impl<'a> NpzReader<'a> {
    /// Opens an archive from its bytes.
    pub fn new(bytes: &'a [u8]) -> Result<Self, NpzError> {
        let zip = zip::ZipArchive::new(Cursor::new(bytes)).map_err(|e| NpzError::Archive(e.to_string()))?;
        let mut names = Vec::new();
        for name in zip.file_names() {
            let name = name.map_err(|e| NpzError::Archive(e.to_string()))?;
            if let Some(stem) = name.strip_suffix(".npy") {
                names.push(stem.to_owned());
            }
        }
        Ok(Self { zip, names })
    }

    /// Array names in the archive (without `.npy`).
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Whether the archive has an array `key`.
    pub fn contains(&self, key: &str) -> bool {
        self.names.iter().any(|n| n == key)
    }

    /// Reads array `key`, which must exist.
    pub fn read(&mut self, key: &str) -> Result<Array, NpzError> {
        self.read_optional(key)?.ok_or_else(|| NpzError::MissingKey {
            key: key.to_owned(),
            available: self.names.join(", "),
        })
    }

    /// Reads array `key` if present.
    pub fn read_optional(&mut self, key: &str) -> Result<Option<Array>, NpzError> {
        if !self.contains(key) {
            return Ok(None);
        }
        let corrupt = |e: &dyn std::fmt::Display| NpzError::Corrupt {
            key: key.to_owned(),
            detail: e.to_string(),
        };
        let member = self.zip.by_name(&format!("{key}.npy")).map_err(|e| corrupt(&e))?;
        // Read the whole member first so that a truncated deflate stream or a CRC mismatch is
        // reported for this key.
        let mut raw = Vec::with_capacity(member.size().min(1 << 30) as usize);
        member.take(1 << 34).read_to_end(&mut raw).map_err(|e| corrupt(&e))?;
        let npy = npyz::NpyFile::new(&raw[..]).map_err(|e| corrupt(&e))?;
        let shape: Vec<usize> = npy.shape().iter().map(|&d| d as usize).collect();
        let numel: usize = shape.iter().product();
        let dtype = npy.dtype();
        let found = dtype_name(&dtype);
        let data = match &dtype {
            DType::Plain(ts) => match (ts.type_char(), ts.size_field()) {
                (TypeChar::Uint, 1) => ArrayData::U8(npy.into_vec().map_err(|e| corrupt(&e))?),
                (TypeChar::Float, 4) => ArrayData::F32(npy.into_vec().map_err(|e| corrupt(&e))?),
                (TypeChar::Float, 8) => ArrayData::F64(npy.into_vec().map_err(|e| corrupt(&e))?),
                _ => {
                    return Err(NpzError::WrongDtype {
                        key: key.to_owned(),
                        found,
                        expected: "uint8, float32 or float64".into(),
                    });
                }
            },
            _ => {
                return Err(NpzError::WrongDtype {
                    key: key.to_owned(),
                    found,
                    expected: "uint8, float32 or float64".into(),
                });
            }
        };
        if data.len() != numel {
            return Err(corrupt(&format!(
                "header shape {shape:?} needs {numel} elements, data has {}",
                data.len()
            )));
        }
        Ok(Some(Array { shape, data }))
    }
}

fn dtype_name(dtype: &DType) -> String {
    match dtype {
        DType::Plain(ts) => match (ts.type_char(), ts.size_field()) {
            (TypeChar::Uint, n) => format!("uint{}", 8 * n),
            (TypeChar::Int, n) => format!("int{}", 8 * n),
            (TypeChar::Float, n) => format!("float{}", 8 * n),
            (TypeChar::Bool, _) => "bool".into(),
            _ => ts.to_string(),
        },
        other => other.descr(),
    }
}

/// Element types [`NpzWriter`] can store.
pub trait Element: npyz::AutoSerialize + Copy {}
impl Element for u8 {}
impl Element for i32 {}
impl Element for i64 {}
impl Element for f32 {}
impl Element for f64 {}

/// Builds an `.npz` archive in memory.
pub struct NpzWriter {
    zip: zip::ZipWriter<Cursor<Vec<u8>>>,
}

impl Default for NpzWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl NpzWriter {
    /// An empty archive.
    pub fn new() -> Self {
        Self {
            zip: zip::ZipWriter::new(Cursor::new(Vec::new())),
        }
    }

    /// Adds array `key` with `shape` (C order). `data.len()` must equal the shape's product.
    pub fn add<T: Element>(&mut self, key: &str, shape: &[usize], data: &[T]) -> Result<(), NpzError> {
        let err = |e: &dyn std::fmt::Display| NpzError::Write {
            key: key.to_owned(),
            detail: e.to_string(),
        };
        let numel: usize = shape.iter().product();
        if numel != data.len() {
            return Err(err(&format!(
                "shape {shape:?} needs {numel} elements, got {}",
                data.len()
            )));
        }
        let options = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Deflated)
            .last_modified_time(zip::DateTime::default())
            .large_file(std::mem::size_of_val(data) > u32::MAX as usize / 2);
        self.zip
            .start_file(format!("{key}.npy"), options)
            .map_err(|e| err(&e))?;
        let shape64: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
        let mut w = npyz::WriteOptions::new()
            .default_dtype()
            .shape(&shape64)
            .writer(&mut self.zip)
            .begin_nd()
            .map_err(|e| err(&e))?;
        w.extend(data.iter().copied()).map_err(|e| err(&e))?;
        w.finish().map_err(|e| err(&e))?;
        self.zip.flush().map_err(|e| err(&e))?;
        Ok(())
    }

    /// Finishes the archive and returns its bytes.
    pub fn finish(self) -> Result<Vec<u8>, NpzError> {
        let cursor = self.zip.finish().map_err(|e| NpzError::Write {
            key: "(archive)".into(),
            detail: e.to_string(),
        })?;
        Ok(cursor.into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let mut w = NpzWriter::new();
        w.add("a", &[2, 3], &[1u8, 2, 3, 4, 5, 6]).unwrap();
        w.add("b", &[3], &[0.5f64, -1.0, 2.0]).unwrap();
        w.add("c", &[1], &[1.5f32]).unwrap();
        let bytes = w.finish().unwrap();
        let mut r = NpzReader::new(&bytes).unwrap();
        assert_eq!(r.names(), ["a", "b", "c"]);
        let a = r.read("a").unwrap();
        assert_eq!(a.shape, [2, 3]);
        assert_eq!(a.data, ArrayData::U8(vec![1, 2, 3, 4, 5, 6]));
        assert_eq!(r.read("b").unwrap().data, ArrayData::F64(vec![0.5, -1.0, 2.0]));
        assert_eq!(r.read("c").unwrap().data, ArrayData::F32(vec![1.5]));
        let missing = r.read("zz").unwrap_err();
        assert!(missing.to_string().contains("`zz`") && missing.to_string().contains("a, b, c"));
        // Truncation of the archive is detected.
        let err = NpzReader::new(&bytes[..bytes.len() / 2]).err().unwrap();
        assert!(err.to_string().contains("truncated"));
    }

    #[test]
    fn shape_mismatch_on_write_is_an_error() {
        let mut w = NpzWriter::new();
        let err = w.add("x", &[2, 2], &[1u8, 2, 3]).unwrap_err();
        assert!(err.to_string().contains("`x`"));
    }
}
