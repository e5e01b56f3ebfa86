//! Markers drawn by OpenCV (`tools/gen_dictionaries.py`) decode to the same IDs.

use kitpick_markers::{detect_markers, DetectorConfig, Dictionary};

#[test]
fn opencv_drawn_markers_decode_to_their_ids() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let stem = path.file_stem().unwrap().to_string_lossy().to_string();
        let (name, id) = stem.rsplit_once('_').unwrap();
        let id: u32 = id.parse().unwrap();
        let dict = Dictionary::by_name(name).unwrap();
        let img = image::open(&path).unwrap().to_luma8();
        let found = detect_markers(&img, &dict, &DetectorConfig::default());
        assert_eq!(found.len(), 1, "{stem}: {found:?}");
        assert_eq!(found[0].id, id, "{stem}");
        // Drawn 30 px from the image edge, (bits + 2) × 12 px wide: the black
        // square's outer edge lies at 29.5 and 29.5 + side.
        let side = ((dict.bits + 2) * 12) as f64;
        let expect = [
            [29.5, 29.5],
            [29.5 + side, 29.5],
            [29.5 + side, 29.5 + side],
            [29.5, 29.5 + side],
        ];
        for (c, e) in found[0].corners.iter().zip(&expect) {
            assert!(
                (c[0] - e[0]).abs() < 0.3 && (c[1] - e[1]).abs() < 0.3,
                "{stem}: corner {c:?} vs {e:?}"
            );
        }
        n += 1;
    }
    assert!(n >= 9);
}
