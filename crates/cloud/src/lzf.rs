//! LZF, the byte-oriented compressor of PCD's `binary_compressed` encoding.
//! Own code because the format is ~40 lines and we need bounds-checked
//! decoding that reports corrupt streams instead of panicking.

use crate::ParseError;

/// Decompresses an LZF stream into exactly `expected_len` bytes.
pub fn lzf_decompress(input: &[u8], expected_len: usize) -> Result<Vec<u8>, ParseError> {
    decompress(input, expected_len).map_err(ParseError::Lzf)
}

fn decompress(input: &[u8], expected_len: usize) -> Result<Vec<u8>, String> {
    let mut out: Vec<u8> = Vec::with_capacity(expected_len);
    let mut ip = 0usize;
    while ip < input.len() {
        let ctrl = input[ip] as usize;
        ip += 1;
        if ctrl < 32 {
            let len = ctrl + 1;
            if ip + len > input.len() {
                return Err(format!(
                    "compressed data is truncated (literal run at byte {} needs {len} bytes)",
                    ip - 1
                ));
            }
            if out.len() + len > expected_len {
                return Err(format!(
                    "compressed data expands past the declared {expected_len} bytes"
                ));
            }
            out.extend_from_slice(&input[ip..ip + len]);
            ip += len;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                let Some(&extra) = input.get(ip) else {
                    return Err("compressed data is truncated (back-reference length)".into());
                };
                len += extra as usize;
                ip += 1;
            }
            let Some(&low) = input.get(ip) else {
                return Err("compressed data is truncated (back-reference offset)".into());
            };
            ip += 1;
            let back = ((ctrl & 0x1f) << 8) + low as usize + 1;
            len += 2;
            if back > out.len() {
                return Err(format!(
                    "compressed data is corrupt (back-reference {back} bytes before the start)"
                ));
            }
            if out.len() + len > expected_len {
                return Err(format!(
                    "compressed data expands past the declared {expected_len} bytes"
                ));
            }
            let start = out.len() - back;
            // Overlapping copies are legal in LZF (run-length style), so copy byte by byte.
            for k in 0..len {
                let b = out[start + k];
                out.push(b);
            }
        }
    }
    if out.len() != expected_len {
        return Err(format!(
            "compressed data holds {} bytes, the header declares {expected_len}",
            out.len()
        ));
    }
    Ok(out)
}

/// Compresses with a greedy single-probe hash table (the classic LZF scheme).
pub fn lzf_compress(input: &[u8]) -> Vec<u8> {
    const HLOG: usize = 14;
    const MAX_OFF: usize = 1 << 13;
    const MAX_REF: usize = (1 << 8) + (1 << 3);
    let mut table = vec![usize::MAX; 1 << HLOG];
    let mut out = Vec::with_capacity(input.len() / 2 + 16);
    let mut lit_start = 0usize;
    let mut ip = 0usize;
    let flush_literals = |out: &mut Vec<u8>, from: usize, to: usize| {
        let mut s = from;
        while s < to {
            let n = (to - s).min(32);
            out.push((n - 1) as u8);
            out.extend_from_slice(&input[s..s + n]);
            s += n;
        }
    };
    while ip + 2 < input.len() {
        let h =
            ((input[ip] as usize) << 16 | (input[ip + 1] as usize) << 8 | input[ip + 2] as usize)
                .wrapping_mul(2654435761)
                >> (32 - HLOG)
                & ((1 << HLOG) - 1);
        let r = table[h];
        table[h] = ip;
        if r != usize::MAX && ip - r - 1 < MAX_OFF && input[r..r + 3] == input[ip..ip + 3] {
            let max_len = (input.len() - ip).min(MAX_REF);
            let mut len = 3;
            while len < max_len && input[r + len] == input[ip + len] {
                len += 1;
            }
            flush_literals(&mut out, lit_start, ip);
            let off = ip - r - 1;
            let l = len - 2;
            if l < 7 {
                out.push(((l << 5) | (off >> 8)) as u8);
            } else {
                out.push(((7 << 5) | (off >> 8)) as u8);
                out.push((l - 7) as u8);
            }
            out.push((off & 0xff) as u8);
            ip += len;
            lit_start = ip;
        } else {
            ip += 1;
        }
    }
    flush_literals(&mut out, lit_start, input.len());
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn overlapping_back_reference() {
        // literal "ab", then copy 6 bytes from 2 back: "abababab"
        let stream = [1u8, b'a', b'b', (4 << 5) as u8, 1];
        assert_eq!(lzf_decompress(&stream, 8).unwrap(), b"abababab");
    }

    #[test]
    fn corrupt_streams_are_errors() {
        assert!(lzf_decompress(&[5, 1, 2], 6).is_err());
        assert!(lzf_decompress(&[(1 << 5) as u8, 9], 3).is_err());
        assert!(lzf_decompress(&[0, 1], 5).is_err());
        assert!(lzf_decompress(&[0xe0], 20).is_err());
    }

    proptest! {
        #[test]
        fn roundtrip(data in proptest::collection::vec(0u8..4, 0..3000)) {
            let c = lzf_compress(&data);
            prop_assert_eq!(lzf_decompress(&c, data.len()).unwrap(), data);
        }
    }
}
