//! PCD v0.7 reading (ascii, binary, binary_compressed) and writing.

use crate::lzf::{lzf_compress, lzf_decompress};
use crate::{ParseError, PointCloud};

/// PCD data encodings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PcdEncoding {
    /// One text line per point.
    Ascii,
    /// Row-major little-endian records.
    Binary,
    /// LZF-compressed, column-major by field.
    BinaryCompressed,
}

#[derive(Debug, Clone)]
struct Field {
    name: String,
    size: usize,
    kind: u8,
    count: usize,
}

/// Where x, y, z sit in a record: byte offset (binary) or token index (ascii), and size.
#[derive(Debug, Clone, Copy)]
struct Coord {
    offset: usize,
    token: usize,
    size: usize,
    field: usize,
}

// Refuse absurd headers before allocating: 500 million points is 6 GB of xyz.
const MAX_POINTS: usize = 500_000_000;

/// Parses a PCD file held in memory. Errors are phrased for a human and
/// name the header line or size that is wrong.
pub fn parse_pcd(bytes: &[u8]) -> Result<PointCloud, ParseError> {
    parse(bytes).map_err(ParseError::Pcd)
}

// The parser's own errors are its messages; the public API wraps them in a ParseError.
fn parse(bytes: &[u8]) -> Result<PointCloud, String> {
    let mut pos = 0usize;
    let mut fields: Vec<String> = Vec::new();
    let mut sizes: Vec<usize> = Vec::new();
    let mut types: Vec<u8> = Vec::new();
    let mut counts: Option<Vec<usize>> = None;
    let mut width: Option<usize> = None;
    let mut height: Option<usize> = None;
    let mut points: Option<usize> = None;
    let mut data: Option<PcdEncoding> = None;
    let mut line_no = 0usize;
    while pos < bytes.len() {
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map(|i| pos + i)
            .unwrap_or(bytes.len());
        let raw = &bytes[pos..end];
        pos = (end + 1).min(bytes.len());
        line_no += 1;
        let line =
            std::str::from_utf8(raw).map_err(|_| format!("header line {line_no} is not text"))?;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut it = line.split_whitespace();
        let key = it.next().unwrap_or("").to_ascii_uppercase();
        let rest: Vec<&str> = it.collect();
        let parse_usizes = |what: &str| -> Result<Vec<usize>, String> {
            rest.iter()
                .map(|t| t.parse::<usize>().map_err(|_| format!("header line {line_no}: {what} value '{t}' is not a non-negative integer")))
                .collect()
        };
        let one = |what: &str| -> Result<usize, String> {
            let v = parse_usizes(what)?;
            if v.len() != 1 {
                return Err(format!(
                    "header line {line_no}: {what} needs exactly one value"
                ));
            }
            Ok(v[0])
        };
        match key.as_str() {
            "VERSION" => {}
            "FIELDS" => fields = rest.iter().map(|s| s.to_string()).collect(),
            "SIZE" => sizes = parse_usizes("SIZE")?,
            "TYPE" => {
                types = rest
                    .iter()
                    .map(|t| match t.to_ascii_uppercase().as_str() {
                        "F" => Ok(b'F'),
                        "I" => Ok(b'I'),
                        "U" => Ok(b'U'),
                        other => Err(format!(
                            "header line {line_no}: TYPE '{other}' is not F, I or U"
                        )),
                    })
                    .collect::<Result<_, _>>()?
            }
            "COUNT" => counts = Some(parse_usizes("COUNT")?),
            "WIDTH" => width = Some(one("WIDTH")?),
            "HEIGHT" => height = Some(one("HEIGHT")?),
            "VIEWPOINT" => {}
            "POINTS" => points = Some(one("POINTS")?),
            "DATA" => {
                data = Some(match rest.first().map(|s| s.to_ascii_lowercase()).as_deref() {
                    Some("ascii") => PcdEncoding::Ascii,
                    Some("binary") => PcdEncoding::Binary,
                    Some("binary_compressed") => PcdEncoding::BinaryCompressed,
                    Some(other) => return Err(format!("header line {line_no}: DATA '{other}' is not ascii, binary or binary_compressed")),
                    None => return Err(format!("header line {line_no}: DATA needs an encoding")),
                });
                break;
            }
            other => {
                return Err(format!(
                    "header line {line_no}: unknown PCD header keyword '{other}'"
                ))
            }
        }
    }
    let encoding = data.ok_or("PCD header has no DATA line (file truncated or not a PCD)")?;
    if fields.is_empty() {
        return Err("PCD header has no FIELDS line".into());
    }
    let counts = counts.unwrap_or_else(|| vec![1; fields.len()]);
    if sizes.len() != fields.len() || types.len() != fields.len() || counts.len() != fields.len() {
        return Err(format!(
            "PCD header is inconsistent: {} FIELDS but {} SIZE, {} TYPE and {} COUNT values",
            fields.len(),
            sizes.len(),
            types.len(),
            counts.len()
        ));
    }
    let defs: Vec<Field> = (0..fields.len())
        .map(|i| Field {
            name: fields[i].clone(),
            size: sizes[i],
            kind: types[i],
            count: counts[i],
        })
        .collect();
    for f in &defs {
        if ![1, 2, 4, 8].contains(&f.size) {
            return Err(format!(
                "field '{}' has SIZE {}, which is not 1, 2, 4 or 8",
                f.name, f.size
            ));
        }
        if f.count == 0 {
            return Err(format!("field '{}' has COUNT 0", f.name));
        }
    }
    let width = width.ok_or("PCD header has no WIDTH")?;
    let height = height.unwrap_or(1);
    let wh = width
        .checked_mul(height)
        .ok_or("PCD header WIDTH × HEIGHT overflows")?;
    let n = points.unwrap_or(wh);
    if n != wh {
        return Err(format!(
            "PCD header says POINTS {n} but WIDTH × HEIGHT = {width} × {height} = {wh}"
        ));
    }
    if n > MAX_POINTS {
        return Err(format!(
            "PCD header declares {n} points, more than the {MAX_POINTS} kitpick accepts"
        ));
    }
    let mut coords = [None::<Coord>; 3];
    let (mut offset, mut token) = (0usize, 0usize);
    for (fi, f) in defs.iter().enumerate() {
        let axis = match f.name.as_str() {
            "x" => Some(0),
            "y" => Some(1),
            "z" => Some(2),
            _ => None,
        };
        if let Some(a) = axis {
            if f.kind != b'F' || !(f.size == 4 || f.size == 8) || f.count != 1 {
                return Err(format!("field '{}' must be float32 or float64 with COUNT 1 (found TYPE {} SIZE {} COUNT {})", f.name, f.kind as char, f.size, f.count));
            }
            coords[a] = Some(Coord {
                offset,
                token,
                size: f.size,
                field: fi,
            });
        }
        offset += f.size * f.count;
        token += f.count;
    }
    let point_size = offset;
    let tokens_per_point = token;
    let [Some(cx), Some(cy), Some(cz)] = coords else {
        return Err(format!(
            "PCD has no x, y and z fields (FIELDS {})",
            fields.join(" ")
        ));
    };
    let coords = [cx, cy, cz];
    let body = &bytes[pos..];
    let pts = match encoding {
        PcdEncoding::Ascii => parse_ascii(body, n, tokens_per_point, &coords)?,
        PcdEncoding::Binary => {
            let need = n.checked_mul(point_size).ok_or("PCD size overflows")?;
            if body.len() < need {
                return Err(format!(
                    "binary data is truncated: header declares {n} points × {point_size} bytes = {need} bytes, the file holds {}",
                    body.len()
                ));
            }
            let mut out = Vec::with_capacity(n);
            for i in 0..n {
                let rec = &body[i * point_size..(i + 1) * point_size];
                out.push(coords.map(|c| read_float(&rec[c.offset..c.offset + c.size])));
            }
            out
        }
        PcdEncoding::BinaryCompressed => {
            if body.len() < 8 {
                return Err("binary_compressed data is truncated (no size words)".into());
            }
            let csize = u32::from_le_bytes(body[0..4].try_into().unwrap()) as usize;
            let usize_ = u32::from_le_bytes(body[4..8].try_into().unwrap()) as usize;
            let need = n.checked_mul(point_size).ok_or("PCD size overflows")?;
            if usize_ != need {
                return Err(format!(
                    "binary_compressed data declares {usize_} uncompressed bytes but {n} points × {point_size} bytes = {need}"
                ));
            }
            if body.len() < 8 + csize {
                return Err(format!("binary_compressed data is truncated: {csize} compressed bytes declared, {} present", body.len() - 8));
            }
            let raw = if n == 0 {
                Vec::new()
            } else {
                lzf_decompress(&body[8..8 + csize], need).map_err(|e| e.to_string())?
            };
            // Column-major by field: field k's block starts at n × (sum of the sizes before it).
            let mut starts = Vec::with_capacity(defs.len());
            let mut acc = 0usize;
            for f in &defs {
                starts.push(acc);
                acc += n * f.size * f.count;
            }
            let mut out = Vec::with_capacity(n);
            for i in 0..n {
                out.push(coords.map(|c| {
                    let s = starts[c.field] + i * c.size;
                    read_float(&raw[s..s + c.size])
                }));
            }
            out
        }
    };
    Ok(PointCloud {
        points: pts,
        width,
        height,
    })
}

#[inline]
fn read_float(b: &[u8]) -> f32 {
    if b.len() == 8 {
        f64::from_le_bytes(b.try_into().unwrap()) as f32
    } else {
        f32::from_le_bytes(b.try_into().unwrap())
    }
}

fn parse_ascii(
    body: &[u8],
    n: usize,
    tokens_per_point: usize,
    coords: &[Coord; 3],
) -> Result<Vec<[f32; 3]>, String> {
    let text = std::str::from_utf8(body).map_err(|_| "ascii data is not text")?;
    // Do not trust the header with the allocation: a line holds at least 2 bytes per token.
    let mut out = Vec::with_capacity(n.min(body.len() / (2 * tokens_per_point).max(1) + 1));
    for (li, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        if out.len() == n {
            return Err(format!(
                "ascii data has more than the {n} points the header declares"
            ));
        }
        let mut p = [f32::NAN; 3];
        let mut count = 0usize;
        for (ti, tok) in line.split_ascii_whitespace().enumerate() {
            count += 1;
            for (a, c) in coords.iter().enumerate() {
                if c.token == ti {
                    p[a] = tok.parse::<f64>().map_err(|_| {
                        format!(
                            "ascii data point {} (data line {}): '{tok}' is not a number",
                            out.len(),
                            li + 1
                        )
                    })? as f32;
                }
            }
        }
        if count != tokens_per_point {
            return Err(format!(
                "ascii data point {} has {count} values, the header declares {tokens_per_point}",
                out.len()
            ));
        }
        out.push(p);
    }
    if out.len() != n {
        return Err(format!(
            "ascii data holds {} points, the header declares {n}",
            out.len()
        ));
    }
    Ok(out)
}

/// Serialises `cloud` as PCD v0.7 with fields x y z (float32).
pub fn write_pcd(cloud: &PointCloud, encoding: PcdEncoding) -> Vec<u8> {
    let n = cloud.points.len();
    let (w, h) = if cloud.width * cloud.height == n {
        (cloud.width, cloud.height)
    } else {
        (n, 1)
    };
    let enc = match encoding {
        PcdEncoding::Ascii => "ascii",
        PcdEncoding::Binary => "binary",
        PcdEncoding::BinaryCompressed => "binary_compressed",
    };
    let mut out = format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {w}\nHEIGHT {h}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {enc}\n"
    )
    .into_bytes();
    match encoding {
        PcdEncoding::Ascii => {
            use std::fmt::Write;
            let mut s = String::with_capacity(n * 30);
            for p in &cloud.points {
                let _ = writeln!(s, "{} {} {}", p[0], p[1], p[2]);
            }
            out.extend_from_slice(s.as_bytes());
        }
        PcdEncoding::Binary => {
            out.reserve(n * 12);
            for p in &cloud.points {
                for v in p {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
        PcdEncoding::BinaryCompressed => {
            let mut raw = Vec::with_capacity(n * 12);
            for a in 0..3 {
                for p in &cloud.points {
                    raw.extend_from_slice(&p[a].to_le_bytes());
                }
            }
            let c = lzf_compress(&raw);
            out.extend_from_slice(&(c.len() as u32).to_le_bytes());
            out.extend_from_slice(&(raw.len() as u32).to_le_bytes());
            out.extend_from_slice(&c);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> PointCloud {
        let pts = (0..12)
            .map(|i| {
                if i == 5 {
                    [f32::NAN; 3]
                } else {
                    [i as f32 * 0.1, -(i as f32) * 0.01, 0.5 + i as f32 * 0.001]
                }
            })
            .collect();
        PointCloud::organized(pts, 4, 3).unwrap()
    }

    fn same(a: &PointCloud, b: &PointCloud) -> bool {
        a.width == b.width
            && a.height == b.height
            && a.points
                .iter()
                .zip(&b.points)
                .all(|(p, q)| (0..3).all(|k| (p[k].is_nan() && q[k].is_nan()) || p[k] == q[k]))
    }

    #[test]
    fn roundtrip_all_encodings() {
        let c = sample();
        for enc in [
            PcdEncoding::Ascii,
            PcdEncoding::Binary,
            PcdEncoding::BinaryCompressed,
        ] {
            let back = parse_pcd(&write_pcd(&c, enc)).unwrap();
            assert!(same(&c, &back), "{enc:?}");
        }
    }

    #[test]
    fn float64_and_extra_fields() {
        let mut f = b"VERSION 0.7\nFIELDS rgb x y z intensity\nSIZE 4 8 8 8 2\nTYPE U F F F U\nCOUNT 1 1 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary\n".to_vec();
        for i in 0..2 {
            f.extend_from_slice(&7u32.to_le_bytes());
            for v in [1.0f64 + i as f64, 2.0, 3.0] {
                f.extend_from_slice(&v.to_le_bytes());
            }
            f.extend_from_slice(&9u16.to_le_bytes());
        }
        let c = parse_pcd(&f).unwrap();
        assert_eq!(c.points, vec![[1.0, 2.0, 3.0], [2.0, 2.0, 3.0]]);
        let a = b"FIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nWIDTH 2\nPOINTS 2\nDATA ascii\n1 2 3 4.2e6\nnan nan nan 0\n";
        let c = parse_pcd(a).unwrap();
        assert_eq!(c.points[0], [1.0, 2.0, 3.0]);
        assert!(c.points[1][0].is_nan());
    }

    #[test]
    fn lies_and_truncation_are_errors() {
        let c = sample();
        let good = write_pcd(&c, PcdEncoding::Binary);
        let e = parse_pcd(&good[..good.len() - 5]).unwrap_err().to_string();
        assert!(e.contains("truncated"), "{e}");
        let s = String::from_utf8_lossy(&write_pcd(&c, PcdEncoding::Ascii))
            .replace("POINTS 12", "POINTS 13");
        assert!(parse_pcd(s.as_bytes())
            .unwrap_err()
            .to_string()
            .contains("POINTS 13"));
        let s = String::from_utf8_lossy(&write_pcd(&c, PcdEncoding::Ascii)).replace(
            "WIDTH 4\nHEIGHT 3\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 12",
            "WIDTH 4000000000\nHEIGHT 3000\nPOINTS 12000000000000",
        );
        assert!(parse_pcd(s.as_bytes()).is_err());
        let comp = write_pcd(&c, PcdEncoding::BinaryCompressed);
        assert!(parse_pcd(&comp[..comp.len() - 3]).is_err());
        assert!(parse_pcd(b"").is_err());
        assert!(
            parse_pcd(b"FIELDS a b\nSIZE 4 4\nTYPE F F\nWIDTH 1\nDATA ascii\n1 2\n")
                .unwrap_err()
                .to_string()
                .contains("no x, y and z")
        );
        assert!(
            parse_pcd(b"FIELDS x y z\nSIZE 4 4\nTYPE F F F\nWIDTH 1\nDATA ascii\n1 2 3\n")
                .unwrap_err()
                .to_string()
                .contains("inconsistent")
        );
        assert!(
            parse_pcd(b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nDATA ascii\n1 2\n").is_err()
        );
        assert!(
            parse_pcd(b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nDATA ascii\n1 zz 3\n")
                .unwrap_err()
                .to_string()
                .contains("'zz'")
        );
    }
}
