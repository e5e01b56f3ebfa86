//! The marker detector.

use crate::{rotate_code, Dictionary};
use image::GrayImage;
use imageproc::geometry::{approximate_polygon_dp, arc_length};
use imageproc::point::Point;
use nalgebra::{Matrix3, SMatrix, SVector};
use rayon::prelude::*;

/// Detector settings (the defaults suit 640×480 to 1280×720 warehouse images).
#[derive(Debug, Clone)]
pub struct DetectorConfig {
    /// Adaptive-threshold window sizes in pixels (odd). Small windows find
    /// small markers, large ones keep large markers' borders whole.
    pub windows: Vec<u32>,
    /// A pixel is dark when it is this many grey levels below its window's mean.
    pub threshold_offset: f32,
    /// Smallest candidate perimeter, pixels (a 12 px marker has 48).
    pub min_perimeter: f64,
    /// Douglas–Peucker tolerance as a fraction of the contour length.
    pub approx_rate: f64,
    /// Shortest quadrilateral side as a fraction of the perimeter.
    pub min_side_rate: f64,
    /// Border cells allowed to read white, as a fraction of the border.
    pub max_border_error_rate: f64,
    /// Fraction of the dictionary's correction capacity used (OpenCV: 0.6).
    pub error_correction_rate: f64,
    /// Least grey-level spread between black and white cells.
    pub min_contrast: f64,
    /// Sub-pixel refinement of the sides and corners.
    pub refine: bool,
    /// Markers with a corner closer than this to the image border are
    /// dropped (OpenCV's `minDistanceToBorder`): a marker cut by the border
    /// can still decode, but its outer corner lies on the border, not on the marker.
    pub min_distance_to_border: f64,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            windows: vec![3, 9, 23],
            threshold_offset: 7.0,
            min_perimeter: 40.0,
            approx_rate: 0.03,
            min_side_rate: 0.1,
            max_border_error_rate: 0.25,
            error_correction_rate: 0.6,
            min_contrast: 20.0,
            refine: true,
            min_distance_to_border: 3.0,
        }
    }
}

/// A detected marker.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    /// Marker ID in the dictionary.
    pub id: u32,
    /// Corners (printed top-left, top-right, bottom-right, bottom-left),
    /// pixels, centre of the top-left pixel = (0, 0).
    pub corners: [[f64; 2]; 4],
    /// Bits that had to be corrected.
    pub hamming: u32,
}

type Quad = [[f64; 2]; 4];

/// Finds the markers of `dict` in a greyscale image. For a stream of frames,
/// [`MarkerDetector`] keeps its buffers between calls.
pub fn detect_markers(img: &GrayImage, dict: &Dictionary, cfg: &DetectorConfig) -> Vec<Marker> {
    MarkerDetector::default().detect(img, dict, cfg)
}

/// A detector that reuses its image-sized buffers (summed-area table, and a
/// mask and labels per threshold window) from frame to frame: a few MB a
/// frame that would otherwise be page-faulted in anew each time.
///
/// In a rayon pool of more than one thread (the global one by default) the
/// threshold windows and the candidates are worked on in parallel; in a
/// pool of one the same steps run in sequence, without rayon's overhead.
/// Either way the result is the same, in the same order.
#[derive(Debug, Default)]
pub struct MarkerDetector {
    integral: Vec<u32>,
    windows: Vec<WindowBuffers>,
}

/// One threshold window's mask, component labels and component tables.
#[derive(Debug, Default)]
struct WindowBuffers {
    bin: Vec<u8>,
    labels: Vec<u32>,
    comps: Components,
}

impl MarkerDetector {
    /// Finds the markers of `dict` in a greyscale image.
    pub fn detect(
        &mut self,
        img: &GrayImage,
        dict: &Dictionary,
        cfg: &DetectorConfig,
    ) -> Vec<Marker> {
        let (w, h) = img.dimensions();
        if w < 8 || h < 8 {
            return Vec::new();
        }
        let parallel = rayon::current_num_threads() > 1;
        let integral = Integral::new(img, std::mem::take(&mut self.integral), parallel);
        self.windows
            .resize_with(cfg.windows.len(), Default::default);
        // The same border found at several window sizes is decoded from each
        // (one reading may fail where another succeeds) and merged later.
        let per_window = |(buf, &win): (&mut WindowBuffers, &u32)| -> Vec<Quad> {
            threshold(
                img,
                &integral,
                win.max(3) | 1,
                cfg.threshold_offset,
                &mut buf.bin,
                parallel,
            );
            // quads_in leaves the labels all zero, so only a new size needs a fill.
            if buf.labels.len() != (w * h) as usize {
                buf.labels.clear();
                buf.labels.resize((w * h) as usize, 0);
            }
            quads_in(
                &buf.bin,
                w as usize,
                h as usize,
                cfg,
                &mut buf.labels,
                &mut buf.comps,
            )
        };
        let quads: Vec<Quad> = if parallel {
            self.windows
                .par_iter_mut()
                .zip(&cfg.windows)
                .map(per_window)
                .collect::<Vec<_>>()
                .concat()
        } else {
            self.windows
                .iter_mut()
                .zip(&cfg.windows)
                .flat_map(per_window)
                .collect()
        };
        self.integral = integral.sum;
        decode_all(img, dict, cfg, quads, parallel)
    }
}

/// Decodes, refines and merges the candidate quadrilaterals (the reading of
/// each in parallel when `parallel`, the merge in candidate order).
fn decode_all(
    img: &GrayImage,
    dict: &Dictionary,
    cfg: &DetectorConfig,
    quads: Vec<Quad>,
    parallel: bool,
) -> Vec<Marker> {
    let max_err = (dict.max_correction as f64 * cfg.error_correction_rate).floor() as u32;
    let quads = without_repeats(quads);
    let read = |quad: &Quad| read_candidate(img, quad, dict, cfg, max_err);
    let readings: Vec<Option<Marker>> = if parallel {
        quads.par_iter().map(read).collect()
    } else {
        quads.iter().map(read).collect()
    };
    let mut found: Vec<Marker> = Vec::new();
    for m in readings.into_iter().flatten() {
        // A marker read twice (nested contours): keep the cleaner reading.
        if let Some(prev) = found
            .iter_mut()
            .find(|o| o.id == m.id && same_quad(&o.corners, &m.corners))
        {
            if m.hamming < prev.hamming {
                *prev = m;
            }
        } else {
            found.push(m);
        }
    }
    found.sort_by_key(|m| m.id);
    found
}

/// The quadrilaterals in their order, each only the first time it occurs.
///
/// A clean marker's border is often the very same contour in two or three
/// threshold windows (a third of all candidates, on the benchmark images).
/// Its reading depends on the quad alone, so reading it again (decode,
/// refine, decode: half the detector's time on a frame with many markers)
/// could only give the same marker, which the merge would drop.
fn without_repeats(quads: Vec<Quad>) -> Vec<Quad> {
    let bits = |q: &Quad| q.map(|c| c.map(f64::to_bits));
    let mut order: Vec<usize> = (0..quads.len()).collect();
    order.sort_by_key(|&i| (bits(&quads[i]), i));
    let mut repeat = vec![false; quads.len()];
    for pair in order.windows(2) {
        repeat[pair[1]] = bits(&quads[pair[0]]) == bits(&quads[pair[1]]);
    }
    quads
        .into_iter()
        .zip(repeat)
        .filter_map(|(q, r)| (!r).then_some(q))
        .collect()
}

/// Decodes one candidate, refining its corners; the marker if it reads as one.
fn read_candidate(
    img: &GrayImage,
    quad: &Quad,
    dict: &Dictionary,
    cfg: &DetectorConfig,
    max_err: u32,
) -> Option<Marker> {
    // A contour's corners on a small, blurred marker are off by a pixel or
    // two, a third of a cell: read again after refining unless the first
    // reading shows no dark border at all (most clutter), which saves
    // refining every speck.
    let first = decode(img, quad, dict, cfg, max_err);
    let (quad, reading) = match first {
        Reading::Border(frac) if frac > 0.5 => return None,
        _ if cfg.refine => {
            let (refined, support) = refine_corners(img, quad, dict.bits + 2);
            // A side whose edge was found along less than half of it
            // (a corner cut, a neighbour's edge) gives a corner we cannot trust.
            if support < 0.5 {
                return None;
            }
            // A marker that no longer reads after refinement has corners
            // we cannot trust: a wrong pose is worse than a miss.
            match decode(img, &refined, dict, cfg, max_err) {
                r @ Reading::Marker(..) => (refined, r),
                _ => return None,
            }
        }
        _ => (*quad, first),
    };
    let Reading::Marker(id, rot, dist) = reading else {
        return None;
    };
    // Rotate so that corner 0 is the printed marker's top-left.
    let mut corners = quad;
    corners.rotate_left(rot);
    let (wf, hf) = (img.width() as f64, img.height() as f64);
    let b = cfg.min_distance_to_border;
    corners
        .iter()
        .all(|c| {
            c[0].is_finite()
                && c[1].is_finite()
                && c[0] >= b
                && c[1] >= b
                && c[0] <= wf - 1.0 - b
                && c[1] <= hf - 1.0 - b
        })
        .then_some(Marker {
            id: id as u32,
            corners,
            hamming: dist,
        })
}

/// Summed-area table for O(1) window means.
struct Integral {
    w: usize,
    h: usize,
    sum: Vec<u32>,
}

impl Integral {
    /// The table of `img` in `sum`'s memory; in bands of rows in parallel
    /// when `parallel`: every other step waits for it.
    fn new(img: &GrayImage, mut sum: Vec<u32>, parallel: bool) -> Self {
        let (w, h) = (img.width() as usize, img.height() as usize);
        let stride = w + 1;
        // Every entry is written below: a buffer of the right size needs no
        // fill (3.7 MB for a 1280×720 frame).
        if sum.len() != stride * (h + 1) {
            sum.clear();
            sum.resize(stride * (h + 1), 0);
        }
        sum[..stride].fill(0);
        let raw = img.as_raw();
        let bands = if parallel {
            rayon::current_num_threads().min(h / 64).max(1)
        } else {
            1
        };
        if bands == 1 {
            sum_rows(raw, w, &mut sum[stride..]);
            return Self { w, h, sum };
        }
        // Each band is summed as if the image began at its first row; then
        // each band in turn gets the true sums above it (the bottom row of
        // the band before it, by then true) added to every row.
        let rows_per = h.div_ceil(bands);
        sum[stride..]
            .par_chunks_mut(rows_per * stride)
            .zip(raw.par_chunks(rows_per * w))
            .for_each(|(dst, px)| sum_rows(px, w, dst));
        for band in 1..h.div_ceil(rows_per) {
            // Table rows: image row y is table row y + 1.
            let top = band * rows_per;
            let end = ((band + 1) * rows_per).min(h);
            let (done, rest) = sum.split_at_mut((top + 1) * stride);
            let offset = &done[top * stride..];
            rest[..(end - top) * stride]
                .par_chunks_mut(stride)
                .for_each(|row| {
                    for (s, &o) in row.iter_mut().zip(offset) {
                        *s += o;
                    }
                });
        }
        Self { w, h, sum }
    }
}

/// Sums the rows of `px` (`w` wide) into `dst` (rows of `w + 1`, the first
/// entry 0) as a summed-area table whose row above the first is all zero.
fn sum_rows(px: &[u8], w: usize, dst: &mut [u32]) {
    let stride = w + 1;
    for (y, p) in px.chunks_exact(w).enumerate() {
        let (above, here) = dst.split_at_mut(y * stride);
        let here = &mut here[..stride];
        here[0] = 0;
        // Zipped slices: no bounds check in the loop, whose only chain is
        // the row's running sum.
        let mut row = 0u32;
        if y == 0 {
            for (s, &v) in here[1..].iter_mut().zip(p) {
                row += v as u32;
                *s = row;
            }
        } else {
            let above = &above[(y - 1) * stride + 1..];
            for ((s, &a), &v) in here[1..].iter_mut().zip(above).zip(p) {
                row += v as u32;
                *s = a + row;
            }
        }
    }
}

/// Dark pixels (below the window mean minus `offset`) become 1, written into `out`.
/// Rows are done in parallel bands when `parallel` (each row depends only on
/// the summed-area table).
fn threshold(
    img: &GrayImage,
    ii: &Integral,
    win: u32,
    offset: f32,
    out: &mut Vec<u8>,
    parallel: bool,
) {
    let (w, h) = (ii.w, ii.h);
    // Every byte is written below: a buffer of the right size needs no fill.
    if out.len() != w * h {
        out.clear();
        out.resize(w * h, 0);
    }
    if parallel {
        out.par_chunks_mut(w)
            .enumerate()
            .with_min_len(32)
            .for_each(|(y, dst)| threshold_row(img, ii, win, offset, y, dst));
    } else {
        for (y, dst) in out.chunks_mut(w).enumerate() {
            threshold_row(img, ii, win, offset, y, dst);
        }
    }
}

/// Row `y` of [`threshold`] into `dst`.
fn threshold_row(img: &GrayImage, ii: &Integral, win: u32, offset: f32, y: usize, dst: &mut [u8]) {
    let (w, h) = (ii.w, ii.h);
    let r = (win / 2) as usize;
    let raw = img.as_raw();
    let off = offset.max(0.0) as i64;
    let stride = w + 1;
    {
        let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
        let (top, bot) = (
            &ii.sum[y0 * stride..(y0 + 1) * stride],
            &ii.sum[y1 * stride..(y1 + 1) * stride],
        );
        let dy = (y1 - y0) as i64;
        let row = &raw[y * w..(y + 1) * w];
        // pixel < mean − off  ⇔  (pixel + off)·area < window sum, in integers.
        let at = |x: usize, x0: usize, x1: usize| -> u8 {
            let sum = (bot[x1] + top[x0]) as i64 - (top[x1] + bot[x0]) as i64;
            let area = (x1 - x0) as i64 * dy;
            (((row[x] as i64) + off) * area < sum) as u8
        };
        let (left, right) = (r.min(w), w.saturating_sub(r + 1).max(r.min(w)));
        for (x, d) in dst.iter_mut().enumerate().take(left) {
            *d = at(x, 0, (x + r + 1).min(w));
        }
        // Interior: the window never clips, so its area is constant; written
        // as a zip over slices so the compiler can vectorise it.
        if right > left {
            let area = (2 * r + 1) as u32 * dy as u32;
            let off = off as u32;
            let n = right - left;
            let (t0, t1) = (
                &top[left - r..left - r + n],
                &top[left + r + 1..left + r + 1 + n],
            );
            let (b0, b1) = (
                &bot[left - r..left - r + n],
                &bot[left + r + 1..left + r + 1 + n],
            );
            for (((d, &p), (&a0, &a1)), (&c0, &c1)) in dst[left..right]
                .iter_mut()
                .zip(&row[left..right])
                .zip(t0.iter().zip(t1))
                .zip(b0.iter().zip(b1))
            {
                let sum = c1.wrapping_add(a0).wrapping_sub(a1).wrapping_sub(c0);
                *d = ((p as u32 + off) * area < sum) as u8;
            }
        }
        for (x, d) in dst.iter_mut().enumerate().skip(right.max(left)) {
            *d = at(x, x.saturating_sub(r), w);
        }
    }
}

/// Convex quadrilaterals among the outer borders of dark regions.
///
/// Own connected components and border tracing rather than a general
/// contour finder: a cluttered warehouse image has thousands of dark specks,
/// and only components whose bounding box could hold a marker are traced.
fn quads_in(
    bin: &[u8],
    w: usize,
    h: usize,
    cfg: &DetectorConfig,
    labels: &mut [u32],
    tables: &mut Components,
) -> Vec<Quad> {
    let max_perimeter = 4.0 * w.max(h) as f64;
    let min_side = (cfg.min_perimeter / 4.0 * 0.6).max(4.0) as usize;
    tables.find(bin, w, h);
    let Components {
        runs,
        run_comp,
        comps,
        ..
    } = &*tables;
    let keep: Vec<bool> = comps
        .iter()
        .map(|c| {
            let (bw, bh) = ((c.x1 - c.x0 + 1) as usize, (c.y1 - c.y0 + 1) as usize);
            // Big enough for a marker, and a border ring holds at least a
            // few pixels per unit of perimeter.
            bw >= min_side
                && bh >= min_side
                && 2.0 * ((bw + bh) as f64) <= 1.5 * max_perimeter
                && c.count as f64 >= 0.5 * (bw + bh) as f64
        })
        .collect();
    // Paint only the candidates' labels (the specks of a cluttered image are most of the runs).
    let paint = |labels: &mut [u32], clear: bool| {
        for (&(y, s, e), &c) in runs.iter().zip(run_comp) {
            if keep[c as usize] {
                let v = if clear { 0 } else { c + 1 };
                let (y, s, e) = (y as usize, s as usize, e as usize);
                labels[y * w + s..=y * w + e]
                    .iter_mut()
                    .for_each(|l| *l = v);
            }
        }
    };
    paint(labels, false);
    let mut out = Vec::new();
    for (id, c) in comps.iter().enumerate() {
        if !keep[id] {
            continue;
        }
        let start = (c.start.0 as usize, c.start.1 as usize);
        let pts = trace(labels, w, h, id as u32 + 1, start);
        let len = arc_length(&pts, true);
        if len < cfg.min_perimeter || len > max_perimeter {
            continue;
        }
        let eps = (cfg.approx_rate * len).max(1.5);
        let poly: Vec<Point<i32>> = approximate_polygon_dp(&pts, eps, true);
        // Douglas–Peucker keeps a closed contour's start point, which usually
        // lies mid-side: drop vertices that sit on the line of their neighbours.
        let Some(mut q) =
            drop_collinear(poly.iter().map(|p| [p.x as f64, p.y as f64]).collect(), eps)
        else {
            continue;
        };
        if !convex(&q) {
            continue;
        }
        let shortest = (0..4)
            .map(|k| dist(&q[k], &q[(k + 1) % 4]))
            .fold(f64::MAX, f64::min);
        if shortest < cfg.min_side_rate * len || shortest < 3.0 {
            continue;
        }
        // Corners on the image border cannot be refined or trusted.
        let (wf, hf) = (w as f64, h as f64);
        if q.iter()
            .any(|p| p[0] < 1.0 || p[1] < 1.0 || p[0] > wf - 2.0 || p[1] > hf - 2.0)
        {
            continue;
        }
        // Clockwise as seen in the image (y down).
        if cross(&q[0], &q[1], &q[2]) < 0.0 {
            q.swap(1, 3);
        }
        out.push(q);
    }
    paint(labels, true);
    out
}

/// A horizontal run of mask pixels: (row, first column, last column).
/// `u32`s: a cluttered frame's masks hold tens of thousands of runs, and
/// the tables' size is what their passes cost.
type Run = (u32, u32, u32);

/// Bounding box, size and first (top-left-most) pixel of a component.
#[derive(Debug, Clone, Copy)]
struct Comp {
    x0: u32,
    x1: u32,
    y0: u32,
    y1: u32,
    count: u32,
    start: (u32, u32),
}

/// The 8-connected components of a mask ([`Components::find`]), in tables
/// kept from frame to frame so that their memory is not requested (and
/// page-faulted in) anew for every window of every frame.
#[derive(Debug, Default)]
struct Components {
    /// The runs `(y, x0, x1)`, in raster order.
    runs: Vec<Run>,
    /// Per run: its component.
    run_comp: Vec<u32>,
    /// The components, in the order of their first runs.
    comps: Vec<Comp>,
    /// Union–find parent per run.
    parent: Vec<u32>,
    /// Per root run: its component (`u32::MAX` before it has one).
    comp_of: Vec<u32>,
}

impl Components {
    /// The components of `bin` (`w` × `h`, bytes 0 or 1), by runs and
    /// union–find. Labels are not painted here: only candidates are, later.
    fn find(&mut self, bin: &[u8], w: usize, h: usize) {
        let Self {
            runs,
            run_comp,
            comps,
            parent,
            comp_of,
        } = self;
        runs.clear();
        parent.clear();
        comps.clear();
        fn root(p: &mut [u32], mut i: u32) -> u32 {
            while p[i as usize] != i {
                p[i as usize] = p[p[i as usize] as usize];
                i = p[i as usize];
            }
            i
        }
        let mut prev: std::ops::Range<usize> = 0..0;
        for (y, row) in bin.chunks_exact(w).take(h).enumerate() {
            let first = runs.len();
            row_runs(row, |s, e| {
                parent.push(runs.len() as u32);
                runs.push((y as u32, s as u32, e as u32));
            });
            // Join with overlapping runs of the row above (8-connected: one pixel of slack).
            let mut j = prev.start;
            for i in first..runs.len() {
                let (_, s, e) = runs[i];
                while j < prev.end && runs[j].2 + 1 < s {
                    j += 1;
                }
                let mut k = j;
                while k < prev.end && runs[k].1 <= e + 1 {
                    let (a, b) = (root(parent, i as u32), root(parent, k as u32));
                    if a != b {
                        parent[a.max(b) as usize] = a.min(b);
                    }
                    k += 1;
                }
            }
            prev = first..runs.len();
        }
        comp_of.clear();
        comp_of.resize(runs.len(), u32::MAX);
        run_comp.clear();
        run_comp.reserve(runs.len());
        for (i, &(y, s, e)) in runs.iter().enumerate() {
            let r = root(parent, i as u32) as usize;
            if comp_of[r] == u32::MAX {
                comp_of[r] = comps.len() as u32;
                // Runs come in raster order: the root's first run starts the component.
                comps.push(Comp {
                    x0: s,
                    x1: e,
                    y0: y,
                    y1: y,
                    count: 0,
                    start: (s, y),
                });
            }
            let c = comp_of[r];
            run_comp.push(c);
            let cm = &mut comps[c as usize];
            cm.x0 = cm.x0.min(s);
            cm.x1 = cm.x1.max(e);
            cm.y1 = y;
            cm.count += e - s + 1;
        }
    }
}

/// Calls `emit(first, last)` for each run of non-zero bytes of `row` (each
/// byte 0 or 1), left to right.
///
/// Sixty-four mask bytes at a time are packed into one word's bits, and the
/// runs' ends are found by counting trailing zeros: the cost goes with the
/// number of runs, not of pixels. A byte-by-byte scan was a fifth of the
/// detector's time, and eight bytes at a time still a sixth on cluttered
/// images (the 3-pixel window's mask is speckled).
#[inline]
fn row_runs(row: &[u8], mut emit: impl FnMut(usize, usize)) {
    let w = row.len();
    let mut open: Option<usize> = None;
    let mut base = 0;
    while base < w {
        let n = (w - base).min(64);
        let block = &row[base..base + n];
        let mut bits = 0u64;
        let mut k = 0;
        while k + 8 <= n {
            let v = u64::from_le_bytes(block[k..k + 8].try_into().expect("eight bytes"));
            bits |= pack8(v) << k;
            k += 8;
        }
        while k < n {
            bits |= ((block[k] != 0) as u64) << k;
            k += 1;
        }
        // Bits at and above `n` (past the row's end) stay 0 in `bits` and
        // are masked out of its complement, so no run crosses the row's end.
        let valid = if n == 64 { u64::MAX } else { (1u64 << n) - 1 };
        let mut from = 0u32;
        while from < n as u32 {
            let above = valid & (u64::MAX << from);
            match open {
                Some(s) => {
                    let zeros = !bits & above;
                    if zeros == 0 {
                        break;
                    }
                    let e = zeros.trailing_zeros();
                    emit(s, base + e as usize - 1);
                    open = None;
                    from = e;
                }
                None => {
                    let ones = bits & above;
                    if ones == 0 {
                        break;
                    }
                    let s = ones.trailing_zeros();
                    open = Some(base + s as usize);
                    from = s;
                }
            }
        }
        base += 64;
    }
    if let Some(s) = open {
        emit(s, w - 1);
    }
}

/// The low bit of each of the eight bytes of `v` (each byte 0 or 1, little
/// endian) as bits 0 to 7: byte i times the constant's byte 7 − i, 2^i,
/// lands on bit 56 + i, and no two products share a bit, so nothing carries.
#[inline]
fn pack8(v: u64) -> u64 {
    v.wrapping_mul(0x0102_0408_1020_4080) >> 56
}

/// Moore-neighbour tracing of a component's outer border, clockwise, from
/// its top-left-most pixel (whose west neighbour is background).
fn trace(labels: &[u32], w: usize, h: usize, label: u32, start: (usize, usize)) -> Vec<Point<i32>> {
    const D: [(i32, i32); 8] = [
        (1, 0),
        (1, 1),
        (0, 1),
        (-1, 1),
        (-1, 0),
        (-1, -1),
        (0, -1),
        (1, -1),
    ];
    let inside = |x: i32, y: i32| {
        x >= 0
            && y >= 0
            && (x as usize) < w
            && (y as usize) < h
            && labels[y as usize * w + x as usize] == label
    };
    let s = (start.0 as i32, start.1 as i32);
    let mut pts = vec![Point::new(s.0, s.1)];
    let (mut c, mut back) = (s, 4usize); // came from the west
    let max_steps = 4 * (w + h) + 16;
    let mut first: Option<usize> = None;
    for _ in 0..max_steps {
        let mut moved = None;
        for k in 1..=8 {
            let d = (back + k) % 8;
            if inside(c.0 + D[d].0, c.1 + D[d].1) {
                moved = Some(d);
                break;
            }
        }
        let Some(d) = moved else { break }; // a single pixel
                                            // Jacob's stopping rule: back at the start, leaving the way we first left.
        if c == s {
            match first {
                None => first = Some(d),
                Some(f) if f == d => break,
                _ => {}
            }
        }
        c = (c.0 + D[d].0, c.1 + D[d].1);
        // The last background neighbour examined, seen from the new pixel
        // (for even d one step earlier, itself background: no harm).
        back = (d + 5) % 8;
        if c != s {
            pts.push(Point::new(c.0, c.1));
        }
    }
    pts
}

/// Removes the vertex nearest to the chord of its neighbours while that is
/// closer than `eps`; a quadrilateral if four vertices remain.
fn drop_collinear(mut v: Vec<[f64; 2]>, eps: f64) -> Option<Quad> {
    while v.len() > 4 {
        let n = v.len();
        let (k, d) = (0..n)
            .map(|k| {
                let (a, p, b) = (v[(k + n - 1) % n], v[k], v[(k + 1) % n]);
                let len = dist(&a, &b).max(1e-9);
                (k, cross(&a, &b, &p).abs() / len)
            })
            .fold((0, f64::MAX), |acc, x| if x.1 < acc.1 { x } else { acc });
        if d > eps {
            return None;
        }
        v.remove(k);
    }
    (v.len() == 4).then(|| [v[0], v[1], v[2], v[3]])
}

fn dist(a: &[f64; 2], b: &[f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

fn cross(o: &[f64; 2], a: &[f64; 2], b: &[f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

fn convex(q: &Quad) -> bool {
    let s: Vec<f64> = (0..4)
        .map(|k| cross(&q[k], &q[(k + 1) % 4], &q[(k + 2) % 4]))
        .collect();
    s.iter().all(|&v| v > 0.0) || s.iter().all(|&v| v < 0.0)
}

/// Two quadrilaterals with every corner of one near some corner of the other.
fn same_quad(a: &Quad, b: &Quad) -> bool {
    let side = (0..4).map(|k| dist(&a[k], &a[(k + 1) % 4])).sum::<f64>() / 4.0;
    let tol = (0.15 * side).max(2.0);
    a.iter().all(|p| b.iter().any(|q| dist(p, q) < tol))
}

/// Homography mapping the unit-cell square [0, n]² (x right, y down) onto the quad.
fn square_to_quad(q: &Quad, n: f64) -> Option<Matrix3<f64>> {
    let src = [[0.0, 0.0], [n, 0.0], [n, n], [0.0, n]];
    homography(&src, q)
}

/// DLT homography mapping the 4 points `src` onto `dst` (h33 = 1).
pub fn homography(src: &[[f64; 2]; 4], dst: &[[f64; 2]; 4]) -> Option<Matrix3<f64>> {
    let mut a = SMatrix::<f64, 8, 8>::zeros();
    let mut b = SVector::<f64, 8>::zeros();
    for k in 0..4 {
        let ([x, y], [u, v]) = (src[k], dst[k]);
        a.set_row(
            2 * k,
            &nalgebra::RowSVector::<f64, 8>::from_row_slice(&[
                x,
                y,
                1.0,
                0.0,
                0.0,
                0.0,
                -u * x,
                -u * y,
            ]),
        );
        a.set_row(
            2 * k + 1,
            &nalgebra::RowSVector::<f64, 8>::from_row_slice(&[
                0.0,
                0.0,
                0.0,
                x,
                y,
                1.0,
                -v * x,
                -v * y,
            ]),
        );
        b[2 * k] = u;
        b[2 * k + 1] = v;
    }
    let h = a.lu().solve(&b)?;
    Some(Matrix3::new(
        h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0,
    ))
}

/// Applies a homography to the point (x, y).
#[inline]
pub fn apply_homography(hm: &Matrix3<f64>, x: f64, y: f64) -> [f64; 2] {
    let w = hm[(2, 0)] * x + hm[(2, 1)] * y + hm[(2, 2)];
    [
        (hm[(0, 0)] * x + hm[(0, 1)] * y + hm[(0, 2)]) / w,
        (hm[(1, 0)] * x + hm[(1, 1)] * y + hm[(1, 2)]) / w,
    ]
}

/// Bilinear sample, pixel centres at integer coordinates, clamped at the border.
#[inline]
fn sample(img: &GrayImage, x: f64, y: f64) -> f64 {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let (x, y) = (x.clamp(0.0, (w - 1) as f64), y.clamp(0.0, (h - 1) as f64));
    // Clamped to ≥ 0, so truncation is floor (and avoids a libm call).
    let (x0, y0) = (x as i64, y as i64);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let raw = img.as_raw();
    let p = |xx: i64, yy: i64| raw[(yy * w + xx) as usize] as f64;
    (p(x0, y0) * (1.0 - fx) + p(x1, y0) * fx) * (1.0 - fy)
        + (p(x0, y1) * (1.0 - fx) + p(x1, y1) * fx) * fy
}

/// What the bit grid inside a quadrilateral reads as.
enum Reading {
    /// A marker: id, rotation of the corners, corrected bits.
    Marker(usize, usize, u32),
    /// Not a marker; the fraction of border cells that read white.
    Border(f64),
    /// Not a marker (no contrast, or too far from every code).
    Nothing,
}

/// Reads the bit grid inside the quad and matches it against the dictionary.
fn decode(
    img: &GrayImage,
    q: &Quad,
    dict: &Dictionary,
    cfg: &DetectorConfig,
    max_err: u32,
) -> Reading {
    let n = dict.bits;
    let cells = n + 2;
    let Some(hm) = square_to_quad(q, cells as f64) else {
        return Reading::Nothing;
    };
    // Mean of a 3×3 pattern in the middle 50 % of each cell.
    let mut val = vec![0.0f64; cells * cells];
    for r in 0..cells {
        for c in 0..cells {
            let mut s = 0.0;
            for dy in [-0.25, 0.0, 0.25] {
                for dx in [-0.25, 0.0, 0.25] {
                    let p = apply_homography(&hm, c as f64 + 0.5 + dx, r as f64 + 0.5 + dy);
                    s += sample(img, p[0], p[1]);
                }
            }
            val[r * cells + c] = s / 9.0;
        }
    }
    let Some(thr) = otsu(&val) else {
        return Reading::Nothing;
    };
    let (lo, hi) = val
        .iter()
        .fold((f64::MAX, f64::MIN), |a, &v| (a.0.min(v), a.1.max(v)));
    if hi - lo < cfg.min_contrast {
        return Reading::Nothing;
    }
    let mut border_white = 0usize;
    let mut border_total = 0usize;
    let mut code = 0u64;
    for r in 0..cells {
        for c in 0..cells {
            let white = val[r * cells + c] > thr;
            if r == 0 || c == 0 || r == cells - 1 || c == cells - 1 {
                border_total += 1;
                border_white += white as usize;
            } else if white {
                code |= 1 << ((r - 1) * n + (c - 1));
            }
        }
    }
    let frac = border_white as f64 / border_total as f64;
    if frac > cfg.max_border_error_rate {
        return Reading::Border(frac);
    }
    // The observed grid turned k quarter turns clockwise; the dictionary stores rotation 0.
    let mut best: Option<(usize, usize, u32)> = None;
    let mut obs = code;
    for k in 0..4 {
        for (id, &cand) in dict.codes.iter().enumerate() {
            let d = (obs ^ cand).count_ones();
            if best.is_none_or(|b| d < b.2) {
                best = Some((id, k, d));
            }
        }
        obs = rotate_code(obs, n);
    }
    let Some((id, k, d)) = best else {
        return Reading::Nothing;
    };
    if d > max_err {
        return Reading::Nothing;
    }
    // Turning the observed grid k times clockwise makes it upright, so the
    // printed top-left corner sits k corners further along the quad.
    Reading::Marker(id, (4 - k) % 4, d)
}

/// Otsu's threshold of a small set of values.
fn otsu(v: &[f64]) -> Option<f64> {
    let mut s: Vec<f64> = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n < 2 {
        return None;
    }
    let total: f64 = s.iter().sum();
    let mut best = (f64::MIN, 0.0);
    let mut left = 0.0;
    for k in 1..n {
        left += s[k - 1];
        let (w0, w1) = (k as f64, (n - k) as f64);
        let (m0, m1) = (left / w0, (total - left) / w1);
        let between = w0 * w1 * (m0 - m1).powi(2);
        if between > best.0 {
            best = (between, (s[k - 1] + s[k]) / 2.0);
        }
    }
    Some(best.1)
}

/// Refines each side as a straight line through the gradient maxima across
/// it, and the corners as the lines' intersections (≈0.05 px on clean edges,
/// unlike a corner detector whose window sees the neighbouring bits).
/// Also returns the support of the weakest side in the last pass: the
/// fraction of its samples that found an edge within 0.75 px of its line.
fn refine_corners(img: &GrayImage, q: &Quad, cells: usize) -> (Quad, f64) {
    let mut q = *q;
    let mut support = 0.0f64;
    for pass in 0..2 {
        support = 1.0;
        let mut lines: Vec<Option<([f64; 2], [f64; 2])>> = Vec::with_capacity(4);
        for k in 0..4 {
            let (a, b) = (q[k], q[(k + 1) % 4]);
            let len = dist(&a, &b);
            let dir = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
            // Outward normal for a clockwise quad (y down).
            let nrm = [dir[1], -dir[0]];
            // The first pass searches wide (a contour's corner can be cut by
            // several pixels): up to a cell outwards, into the white quiet
            // zone, and most of the black border cell inwards; past that lie
            // the bits. Later passes stay close to the fitted line.
            let cell = len / cells as f64;
            let (reach_in, reach_out) = if pass == 0 {
                ((0.8 * cell).clamp(1.5, 6.0), cell.clamp(1.5, 8.0))
            } else {
                ((0.4 * cell).clamp(1.5, 3.0), (0.4 * cell).clamp(1.5, 3.0))
            };
            let samples = (len as usize / 2).clamp(6, 16);
            let mut pts: Vec<[f64; 2]> = Vec::new();
            for s in 0..samples {
                let t = 0.12 + 0.76 * (s as f64 + 0.5) / samples as f64;
                let base = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
                // Central-difference gradient along the normal (outside is white).
                let step = 0.5;
                let (m_in, m_out) = ((reach_in / step) as i32, (reach_out / step) as i32);
                let prof: Vec<f64> = (-m_in - 1..=m_out + 1)
                    .map(|i| {
                        sample(
                            img,
                            base[0] + nrm[0] * i as f64 * step,
                            base[1] + nrm[1] * i as f64 * step,
                        )
                    })
                    .collect();
                let grad: Vec<f64> = (1..prof.len() - 1)
                    .map(|i| prof[i + 1] - prof[i - 1])
                    .collect();
                let gmax = grad.iter().cloned().fold(f64::MIN, f64::max);
                if gmax <= 4.0 {
                    continue;
                }
                // The strong rise (dark border → light quiet zone) nearest to
                // the current line, not simply the strongest: past a thin quiet
                // zone a brighter background can give a larger step, and deep
                // inside a black→white bit edge rises too.
                let Some(im) = (1..grad.len() - 1)
                    .filter(|&i| {
                        grad[i] >= 0.5 * gmax && grad[i] >= grad[i - 1] && grad[i] >= grad[i + 1]
                    })
                    .min_by_key(|&i| (i as i32 - m_in).abs())
                else {
                    continue;
                };
                let (g0, g1, g2) = (grad[im - 1], grad[im], grad[im + 1]);
                let den = g0 - 2.0 * g1 + g2;
                let off = if den.abs() > 1e-9 {
                    0.5 * (g0 - g2) / den
                } else {
                    0.0
                };
                let s_edge = ((im as f64 + off) - m_in as f64) * step;
                pts.push([base[0] + nrm[0] * s_edge, base[1] + nrm[1] * s_edge]);
            }
            let line = fit_line(&pts);
            let on_line = line.map_or(0, |(c, d)| {
                pts.iter()
                    .filter(|p| ((p[0] - c[0]) * d[1] - (p[1] - c[1]) * d[0]).abs() <= 0.75)
                    .count()
            });
            support = support.min(on_line as f64 / samples as f64);
            lines.push(line);
        }
        let side_len = (0..4).map(|k| dist(&q[k], &q[(k + 1) % 4])).sum::<f64>() / 4.0;
        let mut next = q;
        for k in 0..4 {
            // Corner k is where side k-1 (into it) meets side k (out of it).
            if let (Some(l0), Some(l1)) = (lines[(k + 3) % 4], lines[k]) {
                if let Some(p) = intersect(l0, l1) {
                    // A blurred contour can cut a corner by several pixels;
                    // beyond a fifth of the side the lines are not to be trusted.
                    if dist(&p, &q[k]) < (0.2 * side_len).max(2.0) {
                        next[k] = p;
                    }
                }
            }
        }
        q = next;
    }
    (q, support)
}

/// Total-least-squares line (point, unit direction) with one trimming round.
fn fit_line(pts: &[[f64; 2]]) -> Option<([f64; 2], [f64; 2])> {
    let fit = |p: &[[f64; 2]]| -> Option<([f64; 2], [f64; 2])> {
        if p.len() < 3 {
            return None;
        }
        let n = p.len() as f64;
        let (mx, my) = (
            p.iter().map(|v| v[0]).sum::<f64>() / n,
            p.iter().map(|v| v[1]).sum::<f64>() / n,
        );
        let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
        for v in p {
            let (dx, dy) = (v[0] - mx, v[1] - my);
            sxx += dx * dx;
            sxy += dx * dy;
            syy += dy * dy;
        }
        let ang = 0.5 * (2.0 * sxy).atan2(sxx - syy);
        Some(([mx, my], [ang.cos(), ang.sin()]))
    };
    let (c, d) = fit(pts)?;
    let res: Vec<f64> = pts
        .iter()
        .map(|p| ((p[0] - c[0]) * d[1] - (p[1] - c[1]) * d[0]).abs())
        .collect();
    let mut sorted = res.clone();
    sorted.sort_by(f64::total_cmp);
    let keep = (3.0 * sorted[sorted.len() / 2]).max(0.3);
    let inl: Vec<[f64; 2]> = pts
        .iter()
        .zip(&res)
        .filter(|(_, r)| **r <= keep)
        .map(|(p, _)| *p)
        .collect();
    fit(&inl).or(Some((c, d)))
}

fn intersect(l0: ([f64; 2], [f64; 2]), l1: ([f64; 2], [f64; 2])) -> Option<[f64; 2]> {
    let ((p, d), (q, e)) = (l0, l1);
    let den = d[0] * e[1] - d[1] * e[0];
    if den.abs() < 1e-9 {
        return None;
    }
    let t = ((q[0] - p[0]) * e[1] - (q[1] - p[1]) * e[0]) / den;
    Some([p[0] + t * d[0], p[1] + t * d[1]])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs of a row, one byte at a time.
    fn naive_runs(row: &[u8]) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        let mut x = 0;
        while x < row.len() {
            if row[x] == 0 {
                x += 1;
                continue;
            }
            let s = x;
            while x < row.len() && row[x] != 0 {
                x += 1;
            }
            out.push((s, x - 1));
        }
        out
    }

    #[test]
    fn packed_run_scan_finds_the_runs_a_byte_scan_finds() {
        // Rows of every length around the 8- and 64-byte steps, at densities
        // from speckle to solid, and the all-0 / all-1 rows.
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for len in (0..200).chain([639, 640, 1279, 1280]) {
            for density in [0u64, 1, 8, 32, 56, 63, 64] {
                for _ in 0..4 {
                    let row: Vec<u8> = (0..len).map(|_| (next() % 64 < density) as u8).collect();
                    let mut got = Vec::new();
                    row_runs(&row, |s, e| got.push((s, e)));
                    assert_eq!(got, naive_runs(&row), "len {len}, density {density}/64");
                }
            }
        }
    }

    #[test]
    fn a_repeated_quad_is_kept_once_in_first_order() {
        let a = [[1.0, 2.0], [3.0, 2.0], [3.0, 4.0], [1.0, 4.0]];
        let mut b = a;
        b[2][0] = 3.5;
        // -0.0 and 0.0 differ in bits: kept apart, as a reading could be.
        let c = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let mut d = c;
        d[0][0] = -0.0;
        let got = without_repeats(vec![b, a, c, a, b, d, a]);
        assert_eq!(got, vec![b, a, c, d]);
    }

    #[test]
    fn the_table_summed_in_bands_is_the_table_summed_at_once() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .expect("pool");
        for (w, h) in [(8, 8), (37, 130), (64, 191), (1280, 720)] {
            let img =
                GrayImage::from_fn(w, h, |x, y| image::Luma([((x * 7 + y * 13) % 256) as u8]));
            // A stale buffer of the right size (not filled again) and one of
            // the wrong size (made anew).
            let stale = vec![u32::MAX; (w as usize + 1) * (h as usize + 1)];
            let one = Integral::new(&img, stale, false).sum;
            let bands = pool.install(|| Integral::new(&img, vec![7; 3], true).sum);
            assert_eq!(one, bands, "{w}x{h}");
            // Against the definition, at a few entries.
            for (x, y) in [(0, 0), (w, h), (w / 2, h - 1), (1, h / 3 + 1)] {
                let direct: u32 = (0..y)
                    .flat_map(|yy| (0..x).map(move |xx| (xx, yy)))
                    .map(|(xx, yy)| img.get_pixel(xx, yy)[0] as u32)
                    .sum();
                assert_eq!(
                    one[(y * (w + 1) + x) as usize],
                    direct,
                    "{w}x{h} at {x},{y}"
                );
            }
        }
    }

    #[test]
    fn otsu_splits_two_groups() {
        let v = [10.0, 12.0, 11.0, 200.0, 210.0, 205.0];
        let t = otsu(&v).unwrap();
        assert!(t > 12.0 && t < 200.0);
    }

    #[test]
    fn homography_maps_corners() {
        let q = [[10.0, 20.0], [110.0, 25.0], [105.0, 130.0], [5.0, 120.0]];
        let h = square_to_quad(&q, 6.0).unwrap();
        for (k, s) in [[0.0, 0.0], [6.0, 0.0], [6.0, 6.0], [0.0, 6.0]]
            .iter()
            .enumerate()
        {
            let p = apply_homography(&h, s[0], s[1]);
            assert!(dist(&p, &q[k]) < 1e-9);
        }
    }
}
