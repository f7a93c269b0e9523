//! 3D semantic segmentation: a class per cluster from the classes' cosines, a label per
//! Gaussian.

use super::error::QueryError;
use super::matching::clears;
use super::score::class_cosines;
use crate::field::{Field, NO_CLUSTER};

/// Label of a Gaussian that belongs to no cluster in [`segment`].
pub const NO_LABEL: i32 = -1;

/// The label type of every output (the CLI's `.npy` and the server's `format=u16`): one u16
/// per Gaussian, the class index, [`NO_LABEL_U16`] for none.
pub const NO_LABEL_U16: u16 = u16::MAX;

/// [`segment`]'s labels as the u16 label type.
pub fn labels_u16(labels: &[i32]) -> Vec<u16> {
    labels
        .iter()
        .map(|&l| u16::try_from(l).unwrap_or(NO_LABEL_U16))
        .collect()
}

/// 3D semantic segmentation: each cluster takes the class whose embedding is most similar to its
/// feature; each Gaussian takes its cluster's class ([`NO_LABEL`] for none).
/// `classes` is K × dim, row-major.
pub fn segment(field: &Field, classes: &[f32], k: usize) -> Result<Vec<i32>, QueryError> {
    Ok(labels_from_cosines(
        field,
        &class_cosines(field, classes, k)?,
    ))
}

/// Each Gaussian's class from the classes' cosines ([`class_cosines`]): its cluster's most
/// similar class (the first of equals), [`NO_LABEL`] for none.
pub(crate) fn labels_from_cosines(field: &Field, cosines: &[Vec<f32>]) -> Vec<i32> {
    per_gaussian(field, &cluster_labels(field, cosines))
}

/// [`labels_from_cosines`], keeping a cluster's class only where the cluster clears the "no
/// match" test for it ([`clears`]): a room segmented into "chair, table" labels the chairs
/// and tables, not the floor.
pub(crate) fn labels_of_matching(
    field: &Field,
    cosines: &[Vec<f32>],
    scale: Option<f32>,
) -> Vec<i32> {
    let cleared: Vec<Vec<bool>> = cosines
        .iter()
        .map(|row| clears(field, row, scale))
        .collect();
    let labels: Vec<i32> = cluster_labels(field, cosines)
        .into_iter()
        .enumerate()
        .map(|(c, l)| match usize::try_from(l) {
            Ok(j) if cleared[j][c] => l,
            _ => NO_LABEL,
        })
        .collect();
    per_gaussian(field, &labels)
}

/// Each cluster's most similar class (the first of equals), [`NO_LABEL`] for none.
fn cluster_labels(field: &Field, cosines: &[Vec<f32>]) -> Vec<i32> {
    (0..field.n_clusters())
        .map(|c| {
            let mut best = (NO_LABEL, f32::NEG_INFINITY);
            for (j, row) in cosines.iter().enumerate() {
                let s = row[c];
                if s > best.1 {
                    best = (j as i32, s);
                }
            }
            best.0
        })
        .collect()
}

/// Each Gaussian's label from its cluster's.
fn per_gaussian(field: &Field, cluster_label: &[i32]) -> Vec<i32> {
    field
        .cluster_ids
        .iter()
        .map(|&id| {
            if id == NO_CLUSTER {
                NO_LABEL
            } else {
                cluster_label[id as usize]
            }
        })
        .collect()
}
