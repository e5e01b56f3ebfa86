//! Point clouds for kitpick: the [`PointCloud`] type, and readers/writers for
//! PCD v0.7 (ascii, binary, binary_compressed), PLY (ascii, binary
//! little-endian) and 16-bit depth PNG images.
//!
//! The readers are our own rather than `pcd-rs` / `ply-rs`: those decode every
//! point into a heap-allocated record (a `Vec` of fields, or a hash map of
//! properties), which dominates the cost of a 5-million-point file, and their
//! errors do not name the header line or byte count that is wrong. Both formats
//! are small; owning them lets every malformed file get an error that says what
//! is wrong, and a header that lies about its size is caught before allocating.

mod depth;
mod lzf;
mod pcd;
mod ply;

pub use depth::{depth_to_cloud, read_depth_png, write_depth_png, DepthImage};
pub use lzf::{lzf_compress, lzf_decompress};
pub use pcd::{parse_pcd, write_pcd, PcdEncoding};
pub use ply::{parse_ply, write_ply_ascii, write_ply_binary};

use kitpick_geometry::Vec3;
use std::path::{Path, PathBuf};

/// A point cloud in one sensor frame (for kitpick's inputs: the camera
/// optical frame, metres). Organized clouds keep the image layout
/// (`width × height`, row-major) and mark missing returns with NaN.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    /// The points; missing ones are NaN in organized clouds.
    pub points: Vec<[f32; 3]>,
    /// Columns of an organized cloud, or the number of points.
    pub width: usize,
    /// Rows of an organized cloud, 1 for an unorganized one.
    pub height: usize,
}

impl PointCloud {
    /// An unorganized cloud.
    pub fn unorganized(points: Vec<[f32; 3]>) -> Self {
        let width = points.len();
        Self {
            points,
            width,
            height: 1,
        }
    }

    /// An organized cloud; `points.len()` must equal `width * height`.
    pub fn organized(points: Vec<[f32; 3]>, width: usize, height: usize) -> Option<Self> {
        (points.len() == width * height).then_some(Self {
            points,
            width,
            height,
        })
    }

    /// True when the cloud keeps an image layout with more than one row.
    pub fn is_organized(&self) -> bool {
        self.height > 1 && self.width * self.height == self.points.len()
    }

    /// Number of stored points (including NaN placeholders).
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when no points are stored.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Number of points whose three coordinates are finite.
    pub fn finite_count(&self) -> usize {
        self.points.iter().filter(|p| is_finite(p)).count()
    }

    /// Point `i` as a double-precision vector.
    #[inline]
    pub fn get(&self, i: usize) -> Vec3 {
        let p = self.points[i];
        Vec3::new(p[0] as f64, p[1] as f64, p[2] as f64)
    }
}

/// True when all three coordinates are finite.
#[inline]
pub fn is_finite(p: &[f32; 3]) -> bool {
    p[0].is_finite() && p[1].is_finite() && p[2].is_finite()
}

/// Why the bytes of a cloud file are not a cloud: the format, and what is
/// wrong in words (naming the header line, field or point).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ParseError {
    /// A PCD file's header or data breaks the format.
    #[error("{0}")]
    Pcd(String),
    /// A PLY file's header or data breaks the format.
    #[error("{0}")]
    Ply(String),
    /// LZF-compressed data that does not decompress to its declared size.
    #[error("{0}")]
    Lzf(String),
}

/// Why a cloud could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum CloudError {
    /// The file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// The file's content is not what its format requires.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong, in words.
        message: String,
    },
}

impl CloudError {
    fn format(path: &Path, message: impl Into<String>) -> Self {
        CloudError::Format {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
    fn io(path: &Path, source: std::io::Error) -> Self {
        CloudError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Point-cloud file formats kitpick reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CloudFormat {
    /// PCD v0.7.
    Pcd,
    /// Stanford PLY.
    Ply,
}

/// Reads a PCD or PLY file, chosen by its first bytes (falling back to the
/// extension), into a cloud in the file's own frame.
pub fn read_cloud(path: &Path) -> Result<PointCloud, CloudError> {
    let bytes = std::fs::read(path).map_err(|e| CloudError::io(path, e))?;
    if bytes.is_empty() {
        return Err(CloudError::format(path, "file is empty"));
    }
    let format = if bytes.starts_with(b"ply") {
        CloudFormat::Ply
    } else if bytes.starts_with(b"#")
        || bytes.starts_with(b"VERSION")
        || bytes.starts_with(b"FIELDS")
    {
        CloudFormat::Pcd
    } else {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
        {
            Some(e) if e == "ply" => CloudFormat::Ply,
            Some(e) if e == "pcd" => CloudFormat::Pcd,
            _ => {
                return Err(CloudError::format(
                    path,
                    "not a PCD or PLY file (unrecognised header)",
                ))
            }
        }
    };
    let parsed = match format {
        CloudFormat::Pcd => parse_pcd(&bytes),
        CloudFormat::Ply => parse_ply(&bytes),
    };
    parsed.map_err(|m| CloudError::format(path, m.to_string()))
}

/// Writes `cloud` as a PCD file with fields x y z (float32).
pub fn write_pcd_file(
    path: &Path,
    cloud: &PointCloud,
    encoding: PcdEncoding,
) -> Result<(), CloudError> {
    std::fs::write(path, write_pcd(cloud, encoding)).map_err(|e| CloudError::io(path, e))
}
