//! The site layout's formulas, written once for the simulator that builds
//! the warehouse, the mission that finds its way in it and the CLI: where a
//! shelf location is along its rack, and where a trolley slot is on the
//! trolley top. Frames as in the scenario and site files: a rack's or the
//! trolley's origin on the floor at the middle of its front, x to the right
//! seen from the front, y into it.

/// Lateral position (rack-frame x) of the centre of shelf location
/// `column` (1-based from the left) on a rack of `columns` locations of
/// `location_width` metres each, metres.
pub fn location_x(columns: usize, location_width: f64, column: usize) -> f64 {
    let inner = columns as f64 * location_width;
    -inner / 2.0 + (column as f64 - 0.5) * location_width
}

/// Centre (trolley-frame x, y) of slot (`row`, `column`), both 1-based (row 1
/// at the front), of a `rows` × `columns` grid at `pitch` (across, along)
/// metres, centred on a top `depth` metres deep.
pub fn slot_xy(
    rows: usize,
    columns: usize,
    pitch: [f64; 2],
    depth: f64,
    row: usize,
    column: usize,
) -> [f64; 2] {
    [
        (column as f64 - (columns as f64 + 1.0) / 2.0) * pitch[0],
        depth / 2.0 + (row as f64 - (rows as f64 + 1.0) / 2.0) * pitch[1],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locations_and_slots_are_centred() {
        // Three 0.36 m locations: the middle one on the rack's centre line.
        assert!(location_x(3, 0.36, 2).abs() < 1e-12);
        assert!((location_x(3, 0.36, 1) + 0.36).abs() < 1e-12);
        // 2 × 3 slots at 0.28 × 0.30 m on a 0.6 m deep top.
        let [x, y] = slot_xy(2, 3, [0.28, 0.30], 0.6, 1, 3);
        assert!((x - 0.28).abs() < 1e-12 && (y - 0.15).abs() < 1e-12);
        let [x, y] = slot_xy(2, 3, [0.28, 0.30], 0.6, 2, 2);
        assert!(x.abs() < 1e-12 && (y - 0.45).abs() < 1e-12);
    }
}
