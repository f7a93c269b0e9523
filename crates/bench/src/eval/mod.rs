//! Evaluation as the field reports it: LERF-OVS 3D object selection (render the selection at
//! evaluation frames, alpha > 0.7, IoU with the GT mask), 3D IoU over Gaussians, ScanNet-style
//! semantic segmentation, and query latency.

pub mod labelme;
pub mod metrics;

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use lightsplat_core::field::Field;
use lightsplat_core::query::{self, SelectMode};
use lightsplat_core::render::{Backend, CpuBackend};
use lightsplat_core::scene::{cameras, Camera, Gaussians, SceneSource};
use metrics::{Coverage, SelectionSummary, SemsegSummary};

/// The LERF-OVS binarisation threshold (OpenGaussian's evaluation).
pub const ALPHA_THRESHOLD: f32 = 0.7;

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("{path}: {message}")]
    Input { path: PathBuf, message: String },
    #[error(transparent)]
    Scene(#[from] lightsplat_core::scene::SceneError),
    #[error(transparent)]
    Query(#[from] lightsplat_core::query::QueryError),
    #[error(transparent)]
    Render(#[from] lightsplat_core::render::RenderError),
    #[error(transparent)]
    Metric(#[from] metrics::MetricError),
    #[error(transparent)]
    Label(#[from] labelme::LabelError),
}

fn input(path: &Path, message: impl Into<String>) -> EvalError {
    EvalError::Input {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// A query with its embedding and (for synthetic scenes) its GT objects.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvalQuery {
    pub text: String,
    pub embedding: Vec<f32>,
    #[serde(default)]
    pub gt_objects: Vec<u32>,
}

pub fn read_queries(path: &Path) -> Result<Vec<EvalQuery>, EvalError> {
    let bytes = std::fs::read(path).map_err(|e| input(path, e.to_string()))?;
    let q: Vec<EvalQuery> = serde_json::from_slice(&bytes)
        .map_err(|e| input(path, format!("expected a list of {{text, embedding}}: {e}")))?;
    if q.is_empty() {
        return Err(input(path, "no queries"));
    }
    Ok(q)
}

/// Ground truth a synthetic (or scene_tiny-style) scene carries in `gt/`.
pub struct SceneTruth {
    /// Object per Gaussian, −1 for none.
    pub gaussian_object: Vec<i32>,
    /// Class of each object id.
    pub object_class: Vec<String>,
    pub classes: Vec<String>,
}

pub fn read_truth(scene: &Path) -> Result<Option<SceneTruth>, EvalError> {
    let obj_path = scene.join("gt/gaussian_object.npy");
    let objects_json = scene.join("gt/objects.json");
    if !obj_path.is_file() || !objects_json.is_file() {
        return Ok(None);
    }
    let (shape, gaussian_object) = lightsplat_core::npy::read_i32(&obj_path)?;
    if shape.len() != 1 {
        return Err(input(
            &obj_path,
            format!("shape {shape:?}, expected (N,): one object per Gaussian"),
        ));
    }
    let v: serde_json::Value = serde_json::from_slice(
        &std::fs::read(&objects_json).map_err(|e| input(&objects_json, e.to_string()))?,
    )
    .map_err(|e| input(&objects_json, e.to_string()))?;
    let objs = v["objects"]
        .as_array()
        .ok_or_else(|| input(&objects_json, "no objects list"))?;
    let mut object_class = vec![String::new(); objs.len()];
    for o in objs {
        let id = o["id"]
            .as_u64()
            .ok_or_else(|| input(&objects_json, "object without id"))? as usize;
        let class = o["class"]
            .as_str()
            .ok_or_else(|| input(&objects_json, "object without class"))?;
        if id >= object_class.len() {
            return Err(input(&objects_json, format!("object id {id} out of range")));
        }
        object_class[id] = class.to_string();
    }
    let classes = v["classes"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|c| c.as_str().map(String::from))
                .collect()
        })
        .unwrap_or_default();
    if let Some(bad) = gaussian_object
        .iter()
        .find(|&&o| o >= object_class.len() as i32)
    {
        return Err(input(
            &obj_path,
            format!("object {bad} is not in objects.json"),
        ));
    }
    Ok(Some(SceneTruth {
        gaussian_object,
        object_class,
        classes,
    }))
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct QueryResult {
    pub text: String,
    pub clusters: usize,
    pub selected: usize,
    /// Mean 2D IoU over the frames where this query has GT (×100), if any.
    pub iou_2d: Option<f64>,
    /// IoU over Gaussians with the query's GT objects (×100), if per-Gaussian GT exists.
    pub iou_3d: Option<f64>,
    /// Share of the GT objects' Gaussians selected (×100), if per-Gaussian GT exists.
    #[serde(default)]
    pub recall_3d: Option<f64>,
    /// Share of the selected Gaussians that are the GT objects' (×100; 0 when nothing is
    /// selected), if per-Gaussian GT exists.
    #[serde(default)]
    pub precision_3d: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub mode: SelectMode,
    /// The negatives clusters were ranked against by relevancy (LERF's score); empty: by
    /// cosine.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub negatives: Vec<String>,
    /// LERF-OVS 2D protocol over (frame, query) pairs.
    pub selection_2d: SelectionSummary,
    /// Mean 3D IoU over queries (×100), when per-Gaussian GT exists.
    pub miou_3d: Option<f64>,
    /// Means over queries of [`QueryResult::recall_3d`] and [`QueryResult::precision_3d`].
    pub recall_3d: Option<f64>,
    pub precision_3d: Option<f64>,
    /// How much of the GT objects the field's clusters hold, when per-Gaussian GT exists.
    pub coverage: Option<Coverage>,
    pub queries: Vec<QueryResult>,
    pub semseg: Option<SemsegSummary>,
    pub select_median_ms: f64,
    pub select_p99_ms: f64,
}

/// Where 2D ground truth comes from.
pub enum Frames {
    /// `gt/test_cameras.json` + `gt/test_masks/<camera>/<query index>.png` (synthetic scenes).
    SceneTest,
    /// LERF-OVS labelme files; cameras looked up by frame name in `cameras`.
    Labelme { dir: PathBuf, cameras: Vec<Camera> },
}

fn gt_mask_png(path: &Path, cam: &Camera) -> Result<Option<Vec<bool>>, EvalError> {
    if !path.is_file() {
        return Ok(None);
    }
    let (w, h, m) = lightsplat_core::image::read_binary_png(path).map_err(|e| input(path, e))?;
    if (w, h) != (cam.width, cam.height) {
        return Err(input(
            path,
            format!(
                "mask is {w}x{h}, camera {} is {}x{}",
                cam.name, cam.width, cam.height
            ),
        ));
    }
    Ok(Some(m))
}

/// How an evaluation selects: the rule, and the negatives clusters are ranked against by
/// relevancy ([`query::select_relevant`]; none: by cosine).
#[derive(Debug, Clone, Copy)]
pub struct Selector<'a> {
    pub mode: SelectMode,
    pub negatives: Option<&'a query::Negatives>,
}

impl From<SelectMode> for Selector<'_> {
    fn from(mode: SelectMode) -> Self {
        Selector {
            mode,
            negatives: None,
        }
    }
}

/// Evaluates a field against a scene's ground truth.
pub fn evaluate(
    scene: &Path,
    field: &Field,
    gaussians: &Gaussians,
    queries: &[EvalQuery],
    frames: &Frames,
    mode: SelectMode,
) -> Result<EvalReport, EvalError> {
    evaluate_with_progress(
        scene,
        field,
        gaussians,
        queries,
        frames,
        mode.into(),
        &|_, _| {},
    )
}

/// [`evaluate`] with any [`Selector`], telling `progress(frames done, frames in all)` after
/// each evaluation frame.
pub fn evaluate_with_progress(
    scene: &Path,
    field: &Field,
    gaussians: &Gaussians,
    queries: &[EvalQuery],
    frames: &Frames,
    selector: Selector,
    progress: &dyn Fn(usize, usize),
) -> Result<EvalReport, EvalError> {
    let Selector { mode, negatives } = selector;
    let select = |embedding: &[f32]| match negatives {
        Some(n) => query::select_relevant(field, None, embedding, mode, n),
        None => query::select(field, embedding, mode),
    };
    let truth = read_truth(scene)?;
    if let Some(t) = &truth {
        if t.gaussian_object.len() != gaussians.len() {
            return Err(input(
                &scene.join("gt/gaussian_object.npy"),
                format!(
                    "{} entries for {} Gaussians",
                    t.gaussian_object.len(),
                    gaussians.len()
                ),
            ));
        }
    }
    let selections: Vec<query::Selection> = queries
        .iter()
        .map(|q| select(&q.embedding))
        .collect::<Result<_, _>>()?;

    // Each query's Gaussian subset, built once and rendered at every frame.
    let subsets: Vec<Vec<bool>> = selections.iter().map(|s| s.mask(gaussians.len())).collect();
    // LERF-OVS: render the selection, binarise at alpha > 0.7, IoU with the GT mask.
    let score = |qi: usize, cam: &Camera, gt: &[bool]| -> Result<f64, EvalError> {
        let alpha = CpuBackend.alpha(gaussians, cam, Some(&subsets[qi]))?;
        Ok(metrics::mask_iou(
            &metrics::binarize(&alpha, ALPHA_THRESHOLD),
            gt,
        )?)
    };

    // 2D: (frame, query) pairs with a non-empty GT mask.
    let mut per_query_ious: Vec<Vec<f64>> = vec![Vec::new(); queries.len()];
    match frames {
        Frames::SceneTest => {
            let cams_path = scene.join("gt/test_cameras.json");
            if cams_path.is_file() {
                let cams = cameras::read_cameras_json(&cams_path)?;
                for (done, cam) in cams.iter().enumerate() {
                    progress(done, cams.len());
                    for (qi, ious) in per_query_ious.iter_mut().enumerate() {
                        let path = scene.join(format!("gt/test_masks/{}/{qi:03}.png", cam.name));
                        let Some(gt) = gt_mask_png(&path, cam)? else {
                            continue;
                        };
                        if !gt.iter().any(|&b| b) {
                            continue;
                        }
                        ious.push(score(qi, cam, &gt)?);
                    }
                }
                progress(cams.len(), cams.len());
            }
        }
        Frames::Labelme { dir, cameras } => {
            let label_frames = labelme::read_label_dir(dir)?;
            let total = label_frames.len();
            for (done, frame) in label_frames.into_iter().enumerate() {
                progress(done, total);
                let Some(cam) = cameras.iter().find(|c| c.name == frame.name) else {
                    return Err(input(
                        dir,
                        format!("label frame {} has no camera of that name", frame.name),
                    ));
                };
                let cam = if (cam.width, cam.height) != (frame.width, frame.height) {
                    cam.resized(frame.width, frame.height)
                } else {
                    cam.clone()
                };
                for (category, gt) in &frame.categories {
                    let Some(qi) = queries.iter().position(|q| &q.text == category) else {
                        continue;
                    };
                    per_query_ious[qi].push(score(qi, &cam, gt)?);
                }
            }
        }
    }
    let all: Vec<f64> = per_query_ious.iter().flatten().copied().collect();
    let selection_2d = metrics::summarize(&all);

    // 3D IoU over Gaussians.
    let mut results = Vec::new();
    let mut ious_3d = Vec::new();
    let (mut recalls, mut precisions) = (Vec::new(), Vec::new());
    for (((q, sel), subset), ious) in queries
        .iter()
        .zip(&selections)
        .zip(&subsets)
        .zip(&per_query_ious)
    {
        let (iou_3d, recall_3d, precision_3d) = match &truth {
            Some(t) if !q.gt_objects.is_empty() => {
                let gt: Vec<bool> = t
                    .gaussian_object
                    .iter()
                    .map(|&o| o >= 0 && q.gt_objects.contains(&(o as u32)))
                    .collect();
                let v = 100.0 * metrics::iou_3d(subset, &gt)?;
                let (r, p) = metrics::recall_precision(subset, &gt)?;
                ious_3d.push(v);
                recalls.push(100.0 * r);
                precisions.push(100.0 * p);
                (Some(v), Some(100.0 * r), Some(100.0 * p))
            }
            _ => (None, None, None),
        };
        results.push(QueryResult {
            text: q.text.clone(),
            clusters: sel.clusters.len(),
            selected: sel.indices.len(),
            iou_2d: (!ious.is_empty())
                .then(|| 100.0 * ious.iter().sum::<f64>() / ious.len() as f64),
            iou_3d,
            recall_3d,
            precision_3d,
        });
    }
    let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    let miou_3d = mean(&ious_3d);
    let coverage = match &truth {
        Some(t) => Some(metrics::coverage(
            &field.cluster_ids,
            lightsplat_core::field::NO_CLUSTER,
            &t.gaussian_object,
        )?),
        None => None,
    };

    // Semantic segmentation: one query per class, named as the class.
    let semseg = match &truth {
        Some(t) if !t.classes.is_empty() => {
            let mut emb = Vec::new();
            let mut names = Vec::new();
            for c in &t.classes {
                if let Some(q) = queries.iter().find(|q| &q.text == c) {
                    emb.extend_from_slice(&q.embedding);
                    names.push(c.clone());
                }
            }
            if names.is_empty() {
                None
            } else {
                let pred = query::segment(field, &emb, names.len())?;
                let gt: Vec<i32> = t
                    .gaussian_object
                    .iter()
                    .map(|&o| {
                        if o < 0 {
                            -1
                        } else {
                            names
                                .iter()
                                .position(|n| n == &t.object_class[o as usize])
                                .map_or(-1, |i| i as i32)
                        }
                    })
                    .collect();
                Some(metrics::semseg(&pred, &gt, &names)?)
            }
        }
        _ => None,
    };

    // Latency of select() alone (what a server does per query), over many repetitions.
    let mut times = Vec::new();
    let reps = (2000 / queries.len().max(1)).max(5);
    for _ in 0..reps {
        for q in queries {
            let t = Instant::now();
            let s = select(&q.embedding)?;
            times.push(t.elapsed().as_secs_f64() * 1e3);
            std::hint::black_box(s);
        }
    }
    Ok(EvalReport {
        mode,
        negatives: negatives.map(|n| n.names.clone()).unwrap_or_default(),
        selection_2d,
        miou_3d,
        recall_3d: mean(&recalls),
        precision_3d: mean(&precisions),
        coverage,
        queries: results,
        semseg,
        select_median_ms: metrics::median(&times).unwrap_or(0.0),
        select_p99_ms: metrics::percentile(&times, 99.0).unwrap_or(0.0),
    })
}

/// Loads what `evaluate` needs from a scene directory.
pub fn open_scene(scene: &Path) -> Result<(SceneSource, Gaussians), EvalError> {
    let source = SceneSource::open(scene)?;
    let g = source.load_gaussians(false)?;
    Ok((source, g))
}
