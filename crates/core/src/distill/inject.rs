//! Indexed feature injection (§3.3): turning each view's per-mask contributions into the kept
//! masks' Gaussian sets G_k and each Gaussian's most influential kept mask.

use crate::render::ViewContributions;

use super::filter::keep_mask;
pub use super::graph::KeptMask;
use super::graph::Visibility;
use crate::params::DistillParams;

/// Every mask that reached at least one Gaussian, in the order views were processed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MaskTable {
    /// Index of the mask's view (in the scene's sorted view list).
    pub view: Vec<u32>,
    /// Row of the mask in the view's `<name>_f.npy`.
    pub row: Vec<u32>,
    /// |G_k|.
    pub size: Vec<u32>,
    /// Position among the kept masks, or `u32::MAX` when filtered out.
    pub kept: Vec<u32>,
}

impl MaskTable {
    pub fn len(&self) -> usize {
        self.view.len()
    }
    pub fn is_empty(&self) -> bool {
        self.view.is_empty()
    }
}

/// Accumulates injection across views. Memory: two values per Gaussian plus the kept sets.
pub struct Injection {
    pub masks: MaskTable,
    pub kept: Vec<KeptMask>,
    /// Per Gaussian: the largest influence seen on a kept mask, and that mask (kept index).
    best_influence: Vec<f32>,
    best_mask: Vec<u32>,
    /// Which views each Gaussian reached a mask in (kept or not), when asked for
    /// ([`Injection::with_visibility`]): what the co-visible IoU of the refined method needs.
    pub visibility: Option<Visibility>,
    keep_influences: bool,
    pub filter_seconds: f64,
}

/// A view's contributions name a mask its feature table does not have.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("mask {mask} received contributions but the view's feature table has {masks} masks")]
pub struct MaskOutOfRange {
    pub mask: u32,
    pub masks: usize,
}

/// No kept mask assigned.
pub const UNASSIGNED: u32 = u32::MAX;

impl Injection {
    pub fn new(n_gaussians: usize) -> Self {
        Injection {
            masks: MaskTable::default(),
            kept: Vec::new(),
            best_influence: vec![0.0; n_gaussians],
            best_mask: vec![UNASSIGNED; n_gaussians],
            visibility: None,
            keep_influences: false,
            filter_seconds: 0.0,
        }
    }

    /// Also keeps each kept mask's per-member influences ([`KeptMask::member_influence`]).
    pub fn keeping_influences(mut self) -> Self {
        self.keep_influences = true;
        self
    }

    /// Also records, per Gaussian, the views among `n_views` it reached a mask in.
    pub fn with_visibility(mut self, n_views: usize) -> Self {
        self.visibility = Some(Visibility::new(self.best_mask.len(), n_views));
        self
    }

    /// Each Gaussian's most influential kept mask, to be changed by the refinements.
    pub fn assignment_mut(&mut self) -> &mut [u32] {
        &mut self.best_mask
    }

    /// Adds one view. `features` is the view's K×dim table (local mask order), `rows` their rows in
    /// the view's `_f.npy`. A contribution to a mask the table does not have is an error (the
    /// mask map and the table disagree), never a silently dropped mask.
    pub fn add_view(
        &mut self,
        view: u32,
        contributions: ViewContributions,
        features: &[f32],
        rows: &[u32],
        dim: usize,
        params: &DistillParams,
    ) -> Result<(), MaskOutOfRange> {
        let started = std::time::Instant::now();
        let noise = params.effective_noise();
        let table = features.len().checked_div(dim).unwrap_or(0);
        if let Some(bad) = contributions
            .masks
            .iter()
            .find(|mc| mc.mask as usize >= table.min(rows.len()))
        {
            return Err(MaskOutOfRange {
                mask: bad.mask,
                masks: table.min(rows.len()),
            });
        }
        for mc in contributions.masks {
            let local = mc.mask as usize;
            let mask_index = self.masks.len() as u32;
            let size = mc.gaussians.len() as u32;
            if let Some(v) = &mut self.visibility {
                for &g in &mc.gaussians {
                    v.mark(g, view);
                }
            }
            self.masks.view.push(view);
            self.masks.row.push(rows[local]);
            self.masks.size.push(size);
            if !keep_mask(size, noise) {
                self.masks.kept.push(UNASSIGNED);
                continue;
            }
            let feature = &features[local * dim..(local + 1) * dim];
            let kept_index = self.kept.len() as u32;
            self.masks.kept.push(kept_index);
            for (&g, &inf) in mc.gaussians.iter().zip(&mc.influence) {
                let g = g as usize;
                // Strictly greater: ties go to the earlier mask, deterministically.
                if inf > self.best_influence[g] {
                    self.best_influence[g] = inf;
                    self.best_mask[g] = kept_index;
                }
            }
            let influence = mc.influence.iter().sum();
            self.kept.push(KeptMask {
                mask: mask_index,
                gaussians: mc.gaussians,
                feature: normalized(feature),
                influence,
                member_influence: if self.keep_influences {
                    mc.influence
                } else {
                    Vec::new()
                },
            });
        }
        self.filter_seconds += started.elapsed().as_secs_f64();
        Ok(())
    }

    /// Each Gaussian's most influential kept mask (kept index) or [`UNASSIGNED`].
    pub fn assignment(&self) -> &[u32] {
        &self.best_mask
    }
}

pub fn normalized(v: &[f32]) -> Vec<f32> {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if n > 0.0 {
        v.iter().map(|x| x / n).collect()
    } else {
        v.to_vec()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::MaskContributions;

    fn view(masks: &[(u32, usize)]) -> ViewContributions {
        ViewContributions {
            masks: masks
                .iter()
                .map(|&(mask, n)| MaskContributions {
                    mask,
                    gaussians: (0..n as u32).collect(),
                    influence: vec![0.5; n],
                })
                .collect(),
        }
    }

    #[test]
    fn a_mask_outside_the_feature_table_is_an_error_not_a_filtered_mask() {
        let params = DistillParams {
            noise: 1,
            ..DistillParams::default()
        };
        let mut inj = Injection::new(10);
        // Two masks in the table (dim 2), a contribution to mask 2.
        let features = [1.0, 0.0, 0.0, 1.0];
        let err = inj
            .add_view(0, view(&[(0, 3), (2, 3)]), &features, &[0, 1], 2, &params)
            .unwrap_err();
        assert_eq!(err, MaskOutOfRange { mask: 2, masks: 2 });
        assert!(inj.masks.is_empty(), "nothing half-added");
        inj.add_view(0, view(&[(0, 3), (1, 1)]), &features, &[0, 1], 2, &params)
            .unwrap();
        assert_eq!(inj.kept.len(), 2);
    }
}
