//! PLY reading (ascii, binary little-endian; vertex x y z as float or double)
//! and writing. Other elements (faces, …) are parsed only to be skipped.

use crate::{ParseError, PointCloud};

#[derive(Debug, Clone, Copy, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
    fn read(self, b: &[u8]) -> f64 {
        match self {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            Scalar::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            Scalar::I32 => i32::from_le_bytes(b[..4].try_into().unwrap()) as f64,
            Scalar::U32 => u32::from_le_bytes(b[..4].try_into().unwrap()) as f64,
            Scalar::F32 => f32::from_le_bytes(b[..4].try_into().unwrap()) as f64,
            Scalar::F64 => f64::from_le_bytes(b[..8].try_into().unwrap()),
        }
    }
}

#[derive(Debug, Clone)]
enum Property {
    Scalar(String, Scalar),
    List(Scalar, Scalar),
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

/// Parses a PLY file held in memory; returns the vertices as an unorganized cloud.
pub fn parse_ply(bytes: &[u8]) -> Result<PointCloud, ParseError> {
    parse(bytes).map_err(ParseError::Ply)
}

// The parser's own errors are its messages; the public API wraps them in a ParseError.
fn parse(bytes: &[u8]) -> Result<PointCloud, String> {
    let mut pos = 0usize;
    let mut elements: Vec<Element> = Vec::new();
    let mut format: Option<bool> = None; // Some(true) = binary LE, Some(false) = ascii
    let mut line_no = 0;
    loop {
        let Some(off) = bytes[pos..].iter().position(|&b| b == b'\n') else {
            return Err("PLY header has no end_header line (file truncated?)".into());
        };
        let line = std::str::from_utf8(&bytes[pos..pos + off])
            .map_err(|_| format!("PLY header line {} is not text", line_no + 1))?
            .trim();
        pos += off + 1;
        line_no += 1;
        let toks: Vec<&str> = line.split_whitespace().collect();
        match toks.first().copied() {
            _ if line_no == 1 => {
                if line != "ply" {
                    return Err("not a PLY file (first line is not 'ply')".into());
                }
            }
            Some("format") => {
                format = Some(match toks.get(1).copied() {
                    Some("ascii") => false,
                    Some("binary_little_endian") => true,
                    Some("binary_big_endian") => return Err("PLY binary_big_endian is not supported; convert to binary_little_endian or ascii".into()),
                    other => return Err(format!("PLY header line {line_no}: unknown format {other:?}")),
                })
            }
            Some("comment") | Some("obj_info") | None => {}
            Some("element") => {
                let (Some(name), Some(count)) = (toks.get(1), toks.get(2).and_then(|c| c.parse::<usize>().ok())) else {
                    return Err(format!("PLY header line {line_no}: malformed element line '{line}'"));
                };
                elements.push(Element { name: name.to_string(), count, props: Vec::new() });
            }
            Some("property") => {
                let el = elements.last_mut().ok_or(format!("PLY header line {line_no}: property before any element"))?;
                let bad = || format!("PLY header line {line_no}: malformed property line '{line}'");
                if toks.get(1) == Some(&"list") {
                    let (Some(c), Some(i)) = (toks.get(2).and_then(|s| Scalar::parse(s)), toks.get(3).and_then(|s| Scalar::parse(s))) else {
                        return Err(bad());
                    };
                    el.props.push(Property::List(c, i));
                } else {
                    let (Some(t), Some(name)) = (toks.get(1).and_then(|s| Scalar::parse(s)), toks.get(2)) else {
                        return Err(bad());
                    };
                    el.props.push(Property::Scalar(name.to_string(), t));
                }
            }
            Some("end_header") => break,
            Some(other) => return Err(format!("PLY header line {line_no}: unknown keyword '{other}'")),
        }
    }
    let binary = format.ok_or("PLY header has no format line")?;
    let vi = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or("PLY file has no vertex element")?;
    let vertex = &elements[vi];
    let idx = |n: &str| {
        vertex
            .props
            .iter()
            .position(|p| matches!(p, Property::Scalar(name, _) if name == n))
    };
    let (Some(ix), Some(iy), Some(iz)) = (idx("x"), idx("y"), idx("z")) else {
        return Err("PLY vertex element has no x, y and z properties".into());
    };
    for &i in &[ix, iy, iz] {
        if let Property::Scalar(name, t) = &vertex.props[i] {
            if !matches!(t, Scalar::F32 | Scalar::F64) {
                return Err(format!(
                    "PLY vertex property '{name}' must be float or double"
                ));
            }
        }
    }
    let body = &bytes[pos..];
    let mut out = Vec::new();
    if binary {
        let mut p = 0usize;
        for (ei, el) in elements.iter().enumerate() {
            let fixed: Option<usize> = el
                .props
                .iter()
                .map(|pr| {
                    if let Property::Scalar(_, t) = pr {
                        Some(t.size())
                    } else {
                        None
                    }
                })
                .sum();
            if ei == vi {
                let rec =
                    fixed.ok_or("PLY vertex element with list properties is not supported")?;
                let need = el.count.checked_mul(rec).ok_or("PLY size overflows")?;
                if body.len() < p + need {
                    return Err(format!("PLY binary data is truncated: {} vertices × {rec} bytes need {need} bytes, {} present", el.count, body.len().saturating_sub(p)));
                }
                let offs: Vec<usize> = el
                    .props
                    .iter()
                    .scan(0, |acc, pr| {
                        let o = *acc;
                        if let Property::Scalar(_, t) = pr {
                            *acc += t.size();
                        }
                        Some(o)
                    })
                    .collect();
                let types: Vec<Scalar> = el
                    .props
                    .iter()
                    .map(|pr| {
                        if let Property::Scalar(_, t) = pr {
                            *t
                        } else {
                            Scalar::U8
                        }
                    })
                    .collect();
                out.reserve(el.count);
                for k in 0..el.count {
                    let r = &body[p + k * rec..];
                    out.push([ix, iy, iz].map(|i| types[i].read(&r[offs[i]..]) as f32));
                }
                break;
            }
            // Skip an element before the vertices.
            for _ in 0..el.count {
                for pr in &el.props {
                    match pr {
                        Property::Scalar(_, t) => p += t.size(),
                        Property::List(c, i) => {
                            if body.len() < p + c.size() {
                                return Err(format!(
                                    "PLY binary data is truncated in element '{}'",
                                    el.name
                                ));
                            }
                            let n = c.read(&body[p..]) as usize;
                            p += c.size() + n * i.size();
                        }
                    }
                    if p > body.len() {
                        return Err(format!(
                            "PLY binary data is truncated in element '{}'",
                            el.name
                        ));
                    }
                }
            }
        }
    } else {
        let text = std::str::from_utf8(body).map_err(|_| "PLY ascii data is not text")?;
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        for (ei, el) in elements.iter().enumerate() {
            for k in 0..el.count {
                let line = lines.next().ok_or_else(|| {
                    format!(
                        "PLY ascii data ends early: element '{}' declares {} rows, found {k}",
                        el.name, el.count
                    )
                })?;
                if ei == vi {
                    let toks: Vec<&str> = line.split_whitespace().collect();
                    if toks.len() != el.props.len() {
                        return Err(format!(
                            "PLY vertex {k} has {} values, the header declares {}",
                            toks.len(),
                            el.props.len()
                        ));
                    }
                    let v = [ix, iy, iz].map(|i| toks[i].parse::<f64>().map(|x| x as f32));
                    match v {
                        [Ok(x), Ok(y), Ok(z)] => out.push([x, y, z]),
                        _ => {
                            return Err(format!(
                                "PLY vertex {k}: coordinates are not numbers ('{line}')"
                            ))
                        }
                    }
                }
            }
            if ei == vi {
                break;
            }
        }
    }
    Ok(PointCloud::unorganized(out))
}

/// Serialises the finite points of `cloud` as an ascii PLY.
pub fn write_ply_ascii(cloud: &PointCloud) -> Vec<u8> {
    use std::fmt::Write;
    let pts: Vec<&[f32; 3]> = cloud
        .points
        .iter()
        .filter(|p| crate::is_finite(p))
        .collect();
    let mut s = format!("ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nend_header\n", pts.len());
    for p in pts {
        let _ = writeln!(s, "{} {} {}", p[0], p[1], p[2]);
    }
    s.into_bytes()
}

/// Serialises the finite points of `cloud` as a binary little-endian PLY with double coordinates.
pub fn write_ply_binary(cloud: &PointCloud) -> Vec<u8> {
    let pts: Vec<&[f32; 3]> = cloud
        .points
        .iter()
        .filter(|p| crate::is_finite(p))
        .collect();
    let mut out = format!("ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty double x\nproperty double y\nproperty double z\nend_header\n", pts.len()).into_bytes();
    for p in pts {
        for v in p {
            out.extend_from_slice(&(*v as f64).to_le_bytes());
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roundtrip_ascii_and_binary() {
        let c = PointCloud::unorganized(vec![[0.1, 0.2, 0.3], [1.0, -2.0, 0.5]]);
        assert_eq!(parse_ply(&write_ply_ascii(&c)).unwrap(), c);
        assert_eq!(parse_ply(&write_ply_binary(&c)).unwrap(), c);
    }

    #[test]
    fn faces_before_vertices_are_skipped() {
        let mut f = b"ply\nformat binary_little_endian 1.0\nelement face 1\nproperty list uchar int vertex_indices\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nend_header\n".to_vec();
        f.push(3);
        for i in 0..3i32 {
            f.extend_from_slice(&i.to_le_bytes());
        }
        for v in [1.0f32, 2.0, 3.0] {
            f.extend_from_slice(&v.to_le_bytes());
        }
        f.push(255);
        assert_eq!(parse_ply(&f).unwrap().points, vec![[1.0, 2.0, 3.0]]);
    }

    #[test]
    fn malformed_files_are_errors() {
        assert!(
            parse_ply(b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n")
                .unwrap_err()
                .to_string()
                .contains("end_header")
        );
        assert!(parse_ply(b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n").unwrap_err().to_string().contains("ends early"));
        let c = PointCloud::unorganized(vec![[0.1, 0.2, 0.3]; 4]);
        let b = write_ply_binary(&c);
        assert!(parse_ply(&b[..b.len() - 1])
            .unwrap_err()
            .to_string()
            .contains("truncated"));
        assert!(parse_ply(b"ply\nformat binary_big_endian 1.0\nend_header\n").is_err());
    }
}
