//! Text-driven editing and export (knows no HTTP): a list of operations applied to a selection
//! of Gaussians, written as an INRIA PLY that keeps every property of the input, in its order,
//! bit for bit for every Gaussian the edit does not touch.
//!
//! A selection is a cluster query (an embedding with a mode), cluster ids, explicit Gaussian
//! indices or a box or sphere of space, combined by union, intersection and difference and
//! grown or shrunk by a radius ([`SelectionExpr`], in [`selector`]). The operations ([`Op`]) chain in order: `remove` and `extract` change which
//! Gaussians are written, the others change the selected ones. Geometry is edited in the PLY's
//! own (pre-activation) terms: positions, log-scales, quaternions, opacity logits, SH
//! coefficients. Rotations and scalings are about the selection's centroid (where earlier
//! translations moved it); a rotation turns positions, orientations and the SH bands 1–3
//! together, so the colour keeps facing the same way relative to the object.
//!
//! [`write`] streams the input PLY record by record: memory is a flag per Gaussian and one
//! chunk of records, whatever the scene's size.

mod dilate;
mod error;
pub mod selector;
mod sh_rotation;
pub mod write;

use serde::{Deserialize, Serialize};

pub use dilate::{check_dilation_radius, DILATION_TESTS_FLOOR, DILATION_TESTS_PER_GAUSSIAN};
pub use error::EditError;
pub use selector::{
    evaluate, select, LeafMode, QueryLeaf, SelectionExpr, Selector, SelectorInputs, MAX_DEPTH,
    MAX_NODES,
};
pub use write::{
    write_edited, write_labelled, write_segmentation_colours, write_splat, EditSummary,
    SPLAT_RECORD,
};

/// `0.5 + C0 · f_dc` is the colour the SH DC term gives.
pub const SH_C0: f32 = 0.282_094_79;

/// One editing operation on the selected Gaussians.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case", deny_unknown_fields)]
pub enum Op {
    // Struct variants, not unit ones: serde checks `deny_unknown_fields` only on those, so
    // `{"op": "remove", "factor": 2}` is refused instead of silently dropping `factor`.
    /// Drop the selection.
    Remove {},
    /// Keep only the selection.
    Extract {},
    /// Multiply the opacity by `factor` (≥ 0; the result is clamped below 1).
    Opacity { factor: f32 },
    /// Set the colour to `color` (sRGB `#rrggbb`): the SH DC term, with the higher bands
    /// multiplied by `bands` (default 0: the colour is the same from every view). The British
    /// `recolour` and `colour` are read too.
    #[serde(alias = "recolour")]
    Recolor {
        #[serde(alias = "colour")]
        color: String,
        #[serde(default)]
        bands: f32,
    },
    /// Blend the colour towards `color` by `amount` in [0, 1] (the higher bands fade by the
    /// same amount). `colour` is read too.
    Tint {
        #[serde(alias = "colour")]
        color: String,
        amount: f32,
    },
    /// Move by `offset` (world units).
    Translate { offset: [f32; 3] },
    /// Rotate about the selection's centroid by a unit quaternion (w, x, y, z), or by
    /// `degrees` about `axis`.
    Rotate {
        // Absent, not null, when unset: openapi.yaml's Op has these as arrays and a number.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        quaternion: Option<[f64; 4]>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        axis: Option<[f64; 3]>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        degrees: Option<f64>,
    },
    /// Scale about the selection's centroid by `factor` (> 0): positions and Gaussian sizes.
    /// `enlarge` is the same operation.
    #[serde(alias = "enlarge")]
    Scale { factor: f32 },
}

/// `#rrggbb` (or `rrggbb`) → linear values in [0, 1] (3DGS colours are the images' sRGB values,
/// so no gamma is applied).
pub fn parse_color(s: &str) -> Result<[f32; 3], EditError> {
    let hex = s.trim().trim_start_matches('#');
    let bad = || EditError::BadOp(format!("colour {s:?}: expected #rrggbb"));
    if hex.len() != 6 || !hex.chars().all(|c| c.is_ascii_hexdigit()) {
        return Err(bad());
    }
    let byte = |i: usize| u8::from_str_radix(&hex[i..i + 2], 16).map_err(|_| bad());
    Ok([byte(0)?, byte(2)?, byte(4)?].map(|b| b as f32 / 255.0))
}

fn numbers<const N: usize>(what: &str, s: &str) -> Result<[f64; N], EditError> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != N {
        return Err(EditError::BadOp(format!(
            "{what}: expected {N} comma-separated numbers, got {s:?}"
        )));
    }
    let mut out = [0.0; N];
    for (o, p) in out.iter_mut().zip(parts) {
        *o = p
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| EditError::BadOp(format!("{what}: {p:?} is not a finite number")))?;
    }
    Ok(out)
}

impl std::str::FromStr for Op {
    type Err = EditError;

    /// The command line's form: `remove`, `extract`, `opacity=0.5`, `recolor=#ff3030[,BANDS]`,
    /// `tint=#00ff00,0.5`, `translate=x,y,z`, `rotate=x,y,z,DEGREES` (axis-angle) or
    /// `rotate=q:w,x,y,z`, `scale=1.5` (or `enlarge=1.5`).
    fn from_str(s: &str) -> Result<Op, EditError> {
        let (name, arg) = match s.split_once('=') {
            Some((n, a)) => (n.trim(), Some(a.trim())),
            None => (s.trim(), None),
        };
        let need = |what: &str| {
            arg.ok_or_else(|| EditError::BadOp(format!("{name} needs a value: {name}={what}")))
        };
        let op = match name {
            "remove" => Op::Remove {},
            "extract" => Op::Extract {},
            "opacity" => Op::Opacity {
                factor: numbers::<1>("opacity", need("FACTOR")?)?[0] as f32,
            },
            "recolor" | "recolour" => {
                let v = need("#rrggbb[,BANDS]")?;
                let (color, bands) = match v.split_once(',') {
                    Some((c, b)) => (c, numbers::<1>("recolor bands", b)?[0] as f32),
                    None => (v, 0.0),
                };
                Op::Recolor {
                    color: color.to_string(),
                    bands,
                }
            }
            "tint" => {
                let v = need("#rrggbb,AMOUNT")?;
                let (color, amount) = v.split_once(',').ok_or_else(|| {
                    EditError::BadOp(format!("tint={v}: expected #rrggbb,AMOUNT"))
                })?;
                Op::Tint {
                    color: color.to_string(),
                    amount: numbers::<1>("tint amount", amount)?[0] as f32,
                }
            }
            "translate" | "move" => Op::Translate {
                offset: numbers::<3>("translate", need("X,Y,Z")?)?.map(|v| v as f32),
            },
            "rotate" => {
                let v = need("X,Y,Z,DEGREES or q:W,X,Y,Z")?;
                match v.strip_prefix("q:") {
                    Some(q) => Op::Rotate {
                        quaternion: Some(numbers::<4>("rotate quaternion", q)?),
                        axis: None,
                        degrees: None,
                    },
                    None => {
                        let a = numbers::<4>("rotate axis and degrees", v)?;
                        Op::Rotate {
                            quaternion: None,
                            axis: Some([a[0], a[1], a[2]]),
                            degrees: Some(a[3]),
                        }
                    }
                }
            }
            "scale" | "enlarge" => Op::Scale {
                factor: numbers::<1>("scale", need("FACTOR")?)?[0] as f32,
            },
            other => {
                return Err(EditError::BadOp(format!(
                    "unknown operation {other:?} (remove, extract, opacity, recolor, tint, \
                     translate, rotate, scale/enlarge)"
                )))
            }
        };
        op.check()?;
        Ok(op)
    }
}

impl Op {
    /// Refuses values that cannot mean anything.
    pub fn check(&self) -> Result<(), EditError> {
        let bad = |m: String| Err(EditError::BadOp(m));
        match self {
            Op::Opacity { factor } if !(factor.is_finite() && *factor >= 0.0) => bad(format!(
                "opacity factor must be a finite number ≥ 0, got {factor}"
            )),
            Op::Recolor { color, bands } => {
                parse_color(color)?;
                if !bands.is_finite() {
                    return bad(format!("recolor bands must be finite, got {bands}"));
                }
                Ok(())
            }
            Op::Tint { color, amount } => {
                parse_color(color)?;
                if !(0.0..=1.0).contains(amount) {
                    return bad(format!("tint amount must be in [0, 1], got {amount}"));
                }
                Ok(())
            }
            Op::Translate { offset } if offset.iter().any(|v| !v.is_finite()) => {
                bad(format!("translate offset must be finite, got {offset:?}"))
            }
            Op::Rotate { .. } => self.rotation().map(|_| ()),
            Op::Scale { factor } if !(factor.is_finite() && *factor > 0.0) => bad(format!(
                "scale factor must be a finite number > 0, got {factor}"
            )),
            _ => Ok(()),
        }
    }

    /// The unit quaternion (w, x, y, z) of a rotation.
    fn rotation(&self) -> Result<[f64; 4], EditError> {
        let Op::Rotate {
            quaternion,
            axis,
            degrees,
        } = self
        else {
            return Err(EditError::BadOp("not a rotation".into()));
        };
        let q = match (quaternion, axis, degrees) {
            (Some(q), None, None) => *q,
            (None, Some(a), Some(d)) => {
                let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
                if !(n > 0.0 && n.is_finite() && d.is_finite()) {
                    return Err(EditError::BadOp(format!(
                        "rotate needs a non-zero finite axis and finite degrees, got {a:?}, {d}"
                    )));
                }
                let (s, c) = (d.to_radians() / 2.0).sin_cos();
                [c, s * a[0] / n, s * a[1] / n, s * a[2] / n]
            }
            _ => {
                return Err(EditError::BadOp(
                    "rotate takes either a quaternion or an axis with degrees".into(),
                ))
            }
        };
        let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        if !(n > 0.0 && n.is_finite()) {
            return Err(EditError::BadOp(format!(
                "rotate quaternion must be non-zero and finite, got {q:?}"
            )));
        }
        Ok(q.map(|v| v / n))
    }
}

/// One operation with everything per-Gaussian application needs, precomputed.
#[derive(Debug, Clone)]
enum Step {
    Opacity(f32),
    /// New DC term, factor on the higher bands.
    Recolor([f32; 3], f32),
    /// Target DC, amount.
    Tint([f32; 3], f32),
    Translate([f32; 3]),
    /// Centre, rotation matrix, quaternion (w, x, y, z), SH band matrices for l = 1..3.
    Rotate([f64; 3], [[f64; 3]; 3], [f64; 4], Box<[Vec<f64>; 3]>),
    /// Centre, factor.
    Scale([f64; 3], f64),
}

/// The operations, resolved against the selection: which Gaussians are written, and what
/// happens to the selected ones.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Per Gaussian: written at all.
    pub keep: Vec<bool>,
    /// Per Gaussian: changed by the steps (a kept, selected Gaussian).
    pub edit: Vec<bool>,
    /// Each step with the index of the operation it comes from (for errors).
    steps: Vec<(usize, Step)>,
    /// The operations' names, in order (for errors).
    op_names: Vec<&'static str>,
}

/// An operation whose result for one Gaussian a PLY reader would refuse.
#[derive(Debug, Clone, PartialEq)]
pub struct StepFault {
    /// Index of the operation in the list (0-based).
    pub op: usize,
    pub op_name: &'static str,
    /// What became unreadable, e.g. "position x = inf".
    pub what: String,
}

impl StepFault {
    /// The error an edit answers with for Gaussian `gaussian`.
    pub fn into_error(self, gaussian: usize) -> EditError {
        EditError::BadOp(format!(
            "operation {} ({}) makes Gaussian {gaussian}'s {}, which no PLY reader takes back \
             (values must stay finite, and a scale's exp() too): use a smaller value",
            self.op + 1,
            self.op_name,
            self.what
        ))
    }
}

impl Op {
    /// The operation's name as the JSON `op` tag spells it.
    pub fn name(&self) -> &'static str {
        match self {
            Op::Remove {} => "remove",
            Op::Extract {} => "extract",
            Op::Opacity { .. } => "opacity",
            Op::Recolor { .. } => "recolor",
            Op::Tint { .. } => "tint",
            Op::Translate { .. } => "translate",
            Op::Rotate { .. } => "rotate",
            Op::Scale { .. } => "scale",
        }
    }
}

/// The first value of one Gaussian (in PLY terms) that the PLY reader would refuse, if any:
/// the reader's own rules (every value finite, exp(log-scale) finite, a non-zero quaternion).
fn unreadable(
    position: &[f32; 3],
    log_scale: &[f32; 3],
    rotation: &[f32; 4],
    opacity_logit: f32,
    sh: &[f32],
) -> Option<String> {
    const AXES: [&str; 3] = ["x", "y", "z"];
    if let Some(k) = position.iter().position(|v| !v.is_finite()) {
        return Some(format!("position {} = {}", AXES[k], position[k]));
    }
    if let Some(k) = log_scale.iter().position(|v| !v.exp().is_finite()) {
        return Some(format!(
            "scale_{k} = {} (log; its exp() overflows)",
            log_scale[k]
        ));
    }
    if rotation.iter().any(|v| !v.is_finite())
        || rotation.iter().map(|&v| v as f64 * v as f64).sum::<f64>() <= 0.0
    {
        return Some(format!("rotation {rotation:?}"));
    }
    if !opacity_logit.is_finite() {
        return Some(format!("opacity = {opacity_logit}"));
    }
    if let Some(k) = sh.iter().position(|v| !v.is_finite()) {
        return Some(format!("SH coefficient {k} = {}", sh[k]));
    }
    None
}

fn dc_of(color: [f32; 3]) -> [f32; 3] {
    color.map(|c| (c - 0.5) / SH_C0)
}

fn quat_matrix(q: [f64; 4]) -> [[f64; 3]; 3] {
    crate::math::unit_quaternion_matrix(q)
}

impl Plan {
    /// Whether `ops` need the Gaussians' positions (a rotation or scaling is about the
    /// selection's centroid).
    pub fn needs_positions(ops: &[Op]) -> bool {
        ops.iter()
            .any(|o| matches!(o, Op::Rotate { .. } | Op::Scale { .. }))
    }

    /// Resolves `ops` for the selection `mask`; `positions` are the scene's, for centroids
    /// (needed only when [`Plan::needs_positions`]).
    pub fn new(
        mask: &[bool],
        ops: &[Op],
        positions: Option<&[[f32; 3]]>,
    ) -> Result<Plan, EditError> {
        if ops.is_empty() {
            return Err(EditError::BadOp("no operation given".into()));
        }
        let n = mask.len();
        let count = mask.iter().filter(|&&m| m).count();
        if count == 0 {
            return Err(EditError::EmptySelection(
                "no Gaussian matched; try --mode multi, a larger δ or other clusters".into(),
            ));
        }
        let mut centroid = [0.0f64; 3];
        match positions {
            Some(positions) if positions.len() == n => {
                for (p, _) in positions.iter().zip(mask).filter(|(_, &m)| m) {
                    for k in 0..3 {
                        centroid[k] += p[k] as f64;
                    }
                }
                centroid = centroid.map(|c| c / count as f64);
            }
            Some(positions) => {
                return Err(EditError::BadSelection(format!(
                    "{} positions for {n} Gaussians",
                    positions.len()
                )))
            }
            None if Self::needs_positions(ops) => {
                return Err(EditError::BadSelection(
                    "rotate and scale need the Gaussians' positions".into(),
                ))
            }
            None => {}
        }
        let mut keep = vec![true; n];
        let mut selected_alive = true;
        let mut steps = Vec::new();
        for (at, op) in ops.iter().enumerate() {
            op.check()?;
            let mut push = |step: Step| steps.push((at, step));
            match op {
                Op::Remove {} => {
                    for (k, &m) in keep.iter_mut().zip(mask) {
                        if m {
                            *k = false;
                        }
                    }
                    selected_alive = false;
                }
                Op::Extract {} => {
                    for (k, &m) in keep.iter_mut().zip(mask) {
                        if !m {
                            *k = false;
                        }
                    }
                }
                Op::Opacity { factor } => push(Step::Opacity(*factor)),
                Op::Recolor { color, bands } => {
                    push(Step::Recolor(dc_of(parse_color(color)?), *bands))
                }
                Op::Tint { color, amount } => push(Step::Tint(dc_of(parse_color(color)?), *amount)),
                Op::Translate { offset } => {
                    for k in 0..3 {
                        centroid[k] += offset[k] as f64;
                    }
                    push(Step::Translate(*offset));
                }
                Op::Rotate { .. } => {
                    let q = op.rotation()?;
                    let r = quat_matrix(q);
                    push(Step::Rotate(
                        centroid,
                        r,
                        q,
                        Box::new(sh_rotation::band_rotations(r)),
                    ));
                }
                Op::Scale { factor } => push(Step::Scale(centroid, *factor as f64)),
            }
        }
        let edit: Vec<bool> = mask
            .iter()
            .zip(&keep)
            .map(|(&m, &k)| m && k && selected_alive && !steps.is_empty())
            .collect();
        Ok(Plan {
            keep,
            edit,
            steps,
            op_names: ops.iter().map(Op::name).collect(),
        })
    }

    pub fn kept(&self) -> usize {
        self.keep.iter().filter(|&&k| k).count()
    }

    /// Applies the steps to one Gaussian in PLY terms: position, log-scale, quaternion
    /// (w, x, y, z), opacity logit, SH `[coeff j][channel c]` (j = 0 the DC term). Refuses,
    /// naming the operation, a step whose result the PLY reader would not take back (a
    /// translation or scaling past f32's range, a log-scale whose exp() overflows).
    pub fn apply(
        &self,
        position: &mut [f32; 3],
        log_scale: &mut [f32; 3],
        rotation: &mut [f32; 4],
        opacity_logit: &mut f32,
        sh: &mut [f32],
    ) -> Result<(), StepFault> {
        for (at, step) in &self.steps {
            match step {
                Step::Opacity(f) => {
                    let a = 1.0 / (1.0 + (-*opacity_logit as f64).exp());
                    let a = (a * *f as f64).clamp(1e-7, 1.0 - 1e-7);
                    *opacity_logit = (a / (1.0 - a)).ln() as f32;
                }
                Step::Recolor(dc, bands) => {
                    sh[..3].copy_from_slice(dc);
                    for v in &mut sh[3..] {
                        *v *= bands;
                    }
                }
                Step::Tint(dc, t) => {
                    for c in 0..3 {
                        sh[c] = (1.0 - t) * sh[c] + t * dc[c];
                    }
                    for v in &mut sh[3..] {
                        *v *= 1.0 - t;
                    }
                }
                Step::Translate(o) => {
                    for k in 0..3 {
                        position[k] += o[k];
                    }
                }
                Step::Rotate(c, r, q, bands) => {
                    let d = [0, 1, 2].map(|k| position[k] as f64 - c[k]);
                    for k in 0..3 {
                        position[k] =
                            (c[k] + r[k][0] * d[0] + r[k][1] * d[1] + r[k][2] * d[2]) as f32;
                    }
                    // q_new = q ⊗ q_old (rotate the Gaussian's frame in world space).
                    let p = rotation.map(|v| v as f64);
                    let prod = [
                        q[0] * p[0] - q[1] * p[1] - q[2] * p[2] - q[3] * p[3],
                        q[0] * p[1] + q[1] * p[0] + q[2] * p[3] - q[3] * p[2],
                        q[0] * p[2] - q[1] * p[3] + q[2] * p[0] + q[3] * p[1],
                        q[0] * p[3] + q[1] * p[2] - q[2] * p[1] + q[3] * p[0],
                    ];
                    *rotation = prod.map(|v| v as f32);
                    rotate_sh(sh, bands);
                }
                Step::Scale(c, f) => {
                    for k in 0..3 {
                        position[k] = (c[k] + f * (position[k] as f64 - c[k])) as f32;
                    }
                    let ln = f.ln() as f32;
                    for s in log_scale.iter_mut() {
                        *s += ln;
                    }
                }
            }
            if let Some(what) = unreadable(position, log_scale, rotation, *opacity_logit, sh) {
                return Err(StepFault {
                    op: *at,
                    op_name: self.op_names.get(*at).copied().unwrap_or("?"),
                    what,
                });
            }
        }
        Ok(())
    }
}

/// Rotates the SH bands present in `sh` (`[coeff][channel]`) by the band matrices.
fn rotate_sh(sh: &mut [f32], bands: &[Vec<f64>; 3]) {
    let coeffs = sh.len() / 3;
    let mut start = 1;
    for (b, l) in [1usize, 2, 3].into_iter().enumerate() {
        let m = 2 * l + 1;
        if start + m > coeffs {
            break;
        }
        for ch in 0..3 {
            let old: Vec<f64> = (0..m).map(|i| sh[(start + i) * 3 + ch] as f64).collect();
            for i in 0..m {
                let v: f64 = (0..m).map(|k| bands[b][i * m + k] * old[k]).sum();
                sh[(start + i) * 3 + ch] = v as f32;
            }
        }
        start += m;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn operations_parse_from_the_command_line_and_refuse_nonsense() {
        assert_eq!("remove".parse::<Op>().unwrap(), Op::Remove {});
        assert_eq!(
            "recolor=#ff3030".parse::<Op>().unwrap(),
            Op::Recolor {
                color: "#ff3030".into(),
                bands: 0.0
            }
        );
        assert_eq!(
            "enlarge=1.5".parse::<Op>().unwrap(),
            Op::Scale { factor: 1.5 }
        );
        assert!(matches!(
            "rotate=0,0,1,90".parse::<Op>().unwrap(),
            Op::Rotate { degrees: Some(d), .. } if d == 90.0
        ));
        for bad in [
            "explode",
            "recolor=red",
            "tint=#00ff00,2",
            "scale=0",
            "scale=-1",
            "translate=1,2",
            "rotate=0,0,0,90",
            "opacity=nan",
            "opacity",
        ] {
            assert!(bad.parse::<Op>().is_err(), "{bad} parsed");
        }
        let json: Vec<Op> = serde_json::from_str(
            r##"[{"op":"recolor","color":"#102030"},{"op":"enlarge","factor":2},{"op":"rotate","axis":[0,0,1],"degrees":45}]"##,
        )
        .unwrap();
        assert_eq!(json.len(), 3);
        assert!(serde_json::from_str::<Op>(r#"{"op":"melt"}"#).is_err());
        // Unknown fields are refused on every operation, the field-less ones included.
        for bad in [
            r#"{"op":"remove","factor":2}"#,
            r##"{"op":"extract","color":"#ffffff"}"##,
            r#"{"op":"scale","factor":2,"axis":[0,0,1]}"#,
        ] {
            assert!(serde_json::from_str::<Op>(bad).is_err(), "{bad} parsed");
        }
        assert_eq!(
            serde_json::from_str::<Op>(r#"{"op":"remove"}"#).unwrap(),
            Op::Remove {}
        );
        assert_eq!(
            serde_json::to_string(&Op::Remove {}).unwrap(),
            r#"{"op":"remove"}"#
        );
    }

    /// The British spellings are aliases, in JSON as on the command line: they read as the US
    /// form, and an edit is written back with the US names.
    #[test]
    fn british_spellings_read_as_the_us_ones() {
        let us = Op::Recolor {
            color: "#102030".into(),
            bands: 0.0,
        };
        for json in [
            r##"{"op":"recolor","color":"#102030"}"##,
            r##"{"op":"recolour","colour":"#102030"}"##,
            r##"{"op":"recolour","color":"#102030"}"##,
            r##"{"op":"recolor","colour":"#102030"}"##,
        ] {
            assert_eq!(serde_json::from_str::<Op>(json).unwrap(), us, "{json}");
        }
        assert_eq!("recolour=#102030".parse::<Op>().unwrap(), us);
        assert_eq!(
            serde_json::to_string(&us).unwrap(),
            r##"{"op":"recolor","color":"#102030","bands":0.0}"##
        );
        assert_eq!(
            serde_json::from_str::<Op>(r##"{"op":"tint","colour":"#102030","amount":0.5}"##)
                .unwrap(),
            Op::Tint {
                color: "#102030".into(),
                amount: 0.5
            }
        );
        // Both names at once are one field given twice: refused, not one of them dropped.
        assert!(serde_json::from_str::<Op>(
            r##"{"op":"recolor","color":"#102030","colour":"#ffffff"}"##
        )
        .is_err());
    }

    #[test]
    fn an_operation_whose_result_a_reader_refuses_names_itself() {
        let positions = [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]];
        let mask = [true, false];
        let apply = |ops: &[Op]| {
            let plan = Plan::new(&mask, ops, Some(&positions)).unwrap();
            // A Gaussian e¹ units across: scaled by 3e38 it is past f32's range.
            let (mut pos, mut s, mut r, mut o, mut sh) = (
                positions[0],
                [1.0; 3],
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                vec![0.0; 3],
            );
            plan.apply(&mut pos, &mut s, &mut r, &mut o, &mut sh)
        };
        let far = Op::Translate {
            offset: [3e38, 0.0, 0.0],
        };
        // One step is still finite; the second overflows to inf.
        assert_eq!(apply(std::slice::from_ref(&far)), Ok(()));
        let fault = apply(&[far.clone(), far]).unwrap_err();
        assert_eq!((fault.op, fault.op_name), (1, "translate"));
        assert!(fault.what.contains("position x = inf"), "{}", fault.what);
        let fault = apply(&[Op::Scale { factor: 3e38 }]).unwrap_err();
        assert_eq!(fault.op_name, "scale");
        assert!(fault.what.contains("exp() overflows"), "{}", fault.what);
        let message = fault.into_error(17).to_string();
        assert!(message.contains("operation 1 (scale)"), "{message}");
        assert!(message.contains("Gaussian 17"), "{message}");
        // An ordinary edit is untouched.
        assert_eq!(apply(&[Op::Scale { factor: 2.0 }]), Ok(()));
    }

    #[test]
    fn chained_operations_follow_the_moved_centroid() {
        // Two selected points at x = 0 and x = 2 (centroid 1), translated by +1, scaled by 2
        // about the moved centroid (2): they end at x = 0 and x = 4.
        let positions = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [9.0, 0.0, 0.0]];
        let mask = [true, true, false];
        let ops = [
            Op::Translate {
                offset: [1.0, 0.0, 0.0],
            },
            Op::Scale { factor: 2.0 },
        ];
        let plan = Plan::new(&mask, &ops, Some(&positions)).unwrap();
        assert_eq!(plan.edit, vec![true, true, false]);
        let mut got = Vec::new();
        for p in &positions[..2] {
            let (mut pos, mut s, mut r, mut o, mut sh) =
                (*p, [0.0; 3], [1.0, 0.0, 0.0, 0.0], 0.0, vec![0.0; 3]);
            plan.apply(&mut pos, &mut s, &mut r, &mut o, &mut sh)
                .unwrap();
            got.push(pos[0]);
            assert!((s[0] - 2f32.ln()).abs() < 1e-6);
        }
        assert_eq!(got, vec![0.0, 4.0]);
        // Remove then anything: nothing is edited, the selection is gone.
        let plan = Plan::new(
            &mask,
            &[Op::Remove {}, Op::Scale { factor: 2.0 }],
            Some(&positions),
        )
        .unwrap();
        assert_eq!(plan.keep, vec![false, false, true]);
        assert!(plan.edit.iter().all(|e| !e));
        assert!(matches!(
            Plan::new(&[false; 3], &[Op::Remove {}], Some(&positions)),
            Err(EditError::EmptySelection(_))
        ));
    }
}
