//! What an edit selects: one selector ([`Selector`]: a query, clusters, indices), or an
//! expression of them ([`SelectionExpr`]) with boxes and spheres of space, union, intersection,
//! difference, and grow/shrink by a radius.
//!
//! Core knows no text encoder: a text leaf is embedded by the caller (the CLI and the server
//! each through their own text path, which also gives each text its warning). The caller
//! lists the query leaves ([`SelectionExpr::query_leaves`]), embeds each, and hands the
//! embeddings back in the same order ([`SelectorInputs::embeddings`]).
//!
//! Bounded against a hostile expression: at most [`MAX_DEPTH`] levels and [`MAX_NODES`]
//! nodes (refused while parsing, before anything is built past the bound), and every grow and
//! shrink of one expression share one dilation work bound (`DilationBudget`).

mod json;
#[cfg(test)]
mod tests;

use crate::cancel::Cancel;
use crate::field::{Field, NO_CLUSTER};
use crate::query::{self, SelectMode};

use super::dilate::{check_dilation_radius, dilated_counting, eroded, DilationBudget};
use super::error::EditError;

pub use json::{FlatSelection, LeafMode};

/// Levels an expression may nest (a leaf alone is 1): deeper is refused while parsing.
pub const MAX_DEPTH: usize = 16;
/// Nodes (leaves and combinators) an expression may have.
pub const MAX_NODES: usize = 64;

/// What to select.
#[derive(Debug, Clone, PartialEq)]
pub enum Selector {
    /// The clusters a query embedding selects under `mode`.
    Query {
        embedding: Vec<f32>,
        mode: SelectMode,
    },
    /// These clusters.
    Clusters(Vec<u16>),
    /// These Gaussians.
    Indices(Vec<u32>),
}

/// A query leaf as asked: a text (the caller embeds it) or an embedding.
#[derive(Debug, Clone, PartialEq)]
pub enum QueryLeaf {
    Text(String),
    Embedding(Vec<f32>),
}

/// A selection expression. Its JSON form (the HTTP bodies', `lightsplat edit --select`'s) is
/// an object with one key naming the node: `text`/`embedding` (with optional `mode`,
/// `delta`), `clusters`, `indices`, `box` {min, max}, `sphere` {centre, radius}, `union` [..],
/// `intersection` [..], `difference` [a, b], `grow`/`shrink` {radius, of}; a leaf may carry
/// `dilate` (the older spelling of a grow of that leaf).
#[derive(Debug, Clone, PartialEq)]
pub enum SelectionExpr {
    /// The clusters a query selects; `mode` `None` is the caller's default.
    Query {
        query: QueryLeaf,
        mode: Option<SelectMode>,
    },
    Clusters(Vec<u16>),
    Indices(Vec<u32>),
    /// The Gaussians whose centre lies in the axis-aligned box (bounds included).
    Box {
        min: [f32; 3],
        max: [f32; 3],
    },
    /// The Gaussians whose centre lies within `radius` of `centre`.
    Sphere {
        centre: [f32; 3],
        radius: f32,
    },
    /// Selected by any.
    Union(Vec<SelectionExpr>),
    /// Selected by all.
    Intersection(Vec<SelectionExpr>),
    /// Selected by the first and not the second.
    Difference(Box<SelectionExpr>, Box<SelectionExpr>),
    /// Plus every Gaussian within `radius` of a selected one (a dilation).
    Grow {
        radius: f32,
        of: Box<SelectionExpr>,
    },
    /// Less every selected Gaussian with an unselected one within `radius` (an erosion).
    Shrink {
        radius: f32,
        of: Box<SelectionExpr>,
    },
}

impl From<Selector> for SelectionExpr {
    fn from(s: Selector) -> Self {
        match s {
            Selector::Query { embedding, mode } => SelectionExpr::Query {
                query: QueryLeaf::Embedding(embedding),
                mode: Some(mode),
            },
            Selector::Clusters(c) => SelectionExpr::Clusters(c),
            Selector::Indices(i) => SelectionExpr::Indices(i),
        }
    }
}

/// What evaluating an expression needs besides the field.
#[derive(Debug, Clone, Copy)]
pub struct SelectorInputs<'a> {
    /// One embedding per query leaf, in [`SelectionExpr::query_leaves`]' order.
    pub embeddings: &'a [Vec<f32>],
    /// The Gaussians' positions (needed when [`SelectionExpr::needs_positions`]).
    pub positions: Option<&'a [[f32; 3]]>,
    /// The mode of a query leaf that names none.
    pub default_mode: SelectMode,
}

fn bad(m: String) -> EditError {
    EditError::BadSelection(m)
}

fn finite3(what: &str, v: &[f32; 3]) -> Result<(), EditError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(bad(format!("{what} must be finite numbers, got {v:?}")))
    }
}

/// A grow or shrink radius: a finite number > 0.
fn check_radius(what: &str, r: f32) -> Result<(), EditError> {
    if r.is_finite() && r > 0.0 {
        Ok(())
    } else {
        Err(bad(format!(
            "{what} radius must be a finite number > 0, got {r}"
        )))
    }
}

impl SelectionExpr {
    /// Every node, depth first, parents before children.
    fn walk<'a>(&'a self, f: &mut impl FnMut(&'a SelectionExpr)) {
        f(self);
        match self {
            SelectionExpr::Union(v) | SelectionExpr::Intersection(v) => {
                v.iter().for_each(|e| e.walk(f))
            }
            SelectionExpr::Difference(a, b) => {
                a.walk(f);
                b.walk(f);
            }
            SelectionExpr::Grow { of, .. } | SelectionExpr::Shrink { of, .. } => of.walk(f),
            _ => {}
        }
    }

    /// The query leaves (texts and embeddings), depth first: the order
    /// [`SelectorInputs::embeddings`] follows.
    pub fn query_leaves(&self) -> Vec<&QueryLeaf> {
        let mut out = Vec::new();
        self.walk(&mut |e| {
            if let SelectionExpr::Query { query, .. } = e {
                out.push(query);
            }
        });
        out
    }

    /// The expression with every query leaf that names no mode given `mode` (a caller whose
    /// default is fixed when the request is read, so its record names the mode used).
    pub fn with_default_mode(mut self, mode: SelectMode) -> SelectionExpr {
        self.fill_mode(mode);
        self
    }

    fn fill_mode(&mut self, default: SelectMode) {
        match self {
            SelectionExpr::Query { mode, .. } => {
                mode.get_or_insert(default);
            }
            SelectionExpr::Union(v) | SelectionExpr::Intersection(v) => {
                v.iter_mut().for_each(|e| e.fill_mode(default))
            }
            SelectionExpr::Difference(a, b) => {
                a.fill_mode(default);
                b.fill_mode(default);
            }
            SelectionExpr::Grow { of, .. } | SelectionExpr::Shrink { of, .. } => {
                of.fill_mode(default)
            }
            _ => {}
        }
    }

    /// The expression with the query leaves whose `matched` is false (in
    /// [`SelectionExpr::query_leaves`]' order) replaced by a leaf that selects nothing: a query
    /// that names nothing in the scene (the query core's "no match") adds nothing to a union
    /// and takes nothing from a difference, where its best clusters would be noise.
    pub fn without_unmatched(&self, matched: &[bool]) -> SelectionExpr {
        let mut next = 0;
        self.replace_unmatched(matched, &mut next)
    }

    fn replace_unmatched(&self, matched: &[bool], next: &mut usize) -> SelectionExpr {
        let mut go = |e: &SelectionExpr| e.replace_unmatched(matched, next);
        match self {
            SelectionExpr::Query { .. } => {
                let keep = matched.get(*next).copied().unwrap_or(true);
                *next += 1;
                if keep {
                    self.clone()
                } else {
                    SelectionExpr::Indices(Vec::new())
                }
            }
            SelectionExpr::Union(v) => SelectionExpr::Union(v.iter().map(&mut go).collect()),
            SelectionExpr::Intersection(v) => {
                SelectionExpr::Intersection(v.iter().map(&mut go).collect())
            }
            SelectionExpr::Difference(a, b) => {
                let a = go(a);
                SelectionExpr::Difference(Box::new(a), Box::new(go(b)))
            }
            SelectionExpr::Grow { radius, of } => SelectionExpr::Grow {
                radius: *radius,
                of: Box::new(go(of)),
            },
            SelectionExpr::Shrink { radius, of } => SelectionExpr::Shrink {
                radius: *radius,
                of: Box::new(go(of)),
            },
            other => other.clone(),
        }
    }

    /// Whether evaluating needs the Gaussians' positions (a box, a sphere, a grow, a shrink).
    pub fn needs_positions(&self) -> bool {
        let mut needs = false;
        self.walk(&mut |e| {
            needs |= matches!(
                e,
                SelectionExpr::Box { .. }
                    | SelectionExpr::Sphere { .. }
                    | SelectionExpr::Grow { .. }
                    | SelectionExpr::Shrink { .. }
            )
        });
        needs
    }

    /// Whether any leaf names Gaussian indices.
    pub fn has_indices(&self) -> bool {
        let mut has = false;
        self.walk(&mut |e| has |= matches!(e, SelectionExpr::Indices(_)));
        has
    }

    /// (Levels, nodes.)
    fn size(&self) -> (usize, usize) {
        let children: Vec<&SelectionExpr> = match self {
            SelectionExpr::Union(v) | SelectionExpr::Intersection(v) => v.iter().collect(),
            SelectionExpr::Difference(a, b) => vec![a, b],
            SelectionExpr::Grow { of, .. } | SelectionExpr::Shrink { of, .. } => vec![of],
            _ => Vec::new(),
        };
        children
            .into_iter()
            .map(SelectionExpr::size)
            .fold((1, 1), |(d, n), (cd, cn)| (d.max(cd + 1), n + cn))
    }

    /// Refuses numbers that cannot mean anything (non-finite corners, centres and radii, a box
    /// with min > max, a radius ≤ 0, a δ < 0), an empty union or intersection, and an
    /// expression past [`MAX_DEPTH`] or [`MAX_NODES`] (one built in code; a parsed one is
    /// refused while parsing).
    pub fn check(&self) -> Result<(), EditError> {
        let (depth, nodes) = self.size();
        if depth > MAX_DEPTH || nodes > MAX_NODES {
            return Err(bad(format!(
                "the selection has {depth} levels and {nodes} nodes; at most {MAX_DEPTH} \
                 levels and {MAX_NODES} nodes"
            )));
        }
        let mut result = Ok(());
        self.walk(&mut |e| {
            if result.is_ok() {
                result = e.check_node();
            }
        });
        result
    }

    fn check_node(&self) -> Result<(), EditError> {
        match self {
            SelectionExpr::Query { query, mode } => {
                if let Some(SelectMode::Multi { delta }) = mode {
                    if !(delta.is_finite() && *delta >= 0.0) {
                        return Err(bad(format!(
                            "delta must be a finite number ≥ 0, got {delta}"
                        )));
                    }
                }
                match query {
                    QueryLeaf::Text(t) if t.trim().is_empty() => {
                        Err(bad("a text selection's text is empty".into()))
                    }
                    _ => Ok(()),
                }
            }
            SelectionExpr::Box { min, max } => {
                finite3("box min", min)?;
                finite3("box max", max)?;
                if (0..3).any(|k| min[k] > max[k]) {
                    return Err(bad(format!(
                        "box min must be ≤ max on every axis, got min {min:?}, max {max:?}"
                    )));
                }
                Ok(())
            }
            SelectionExpr::Sphere { centre, radius } => {
                finite3("sphere centre", centre)?;
                check_radius("sphere", *radius)
            }
            SelectionExpr::Union(v) if v.is_empty() => {
                Err(bad("union needs at least one selection".into()))
            }
            SelectionExpr::Intersection(v) if v.is_empty() => {
                Err(bad("intersection needs at least one selection".into()))
            }
            // The same words as `--dilate`'s and the flat `dilate`'s refusal.
            SelectionExpr::Grow { radius, .. } => check_dilation_radius(*radius),
            SelectionExpr::Shrink { radius, .. } => check_radius("shrink", *radius),
            _ => Ok(()),
        }
    }
}

/// The Gaussians one selector names.
fn leaf_mask(field: &Field, selector: &Selector) -> Result<Vec<bool>, EditError> {
    let n = field.n_gaussians();
    let mut mask = vec![false; n];
    match selector {
        Selector::Query { embedding, mode } => {
            for i in query::select(field, embedding, *mode)?.indices {
                mask[i as usize] = true;
            }
        }
        Selector::Clusters(ids) => {
            if let Some(bad) = ids.iter().find(|&&c| c as usize >= field.n_clusters()) {
                return Err(EditError::BadSelection(format!(
                    "cluster {bad} does not exist (the field has {})",
                    field.n_clusters()
                )));
            }
            let mut wanted = vec![false; field.n_clusters()];
            for &c in ids {
                wanted[c as usize] = true;
            }
            for (m, &id) in mask.iter_mut().zip(&field.cluster_ids) {
                *m = id != NO_CLUSTER && wanted[id as usize];
            }
        }
        Selector::Indices(ids) => indices_mask(&mut mask, ids)?,
    }
    Ok(mask)
}

fn indices_mask(mask: &mut [bool], ids: &[u32]) -> Result<(), EditError> {
    let n = mask.len();
    for &i in ids {
        let slot = mask.get_mut(i as usize).ok_or_else(|| {
            EditError::BadSelection(format!(
                "Gaussian index {i} out of range (the scene has {n})"
            ))
        })?;
        *slot = true;
    }
    Ok(())
}

fn checked_positions(positions: Option<&[[f32; 3]]>, n: usize) -> Result<&[[f32; 3]], EditError> {
    let positions = positions.ok_or_else(|| {
        bad("a box, sphere, grow, shrink or dilate needs the scene's positions".into())
    })?;
    if positions.len() != n {
        return Err(bad(format!(
            "{} positions for {n} Gaussians",
            positions.len()
        )));
    }
    Ok(positions)
}

/// One flag per Gaussian: the Gaussians `selector` names, then every Gaussian within `dilate`
/// (world units) of a selected one, when given. `cancel` is checked between chunks of the
/// dilation.
pub fn select(
    field: &Field,
    selector: &Selector,
    dilate: Option<(f32, &[[f32; 3]])>,
    cancel: &Cancel,
) -> Result<Vec<bool>, EditError> {
    let mut mask = leaf_mask(field, selector)?;
    if let Some((radius, positions)) = dilate {
        let positions = checked_positions(Some(positions), mask.len())?;
        check_dilation_radius(radius)?;
        let mut budget = DilationBudget::for_scene(positions.len());
        mask = dilated_counting(&mask, positions, radius, &mut budget, cancel)?.0;
    }
    Ok(mask)
}

/// One flag per Gaussian: the Gaussians `expr` selects. Checks it first
/// ([`SelectionExpr::check`]); every grow and shrink share one dilation work bound; `cancel`
/// is checked at every node and between chunks of a dilation.
pub fn evaluate(
    field: &Field,
    expr: &SelectionExpr,
    inputs: &SelectorInputs,
    cancel: &Cancel,
) -> Result<Vec<bool>, EditError> {
    expr.check()?;
    let wanted = expr.query_leaves().len();
    if inputs.embeddings.len() != wanted {
        return Err(bad(format!(
            "{} embeddings for the selection's {wanted} queries",
            inputs.embeddings.len()
        )));
    }
    let mut at = Evaluation {
        field,
        inputs,
        next_query: 0,
        budget: DilationBudget::for_scene(field.n_gaussians()),
        cancel,
    };
    at.eval(expr)
}

struct Evaluation<'a> {
    field: &'a Field,
    inputs: &'a SelectorInputs<'a>,
    next_query: usize,
    budget: DilationBudget,
    cancel: &'a Cancel,
}

impl Evaluation<'_> {
    fn eval(&mut self, e: &SelectionExpr) -> Result<Vec<bool>, EditError> {
        self.cancel.check()?;
        let n = self.field.n_gaussians();
        Ok(match e {
            SelectionExpr::Query { mode, .. } => {
                let embedding = &self.inputs.embeddings[self.next_query];
                self.next_query += 1;
                let mode = mode.unwrap_or(self.inputs.default_mode);
                let mut mask = vec![false; n];
                for i in query::select(self.field, embedding, mode)?.indices {
                    mask[i as usize] = true;
                }
                mask
            }
            SelectionExpr::Clusters(c) => leaf_mask(self.field, &Selector::Clusters(c.clone()))?,
            SelectionExpr::Indices(ids) => {
                let mut mask = vec![false; n];
                indices_mask(&mut mask, ids)?;
                mask
            }
            SelectionExpr::Box { min, max } => checked_positions(self.inputs.positions, n)?
                .iter()
                .map(|p| (0..3).all(|k| p[k] >= min[k] && p[k] <= max[k]))
                .collect(),
            SelectionExpr::Sphere { centre, radius } => {
                let r2 = *radius as f64 * *radius as f64;
                checked_positions(self.inputs.positions, n)?
                    .iter()
                    .map(|p| {
                        (0..3)
                            .map(|k| (p[k] as f64 - centre[k] as f64).powi(2))
                            .sum::<f64>()
                            <= r2
                    })
                    .collect()
            }
            SelectionExpr::Union(v) | SelectionExpr::Intersection(v) => {
                let any = matches!(e, SelectionExpr::Union(_));
                let mut out: Option<Vec<bool>> = None;
                for child in v {
                    let m = self.eval(child)?;
                    out = Some(match out {
                        None => m,
                        Some(mut acc) => {
                            for (a, b) in acc.iter_mut().zip(m) {
                                *a = if any { *a || b } else { *a && b };
                            }
                            acc
                        }
                    });
                }
                out.unwrap_or_else(|| vec![false; n])
            }
            SelectionExpr::Difference(a, b) => {
                let mut out = self.eval(a)?;
                let minus = self.eval(b)?;
                for (o, m) in out.iter_mut().zip(minus) {
                    *o = *o && !m;
                }
                out
            }
            SelectionExpr::Grow { radius, of } => {
                let mask = self.eval(of)?;
                let positions = checked_positions(self.inputs.positions, n)?;
                dilated_counting(&mask, positions, *radius, &mut self.budget, self.cancel)?.0
            }
            SelectionExpr::Shrink { radius, of } => {
                let mask = self.eval(of)?;
                let positions = checked_positions(self.inputs.positions, n)?;
                eroded(&mask, positions, *radius, &mut self.budget, self.cancel)?
            }
        })
    }
}
