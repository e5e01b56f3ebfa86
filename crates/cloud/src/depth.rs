//! 16-bit depth images: reading and writing PNGs, and unprojection into an
//! organized cloud in the camera optical frame.

use crate::{CloudError, PointCloud};
use kitpick_geometry::PinholeIntrinsics;
use std::path::Path;

/// A depth image of raw 16-bit values (value × scale = metres, 0 = missing).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Row-major raw values.
    pub data: Vec<u16>,
}

/// Reads a single-channel 16-bit PNG. Any other pixel format is an error,
/// because an 8-bit or colour image would silently give wrong depths.
pub fn read_depth_png(path: &Path) -> Result<DepthImage, CloudError> {
    let reader = image::ImageReader::open(path).map_err(|e| CloudError::io(path, e))?;
    let reader = reader
        .with_guessed_format()
        .map_err(|e| CloudError::io(path, e))?;
    let img = reader
        .decode()
        .map_err(|e| CloudError::format(path, format!("not a readable image: {e}")))?;
    match img {
        image::DynamicImage::ImageLuma16(buf) => {
            let (width, height) = buf.dimensions();
            Ok(DepthImage {
                width,
                height,
                data: buf.into_raw(),
            })
        }
        other => Err(CloudError::format(
            path,
            format!(
                "a depth image must be a 16-bit single-channel PNG, this one is {:?}",
                other.color()
            ),
        )),
    }
}

/// Writes a depth image as a 16-bit greyscale PNG.
pub fn write_depth_png(path: &Path, depth: &DepthImage) -> Result<(), CloudError> {
    let buf = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(
        depth.width,
        depth.height,
        depth.data.clone(),
    )
    .ok_or_else(|| CloudError::format(path, "depth buffer size does not match width × height"))?;
    buf.save(path)
        .map_err(|e| CloudError::format(path, format!("cannot write PNG: {e}")))
}

/// Unprojects a depth image (value × `scale` metres along the optical axis)
/// into an organized cloud; missing (0) pixels become NaN.
pub fn depth_to_cloud(depth: &DepthImage, k: &PinholeIntrinsics, scale: f64) -> PointCloud {
    let (w, h) = (depth.width as usize, depth.height as usize);
    let mut pts = Vec::with_capacity(w * h);
    for v in 0..h {
        let ry = (v as f64 - k.cy) / k.fy;
        for u in 0..w {
            let raw = depth.data[v * w + u];
            if raw == 0 {
                pts.push([f32::NAN; 3]);
                continue;
            }
            let z = raw as f64 * scale;
            let rx = (u as f64 - k.cx) / k.fx;
            pts.push([(rx * z) as f32, (ry * z) as f32, z as f32]);
        }
    }
    PointCloud {
        points: pts,
        width: w,
        height: h,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unprojects_the_principal_point_on_axis() {
        let d = DepthImage {
            width: 3,
            height: 3,
            data: vec![0, 0, 0, 0, 500, 0, 0, 0, 1000],
        };
        let k = PinholeIntrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 1.0,
            cy: 1.0,
            width: 3,
            height: 3,
        };
        let c = depth_to_cloud(&d, &k, 0.001);
        assert_eq!(c.points[4], [0.0, 0.0, 0.5]);
        assert!(c.points[0][2].is_nan());
        assert!((c.points[8][0] - 0.01).abs() < 1e-6);
    }

    #[test]
    fn png_roundtrip_and_wrong_depth_type() {
        let dir = std::env::temp_dir().join(format!("kitpick-depth-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let d = DepthImage {
            width: 4,
            height: 2,
            data: (0..8).map(|i| i * 1000).collect(),
        };
        let p = dir.join("d.png");
        write_depth_png(&p, &d).unwrap();
        assert_eq!(read_depth_png(&p).unwrap(), d);
        let p8 = dir.join("g.png");
        image::GrayImage::new(4, 4).save(&p8).unwrap();
        let e = read_depth_png(&p8).unwrap_err().to_string();
        assert!(e.contains("16-bit"), "{e}");
        std::fs::write(dir.join("bad.png"), b"\x89PNG\r\n\x1a\nxx").unwrap();
        assert!(read_depth_png(&dir.join("bad.png")).is_err());
        std::fs::remove_dir_all(&dir).ok();
    }
}
