//! A person detector for YOLO-family ONNX models (YOLOv5/v8 exports with
//! output rows `cx, cy, w, h, objectness, class scores…` in input pixels),
//! run in pure Rust by tract. The user gives the model file; nothing is
//! downloaded. Enabled by the `onnx` feature.

use crate::{grey_box_to_depth, Detection, PersonDetector, SceneContext};
use kitpick_robot::{DepthFrame, GreyFrame};
use tract_onnx::prelude::*;

type Plan = SimplePlan<TypedFact, Box<dyn TypedOp>, Graph<TypedFact, Box<dyn TypedOp>>>;

/// YOLO detector settings.
#[derive(Debug, Clone)]
pub struct OnnxConfig {
    /// Model input width and height, pixels.
    pub input: (usize, usize),
    /// Class index of "person" (0 in COCO-trained YOLO models).
    pub person_class: usize,
    /// Lowest objectness × class score kept.
    pub score_threshold: f32,
    /// Boxes overlapping more than this (IoU) are merged by non-maximum suppression.
    pub nms_iou: f32,
}

impl Default for OnnxConfig {
    fn default() -> Self {
        Self {
            input: (640, 640),
            person_class: 0,
            score_threshold: 0.4,
            nms_iou: 0.45,
        }
    }
}

/// A YOLO person detector on the greyscale images.
pub struct OnnxPersonDetector {
    plan: Plan,
    cfg: OnnxConfig,
}

impl OnnxPersonDetector {
    /// Loads and optimises the model; errors name the file.
    pub fn load(path: &std::path::Path, cfg: OnnxConfig) -> Result<Self, String> {
        let (w, h) = cfg.input;
        let plan = tract_onnx::onnx()
            .model_for_path(path)
            .and_then(|m| m.with_input_fact(0, f32::fact([1, 3, h, w]).into()))
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable())
            .map_err(|e| format!("{}: cannot load ONNX model: {e}", path.display()))?;
        Ok(Self { plan, cfg })
    }

    /// Raw detections in the greyscale image (pixels), after NMS.
    pub fn detect_grey(&self, grey: &GreyFrame) -> Result<Vec<Detection>, String> {
        let (w, h) = self.cfg.input;
        let img = &grey.image;
        // Plain resize to the model input (no letterbox: boxes scale back per axis).
        let small = image::imageops::resize(
            img,
            w as u32,
            h as u32,
            image::imageops::FilterType::Triangle,
        );
        let input: Tensor = tract_ndarray::Array4::from_shape_fn((1, 3, h, w), |(_, _, y, x)| {
            small.get_pixel(x as u32, y as u32).0[0] as f32 / 255.0
        })
        .into();
        let out = self
            .plan
            .run(tvec!(input.into()))
            .map_err(|e| format!("ONNX inference failed: {e}"))?;
        let t = out[0]
            .to_array_view::<f32>()
            .map_err(|e| format!("ONNX output: {e}"))?;
        let shape = t.shape().to_vec();
        if shape.len() != 3 || shape[2] < 6 {
            return Err(format!(
                "ONNX output of shape {shape:?} is not YOLO's [1, N, 5 + classes]"
            ));
        }
        let (sx, sy) = (
            img.width() as f32 / w as f32,
            img.height() as f32 / h as f32,
        );
        let mut boxes: Vec<([f32; 4], f32)> = Vec::new();
        for r in 0..shape[1] {
            let row = |k: usize| t[[0, r, k]];
            let score = row(4) * row(5 + self.cfg.person_class.min(shape[2] - 6));
            if score < self.cfg.score_threshold {
                continue;
            }
            let (cx, cy, bw, bh) = (row(0) * sx, row(1) * sy, row(2) * sx, row(3) * sy);
            boxes.push((
                [cx - bw / 2.0, cy - bh / 2.0, cx + bw / 2.0, cy + bh / 2.0],
                score,
            ));
        }
        boxes.sort_by(|a, b| b.1.total_cmp(&a.1));
        let iou = |a: &[f32; 4], b: &[f32; 4]| {
            let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
            let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
            let inter = iw * ih;
            inter
                / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter).max(1e-6)
        };
        let mut kept: Vec<([f32; 4], f32)> = Vec::new();
        for b in boxes {
            if kept.iter().all(|k| iou(&k.0, &b.0) <= self.cfg.nms_iou) {
                kept.push(b);
            }
        }
        Ok(kept
            .into_iter()
            .map(|(b, s)| Detection {
                bbox: b.map(|v| v as f64),
                score: s as f64,
                distance: None,
            })
            .collect())
    }
}

impl PersonDetector for OnnxPersonDetector {
    fn name(&self) -> &str {
        "onnx-yolo"
    }

    fn needs_grey(&self) -> bool {
        true
    }

    fn detect(
        &mut self,
        grey: Option<&GreyFrame>,
        depth: &DepthFrame,
        _ctx: &SceneContext,
    ) -> Vec<Detection> {
        let Some(g) = grey else { return vec![] };
        match self.detect_grey(g) {
            // Boxes move from the greyscale image to the depth image of the same camera.
            Ok(dets) => dets
                .into_iter()
                .filter_map(|d| {
                    grey_box_to_depth(
                        &d.bbox,
                        &g.intrinsics,
                        &g.t_base_camera,
                        &depth.intrinsics,
                        &depth.t_base_camera,
                    )
                    .map(|bbox| Detection {
                        bbox,
                        score: d.score,
                        distance: None,
                    })
                })
                .collect(),
            // An inference failure must not read as "nobody there".
            Err(_) => vec![Detection {
                bbox: [
                    0.0,
                    0.0,
                    depth.intrinsics.width as f64 - 1.0,
                    depth.intrinsics.height as f64 - 1.0,
                ],
                score: 0.0,
                distance: None,
            }],
        }
    }
}
