//! Dilation of a selection: every Gaussian within a radius of a selected one, through a
//! uniform grid of the selected Gaussians, bounded in work and cancelable; and erosion, its
//! dual (the same dilation of the complement, complemented), so both share one grid, one
//! distance test and one work bound.

use crate::cancel::Cancel;

use super::error::EditError;

/// A dilation radius must be a finite number > 0.
pub fn check_dilation_radius(radius: f32) -> Result<(), EditError> {
    if radius.is_finite() && radius > 0.0 {
        Ok(())
    } else {
        Err(EditError::BadSelection(format!(
            "dilation radius must be a finite number > 0, got {radius}"
        )))
    }
}

/// Distance tests a dilation may make per Gaussian of the scene on average (past a fixed
/// allowance of [`DILATION_TESTS_FLOOR`]): an ordinary dilation makes a few; only Gaussians
/// packed far closer than the radius's grid cell, on top of each other, make thousands.
pub const DILATION_TESTS_PER_GAUSSIAN: u64 = 256;
/// Distance tests any dilation may make, whatever the scene's size.
pub const DILATION_TESTS_FLOOR: u64 = 1 << 26;

/// Grid cells per axis of the scene's extent, at most: a radius far below the extent / 2^20
/// gets cells of that size (cells at least as large as the radius still find every
/// neighbour), so the cell coordinates stay exact integers. (Cells of `radius` itself
/// overflowed for a tiny radius and put every Gaussian in one saturated cell.)
const MAX_CELLS_PER_AXIS: f64 = (1u32 << 20) as f64;

/// Gaussians one checkpoint of the dilation covers.
const DILATION_CHUNK: usize = 1 << 16;

/// The distance tests one dilation of a scene of `n` Gaussians may make (and every dilation
/// of one selection expression together: see [`DilationBudget`]).
pub(super) fn dilation_budget(n: usize) -> u64 {
    (n as u64)
        .saturating_mul(DILATION_TESTS_PER_GAUSSIAN)
        .max(DILATION_TESTS_FLOOR)
}

/// What is left of a work bound shared by several dilations and erosions (a selection
/// expression's grows and shrinks): without it, an expression of many grows would cost many
/// times the bound of one.
#[derive(Debug, Clone, Copy)]
pub(super) struct DilationBudget {
    pub(super) total: u64,
    pub(super) left: u64,
}

impl DilationBudget {
    pub(super) fn for_scene(n: usize) -> DilationBudget {
        let total = dilation_budget(n);
        DilationBudget { total, left: total }
    }
}

/// Every Gaussian within `radius` of a selected one, through a uniform grid of the selected
/// Gaussians; bounded in work ([`DILATION_TESTS_PER_GAUSSIAN`]).
#[cfg(test)]
pub(super) fn dilated(
    mask: &[bool],
    positions: &[[f32; 3]],
    radius: f32,
    cancel: &Cancel,
) -> Result<Vec<bool>, EditError> {
    let mut budget = DilationBudget::for_scene(positions.len());
    dilated_counting(mask, positions, radius, &mut budget, cancel).map(|(out, _)| out)
}

/// The selected Gaussians with no unselected one within `radius` (an erosion): the
/// complement of the complement's dilation, under the same work bound as a dilation.
pub(super) fn eroded(
    mask: &[bool],
    positions: &[[f32; 3]],
    radius: f32,
    budget: &mut DilationBudget,
    cancel: &Cancel,
) -> Result<Vec<bool>, EditError> {
    let outside: Vec<bool> = mask.iter().map(|&m| !m).collect();
    let (grown, _) = dilated_counting(&outside, positions, radius, budget, cancel)?;
    Ok(grown.into_iter().map(|g| !g).collect())
}

/// [`dilated`] under `budget` (what is left is taken off it), with the distance tests it made.
pub(super) fn dilated_counting(
    mask: &[bool],
    positions: &[[f32; 3]],
    radius: f32,
    shared: &mut DilationBudget,
    cancel: &Cancel,
) -> Result<(Vec<bool>, u64), EditError> {
    use rayon::prelude::*;
    use std::sync::atomic::{AtomicU64, Ordering};
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in positions {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let extent = (0..3)
        .map(|k| (hi[k] as f64 - lo[k] as f64).max(0.0))
        .fold(0.0f64, f64::max);
    let cell = (radius as f64)
        .max(extent / MAX_CELLS_PER_AXIS)
        .max(f64::MIN_POSITIVE);
    let key = |p: &[f32; 3]| -> [i32; 3] {
        [0, 1, 2].map(|k| ((p[k] as f64 - lo[k] as f64) / cell).floor() as i32)
    };
    let mut grid: rustc_hash::FxHashMap<[i32; 3], Vec<u32>> = Default::default();
    // Unselected Gaussians outside the selection's box grown by the radius need no lookup.
    let mut near_lo = [f32::INFINITY; 3];
    let mut near_hi = [f32::NEG_INFINITY; 3];
    for (i, p) in positions.iter().enumerate() {
        if mask[i] {
            grid.entry(key(p)).or_default().push(i as u32);
            for k in 0..3 {
                near_lo[k] = near_lo[k].min(p[k]);
                near_hi[k] = near_hi[k].max(p[k]);
            }
        }
    }
    let budget = shared.left;
    let total = shared.total;
    let tests = AtomicU64::new(0);
    let over_budget = || {
        let together = if budget < total {
            " with the selection's other grows and shrinks"
        } else {
            ""
        };
        EditError::BadSelection(format!(
            "dilating by {radius} would take more than {total} distance tests{together} \
             ({DILATION_TESTS_PER_GAUSSIAN} per Gaussian of the scene): the selected Gaussians \
             are packed far closer together than a grid cell of this scene (its extent / \
             2^20); use a radius of at least {:.3e}, or no dilation",
            extent / MAX_CELLS_PER_AXIS
        ))
    };
    let r2 = radius * radius;
    let chunks: Vec<Vec<bool>> = positions
        .par_chunks(DILATION_CHUNK)
        .enumerate()
        .map(|(c, chunk)| -> Result<Vec<bool>, EditError> {
            cancel.check()?;
            if tests.load(Ordering::Relaxed) > budget {
                return Err(over_budget());
            }
            let mut made = 0u64;
            let out: Vec<bool> = chunk
                .iter()
                .enumerate()
                .map(|(j, p)| {
                    let i = c * DILATION_CHUNK + j;
                    if mask[i] {
                        return true;
                    }
                    if made > budget {
                        return false; // over: the chunk is refused below
                    }
                    let near =
                        (0..3).all(|k| p[k] >= near_lo[k] - radius && p[k] <= near_hi[k] + radius);
                    if !near {
                        return false;
                    }
                    let at = key(p);
                    for dx in -1..=1 {
                        for dy in -1..=1 {
                            for dz in -1..=1 {
                                let Some(list) = grid.get(&[at[0] + dx, at[1] + dy, at[2] + dz])
                                else {
                                    continue;
                                };
                                for &s in list {
                                    made += 1;
                                    if made > budget {
                                        return false;
                                    }
                                    let q = positions[s as usize];
                                    let d2 = (p[0] - q[0]).powi(2)
                                        + (p[1] - q[1]).powi(2)
                                        + (p[2] - q[2]).powi(2);
                                    if d2 <= r2 {
                                        return true;
                                    }
                                }
                            }
                        }
                    }
                    false
                })
                .collect();
            if tests.fetch_add(made, Ordering::Relaxed) + made > budget {
                return Err(over_budget());
            }
            Ok(out)
        })
        .collect::<Result<_, _>>()?;
    let made = tests.into_inner();
    shared.left = shared.left.saturating_sub(made);
    Ok((chunks.concat(), made))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dilation_adds_exactly_the_gaussians_within_the_radius() {
        let positions: Vec<[f32; 3]> = (0..50).map(|i| [i as f32 * 0.1, 0.0, 0.0]).collect();
        let mut mask = vec![false; 50];
        mask[10] = true;
        let out = dilated(&mask, &positions, 0.25, &Cancel::never()).unwrap();
        let picked: Vec<usize> = (0..50).filter(|&i| out[i]).collect();
        assert_eq!(picked, vec![8, 9, 10, 11, 12]);
    }

    /// The brute-force answer a dilation must give.
    fn dilated_by_brute_force(mask: &[bool], positions: &[[f32; 3]], radius: f32) -> Vec<bool> {
        let r2 = radius * radius;
        let selected: Vec<[f32; 3]> = positions
            .iter()
            .zip(mask)
            .filter(|(_, &m)| m)
            .map(|(p, _)| *p)
            .collect();
        positions
            .iter()
            .zip(mask)
            .map(|(p, &m)| {
                m || selected.iter().any(|q| {
                    (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2) <= r2
                })
            })
            .collect()
    }

    fn scattered(n: usize, seed: u64) -> Vec<[f32; 3]> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| [0, 1, 2].map(|_| rng.random_range(-5.0f32..5.0)))
            .collect()
    }

    #[test]
    fn dilation_equals_brute_force_for_any_radius() {
        let positions = scattered(3000, 7);
        let mask: Vec<bool> = (0..3000).map(|i| i % 97 == 0).collect();
        for radius in [1e-30, 1e-6, 0.05, 0.3, 1.0, 4.0, 100.0, 1e30] {
            assert_eq!(
                dilated(&mask, &positions, radius, &Cancel::never()).unwrap(),
                dilated_by_brute_force(&mask, &positions, radius),
                "radius {radius}"
            );
        }
    }

    /// A radius far below the scene's scale used to put every Gaussian in one grid cell (the
    /// cell coordinate saturated), costing selected × unselected distance tests.
    #[test]
    fn a_tiny_dilation_radius_stays_cheap() {
        let positions = scattered(400_000, 3);
        let mask: Vec<bool> = (0..positions.len()).map(|i| i % 50 == 0).collect();
        let mut budget = DilationBudget::for_scene(positions.len());
        let (out, tests) =
            dilated_counting(&mask, &positions, 1e-30, &mut budget, &Cancel::never()).unwrap();
        assert_eq!(out, mask, "nothing lies within 1e-30 of another point");
        // One grid cell for all would be 8 000 selected × 392 000 others = 3.1e9 tests.
        assert!(tests < 1000, "{tests} distance tests");
    }

    #[test]
    fn dilation_past_its_work_bound_is_refused_and_a_cancel_stops_it() {
        // Two far corners make the grid's cells about 1 unit wide; 40 000 Gaussians packed in
        // [0, 0.5] along x, every other one selected, far farther apart than the radius: each
        // unselected one tests every selected one of its cell.
        let mut positions: Vec<[f32; 3]> = (0..40_000)
            .map(|i| [i as f32 * 1.25e-5, 0.0, 0.0])
            .collect();
        positions.push([1e6, 1e6, 1e6]);
        positions.push([-1e6, -1e6, -1e6]);
        let mask: Vec<bool> = (0..positions.len())
            .map(|i| i % 2 == 0 && i < 40_000)
            .collect();
        match dilated(&mask, &positions, 1e-7, &Cancel::never()) {
            Err(EditError::BadSelection(m)) => {
                assert!(m.contains("distance tests"), "{m}");
                assert!(m.contains("1e-7") || m.contains("0.0000001"), "{m}");
            }
            other => panic!("expected the work bound, got {other:?}"),
        }
        let cancel = Cancel::new();
        cancel.cancel();
        let scattered = scattered(1000, 1);
        assert!(matches!(
            dilated(&vec![true; 1000], &scattered, 0.1, &cancel),
            Err(EditError::Canceled(_))
        ));
    }
}
