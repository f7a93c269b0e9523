//! The LightSplat distillation pipeline: fused render + injection per view, 3D-aware filtering,
//! single-step clustering, cluster features, and the u16 cluster-id field.

pub mod calibrate;
pub mod cluster;
pub mod diagnose;
mod error;
pub mod filter;
mod graph;
pub mod inject;
mod progress;
pub mod refine;
pub mod whole;

use std::time::Instant;

use rayon::prelude::*;

pub use crate::field::meta::{Counts, DistillReport, Timings};
pub use crate::params::{Ablation, DistillOverrides, DistillParams, Preset, Thresholds};
pub use error::DistillError;
pub use progress::{Progress, Silent, Stage};

use crate::field::{Field, MaskProvenance, NO_CLUSTER};
use crate::render::Backend;
use crate::scene::{Gaussians, LoadedView, SceneSource};
use inject::{Injection, UNASSIGNED};

/// The refined method's `composite`: clusters once, sets aside the kept masks
/// [`refine::composite_masks`] finds (their table entries become filtered out) and gives
/// every Gaussian its most influential remaining mask.
fn set_aside_composites(
    injection: &mut Injection,
    n_gaussians: usize,
    params: &DistillParams,
    counts: &mut Counts,
) {
    let first = cluster::cluster(&injection.kept, n_gaussians, params);
    let composite = refine::composite_masks(&injection.kept, &first, n_gaussians, params.feat);
    let n_composite = composite.iter().filter(|&&c| c).count();
    counts.masks_composite = Some(n_composite);
    if n_composite == 0 {
        return;
    }
    let mut new_index = vec![UNASSIGNED; injection.kept.len()];
    let old = std::mem::take(&mut injection.kept);
    for (k, m) in old.into_iter().enumerate() {
        if !composite[k] {
            new_index[k] = injection.kept.len() as u32;
            injection.kept.push(m);
        }
    }
    for slot in injection.masks.kept.iter_mut() {
        if let Some(&n) = new_index.get(*slot as usize) {
            *slot = n;
        }
    }
    let assignment = refine::most_influential(&injection.kept, n_gaussians);
    injection.assignment_mut().copy_from_slice(&assignment);
}

/// Distills `source` (whose Gaussians are `gaussians`) into a cluster-id field.
pub fn distill(
    source: &SceneSource,
    gaussians: &Gaussians,
    backend: &dyn Backend,
    params: &DistillParams,
    progress: &dyn Progress,
) -> Result<(Field, DistillReport), DistillError> {
    params.validate().map_err(DistillError::Params)?;
    if gaussians.len() > u32::MAX as usize {
        return Err(DistillError::TooManyGaussians(gaussians.len()));
    }
    let started = Instant::now();
    let (calibrated, calibration) = match params.thresholds {
        Thresholds::Preset => (*params, None),
        Thresholds::Auto => {
            progress.stage(Stage::Calibrate);
            let (p, c) = calibrate::calibrate(source, gaussians, params, progress)?;
            (p, Some(c))
        }
    };
    let params = &calibrated;
    let dim = source.feature_dim;
    let mut timings = Timings {
        calibrate: calibration.as_ref().map_or(0.0, |c| c.seconds),
        ..Default::default()
    };
    let mut counts = Counts {
        gaussians: gaussians.len(),
        views: source.views.len(),
        ..Default::default()
    };
    let refine = params.refine;
    let mut injection = Injection::new(gaussians.len());
    if refine.covis {
        injection = injection.with_visibility(source.views.len());
    }
    if refine.composite {
        injection = injection.keeping_influences();
    }
    progress.stage(Stage::Inject);
    // Loading the next view's npy files overlaps with rasterizing the current one, and the
    // first views' with binding the scene.
    let total_views = source.views.len();
    std::thread::scope(|scope| -> Result<(), DistillError> {
        // Views are rendered as many at a time as the bound scene asks for views of their
        // size, in parallel, and injected in order (the result does not depend on how many are
        // rendered together).
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        let level = params.level;
        let views = &source.views;
        scope.spawn(move || {
            for v in views {
                if tx.send(v.load(level)).is_err() {
                    break;
                }
            }
        });
        let bind_started = Instant::now();
        // On an error the receiver is dropped, which ends the loading thread.
        let bound = backend.bind(gaussians).map_err(DistillError::Bind)?;
        timings.render_inject += bind_started.elapsed().as_secs_f64();
        let mut done = 0;
        while done < total_views {
            if progress.canceled() {
                return Err(DistillError::Canceled);
            }
            let wait = Instant::now();
            let mut batch = Vec::with_capacity(2);
            while done + batch.len() < total_views
                && batch.first().is_none_or(|first: &LoadedView| {
                    batch.len() < bound.views_at_once(first.mask_ids.len())
                })
            {
                let loaded = match rx.recv() {
                    Ok(v) => v?,
                    Err(_) => return Err(DistillError::Canceled),
                };
                if loaded.dim != dim {
                    return Err(DistillError::FeatureDim {
                        view: loaded.name,
                        expected: dim,
                        found: loaded.dim,
                    });
                }
                batch.push(loaded);
            }
            timings.load_wait += wait.elapsed().as_secs_f64();
            let render_started = Instant::now();
            let rendered: Vec<_> = batch
                .par_iter()
                .with_max_len(1)
                .map(|loaded| {
                    bound
                        .contributions(&loaded.camera, &loaded.mask_ids, params.contrib)
                        .map_err(|source| DistillError::Render {
                            view: loaded.name.clone(),
                            source,
                        })
                })
                .collect();
            timings.render_inject += render_started.elapsed().as_secs_f64();
            for (loaded, contributions) in batch.into_iter().zip(rendered) {
                let contributions = contributions?;
                counts.masks_in_tables += loaded.feature_rows.len();
                counts.masks_visible += loaded.masks_visible;
                injection
                    .add_view(
                        done as u32,
                        contributions,
                        &loaded.features,
                        &loaded.feature_rows,
                        dim,
                        params,
                    )
                    .map_err(|source| DistillError::MaskTable {
                        view: loaded.name.clone(),
                        source,
                    })?;
                done += 1;
                progress.view_done(done, total_views, &loaded.name);
            }
        }
        Ok(())
    })?;
    timings.filter = injection.filter_seconds;
    counts.masks_with_gaussians = injection.masks.len();
    counts.masks_kept = injection.kept.len();
    counts.kept_memberships = injection.kept.iter().map(|m| m.gaussians.len()).sum();

    progress.stage(Stage::Cluster);
    let cluster_started = Instant::now();
    if refine.composite {
        set_aside_composites(&mut injection, gaussians.len(), params, &mut counts);
    }
    let covis = injection.visibility.take().map(|visibility| {
        let mask_view = injection
            .kept
            .iter()
            .map(|k| injection.masks.view[k.mask as usize])
            .collect();
        refine::CoVisibility::new(&injection.kept, mask_view, &visibility, total_views)
    });
    let mut clustering =
        cluster::cluster_covisible(&injection.kept, gaussians.len(), params, covis.as_ref());
    drop(covis);
    let too_many = |clustering: &cluster::Clustering| {
        (clustering.n_clusters > (u16::MAX - 1) as usize).then_some(DistillError::TooManyClusters {
            clusters: clustering.n_clusters,
        })
    };
    // Before the features are summed (C × dim f64), unless a merge may bring the count down.
    if let Some(e) = too_many(&clustering).filter(|_| !refine.merge) {
        return Err(e);
    }
    let features_of = |clustering: &cluster::Clustering| {
        if refine.features {
            refine::weighted_cluster_features(&injection.kept, clustering, dim, params.feat)
        } else {
            cluster::cluster_features(&injection.kept, clustering, dim)
        }
    };
    let mut features = features_of(&clustering);
    if refine.merge {
        counts.clusters_before_merge = Some(clustering.n_clusters);
        clustering = refine::merge_contained(
            &injection.kept,
            &clustering,
            &features,
            dim,
            gaussians.len(),
            refine::MERGE_CONTAINMENT,
            refine::MERGE_FEATURE,
        );
        features = features_of(&clustering);
    }
    if let Some(e) = too_many(&clustering) {
        return Err(e);
    }
    let mut cluster_ids: Vec<u16> = injection
        .assignment()
        .iter()
        .map(|&k| {
            if k == UNASSIGNED {
                NO_CLUSTER
            } else {
                clustering.mask_cluster[k as usize] as u16
            }
        })
        .collect();
    if refine.coverage {
        let fill = refine::fill_from_neighbours(gaussians, &mut cluster_ids);
        counts.gaussians_filled = Some(fill.filled);
    }
    if refine.whole {
        let done = whole::complete_objects(gaussians, &mut cluster_ids, clustering.n_clusters);
        tracing::debug!(?done, "whole-object completion");
        *counts.gaussians_filled.get_or_insert(0) += done.filled;
    }
    let mut cluster_sizes = vec![0u32; clustering.n_clusters];
    for &id in &cluster_ids {
        if let Some(size) = cluster_sizes.get_mut(id as usize) {
            *size += 1;
        }
    }
    timings.cluster = cluster_started.elapsed().as_secs_f64();
    timings.total = started.elapsed().as_secs_f64();

    counts.graph_edges = clustering.n_edges;
    counts.overlapping_mask_pairs = clustering.n_overlapping_pairs;
    counts.clusters = clustering.n_clusters;
    counts.clusters_nonempty = cluster_sizes.iter().filter(|&&s| s > 0).count();
    counts.gaussians_assigned = cluster_sizes.iter().map(|&s| s as usize).sum();

    let masks = &injection.masks;
    let mask_cluster = masks
        .kept
        .iter()
        .map(|&k| {
            if k == UNASSIGNED {
                -1
            } else {
                clustering.mask_cluster[k as usize] as i32
            }
        })
        .collect();
    let provenance = MaskProvenance {
        view: masks.view.clone(),
        row: masks.row.clone(),
        size: masks.size.clone(),
        cluster: mask_cluster,
    };
    let field = Field {
        cluster_ids,
        cluster_features: features,
        dim,
        cluster_sizes,
        masks: provenance,
    };
    let mut report = DistillReport {
        params: *params,
        backend: backend.name(),
        counts,
        timings,
        calibration,
        warnings: Vec::new(),
    };
    report.warnings = diagnose::warnings(&report, &field.masks.size);
    Ok((field, report))
}
