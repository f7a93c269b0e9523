//! The JSON form of a [`SelectionExpr`], read with its bounds applied while parsing: a
//! hostile body that nests 10 000 levels or lists a million leaves is refused at level
//! [`MAX_DEPTH`] or node [`MAX_NODES`], before the rest of it is read or built.
//!
//! Structure is checked here (one kind per object, known keys, each key once, mode and delta
//! only on a query, dilate only on a leaf); numbers by [`SelectionExpr::check`], so that the
//! server answers a malformed body with 400 and a meaningless number with 422, as it did for
//! the flat selection.

use std::cell::Cell;
use std::fmt;

use serde::de::{self, DeserializeSeed, MapAccess, SeqAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use serde_json::{json, Map, Value};

use crate::query::{SelectMode, DEFAULT_MULTI_DELTA};

use super::{QueryLeaf, SelectionExpr, MAX_DEPTH, MAX_NODES};

/// A query leaf's `mode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LeafMode {
    Top1,
    Multi,
}

/// The flat selection (the form the edit and export bodies had, and the CLI's and the GET
/// export's flags): exactly one of `text`, `embedding`, `clusters`, `indices`, `box`,
/// `sphere`; `mode`/`delta` for a text or an embedding; `dilate` grows it.
#[derive(Debug, Clone, Default)]
pub struct FlatSelection {
    pub text: Option<String>,
    pub embedding: Option<Vec<f32>>,
    pub clusters: Option<Vec<u16>>,
    pub indices: Option<Vec<u32>>,
    pub r#box: Option<BoxJson>,
    pub sphere: Option<SphereJson>,
    pub mode: Option<LeafMode>,
    pub delta: Option<f32>,
    pub dilate: Option<f32>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxJson {
    pub min: [f32; 3],
    pub max: [f32; 3],
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SphereJson {
    #[serde(alias = "center")]
    pub centre: [f32; 3],
    pub radius: f32,
}

const LEAVES: &str = "text, embedding, clusters, indices, box or sphere";
const KINDS: &str =
    "text, embedding, clusters, indices, box, sphere, union, intersection, difference, grow \
     or shrink";

impl FlatSelection {
    /// The leaf (grown by `dilate`), or why these fields make none.
    pub fn into_expr(self) -> Result<SelectionExpr, String> {
        let given = [
            self.text.is_some(),
            self.embedding.is_some(),
            self.clusters.is_some(),
            self.indices.is_some(),
            self.r#box.is_some(),
            self.sphere.is_some(),
        ];
        if given.iter().filter(|&&g| g).count() != 1 {
            return Err(format!("the selection needs exactly one of {LEAVES}"));
        }
        let query = self.text.is_some() || self.embedding.is_some();
        if !query && (self.mode.is_some() || self.delta.is_some()) {
            return Err("mode and delta apply to a text or embedding selection".into());
        }
        let mode = leaf_mode(self.mode, self.delta)?;
        let leaf = if let Some(t) = self.text {
            SelectionExpr::Query {
                query: QueryLeaf::Text(t),
                mode,
            }
        } else if let Some(e) = self.embedding {
            SelectionExpr::Query {
                query: QueryLeaf::Embedding(e),
                mode,
            }
        } else if let Some(c) = self.clusters {
            SelectionExpr::Clusters(c)
        } else if let Some(i) = self.indices {
            SelectionExpr::Indices(i)
        } else if let Some(b) = self.r#box {
            SelectionExpr::Box {
                min: b.min,
                max: b.max,
            }
        } else if let Some(s) = self.sphere {
            SelectionExpr::Sphere {
                centre: s.centre,
                radius: s.radius,
            }
        } else {
            return Err(format!("the selection needs exactly one of {LEAVES}"));
        };
        Ok(match self.dilate {
            Some(radius) => SelectionExpr::Grow {
                radius,
                of: Box::new(leaf),
            },
            None => leaf,
        })
    }
}

/// A leaf's mode: none (the caller's default), top1, or multi with δ (default
/// [`DEFAULT_MULTI_DELTA`]); δ without `"mode": "multi"` is refused, whatever the default.
fn leaf_mode(mode: Option<LeafMode>, delta: Option<f32>) -> Result<Option<SelectMode>, String> {
    if let Some(d) = delta {
        if !(d.is_finite() && d >= 0.0) {
            return Err(format!("delta must be a finite number ≥ 0, got {d}"));
        }
    }
    match (mode, delta) {
        (None, None) => Ok(None),
        (Some(LeafMode::Multi), d) => Ok(Some(SelectMode::Multi {
            delta: d.unwrap_or(DEFAULT_MULTI_DELTA),
        })),
        (Some(LeafMode::Top1), None) => Ok(Some(SelectMode::Top1)),
        (_, Some(_)) => Err("delta applies to mode=multi only".into()),
    }
}

/// Nodes parsed so far, shared by the whole expression.
struct Seed<'a> {
    nodes: &'a Cell<usize>,
    depth: usize,
}

impl<'a> Seed<'a> {
    fn child(&self) -> Seed<'a> {
        Seed {
            nodes: self.nodes,
            depth: self.depth + 1,
        }
    }
}

impl<'de> Deserialize<'de> for SelectionExpr {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let nodes = Cell::new(0);
        Seed {
            nodes: &nodes,
            depth: 1,
        }
        .deserialize(d)
    }
}

impl<'de> DeserializeSeed<'de> for Seed<'_> {
    type Value = SelectionExpr;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<SelectionExpr, D::Error> {
        d.deserialize_map(self)
    }
}

/// Field names, for serde's messages and the each-key-once check.
const FIELDS: &[&str] = &[
    "text",
    "embedding",
    "clusters",
    "indices",
    "box",
    "sphere",
    "mode",
    "delta",
    "dilate",
    "union",
    "intersection",
    "difference",
    "grow",
    "shrink",
];

enum Combined {
    Union(Vec<SelectionExpr>),
    Intersection(Vec<SelectionExpr>),
    Difference(Vec<SelectionExpr>),
    Grow(f32, SelectionExpr),
    Shrink(f32, SelectionExpr),
}

impl<'de> Visitor<'de> for Seed<'_> {
    type Value = SelectionExpr;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "a selection: an object with one of {KINDS}")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<SelectionExpr, A::Error> {
        if self.depth > MAX_DEPTH {
            return Err(de::Error::custom(format!(
                "the selection nests deeper than {MAX_DEPTH} levels"
            )));
        }
        let used = self.nodes.get() + 1;
        if used > MAX_NODES {
            return Err(de::Error::custom(format!(
                "the selection has more than {MAX_NODES} nodes"
            )));
        }
        self.nodes.set(used);
        let mut flat = FlatSelection::default();
        let mut combined: Vec<Combined> = Vec::new();
        let mut seen = [false; FIELDS.len()];
        while let Some(key) = map.next_key::<std::borrow::Cow<'de, str>>()? {
            let Some(k) = FIELDS.iter().position(|f| *f == key) else {
                return Err(de::Error::unknown_field(&key, FIELDS));
            };
            if std::mem::replace(&mut seen[k], true) {
                return Err(de::Error::duplicate_field(FIELDS[k]));
            }
            match FIELDS[k] {
                "text" => flat.text = Some(map.next_value()?),
                "embedding" => flat.embedding = Some(map.next_value()?),
                "clusters" => flat.clusters = Some(map.next_value()?),
                "indices" => flat.indices = Some(map.next_value()?),
                "box" => flat.r#box = Some(map.next_value()?),
                "sphere" => flat.sphere = Some(map.next_value()?),
                "mode" => flat.mode = Some(map.next_value()?),
                "delta" => flat.delta = Some(map.next_value()?),
                "dilate" => flat.dilate = Some(map.next_value()?),
                "union" => combined.push(Combined::Union(map.next_value_seed(List(self.child()))?)),
                "intersection" => combined.push(Combined::Intersection(
                    map.next_value_seed(List(self.child()))?,
                )),
                "difference" => combined.push(Combined::Difference(
                    map.next_value_seed(List(self.child()))?,
                )),
                "grow" => {
                    let (r, of) = map.next_value_seed(Radius(self.child()))?;
                    combined.push(Combined::Grow(r, of))
                }
                _ => {
                    let (r, of) = map.next_value_seed(Radius(self.child()))?;
                    combined.push(Combined::Shrink(r, of))
                }
            }
        }
        let leafy = seen[..9].iter().any(|&s| s);
        match (combined.pop(), combined.is_empty(), leafy) {
            (None, _, _) => flat.into_expr().map_err(de::Error::custom),
            (Some(c), true, false) => Ok(match c {
                Combined::Union(v) => SelectionExpr::Union(v),
                Combined::Intersection(v) => SelectionExpr::Intersection(v),
                Combined::Difference(v) => {
                    let [a, b]: [SelectionExpr; 2] = v.try_into().map_err(|v: Vec<_>| {
                        de::Error::custom(format!(
                            "difference takes two selections [a, b] (a minus b), got {}",
                            v.len()
                        ))
                    })?;
                    SelectionExpr::Difference(Box::new(a), Box::new(b))
                }
                Combined::Grow(radius, of) => SelectionExpr::Grow {
                    radius,
                    of: Box::new(of),
                },
                Combined::Shrink(radius, of) => SelectionExpr::Shrink {
                    radius,
                    of: Box::new(of),
                },
            }),
            (Some(_), _, true) if seen[8] && !seen[..6].iter().any(|&s| s) => {
                Err(de::Error::custom(
                    "dilate applies to a leaf; wrap a combination in {\"grow\": {\"radius\", \"of\"}}",
                ))
            }
            _ => Err(de::Error::custom(format!(
                "the selection needs exactly one of {KINDS}"
            ))),
        }
    }
}

/// A combinator's list of selections.
struct List<'a>(Seed<'a>);

impl<'de> DeserializeSeed<'de> for List<'_> {
    type Value = Vec<SelectionExpr>;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for List<'_> {
    type Value = Vec<SelectionExpr>;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a list of selections")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
        let mut out = Vec::new();
        // Each element counts against the shared node bound, so the list cannot outgrow it.
        while let Some(e) = seq.next_element_seed(Seed {
            nodes: self.0.nodes,
            depth: self.0.depth,
        })? {
            out.push(e);
        }
        Ok(out)
    }
}

/// A grow's or shrink's `{"radius": r, "of": selection}`.
struct Radius<'a>(Seed<'a>);

impl<'de> DeserializeSeed<'de> for Radius<'_> {
    type Value = (f32, SelectionExpr);
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de> Visitor<'de> for Radius<'_> {
    type Value = (f32, SelectionExpr);
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("{\"radius\": number, \"of\": selection}")
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
        let (mut radius, mut of) = (None, None);
        while let Some(key) = map.next_key::<std::borrow::Cow<'de, str>>()? {
            match &*key {
                "radius" if radius.is_none() => radius = Some(map.next_value::<f32>()?),
                "of" if of.is_none() => {
                    of = Some(map.next_value_seed(Seed {
                        nodes: self.0.nodes,
                        depth: self.0.depth,
                    })?)
                }
                "radius" | "of" => {
                    return Err(de::Error::duplicate_field(if &*key == "of" {
                        "of"
                    } else {
                        "radius"
                    }))
                }
                other => return Err(de::Error::unknown_field(other, &["radius", "of"])),
            }
        }
        Ok((
            radius.ok_or_else(|| de::Error::missing_field("radius"))?,
            of.ok_or_else(|| de::Error::missing_field("of"))?,
        ))
    }
}

/// An f32 as JSON in its own shortest form (0.01, not the f64 0.009999999776482582), as a
/// field of type f32 serializes.
fn num(v: f32) -> Value {
    v.to_string()
        .parse::<f64>()
        .ok()
        .and_then(serde_json::Number::from_f64)
        .map_or(Value::Null, Value::Number)
}

fn nums(v: &[f32]) -> Value {
    Value::Array(v.iter().map(|&x| num(x)).collect())
}

fn mode_json(out: &mut Map<String, Value>, mode: &Option<SelectMode>) {
    match mode {
        None => {}
        Some(SelectMode::Top1) => {
            out.insert("mode".into(), json!("top1"));
        }
        Some(SelectMode::Multi { delta }) => {
            out.insert("mode".into(), json!("multi"));
            out.insert("delta".into(), num(*delta));
        }
    }
}

impl SelectionExpr {
    /// The JSON form. `compact` writes an index leaf as `{"indices_count": n}` (the distinct
    /// indices it names) instead of its list, as a kept edit's record holds it. A grow of a
    /// leaf is written as the leaf with `dilate`, the flat form's spelling, so a flat
    /// selection reads back as it was given.
    pub fn to_json(&self, compact: bool) -> Value {
        let mut out = Map::new();
        match self {
            SelectionExpr::Query { query, mode } => {
                match query {
                    QueryLeaf::Text(t) => out.insert("text".into(), json!(t)),
                    QueryLeaf::Embedding(e) => out.insert("embedding".into(), nums(e)),
                };
                mode_json(&mut out, mode);
            }
            SelectionExpr::Clusters(c) => {
                out.insert("clusters".into(), json!(c));
            }
            SelectionExpr::Indices(i) if compact => {
                let mut i = i.clone();
                i.sort_unstable();
                i.dedup();
                out.insert("indices_count".into(), json!(i.len()));
            }
            SelectionExpr::Indices(i) => {
                out.insert("indices".into(), json!(i));
            }
            SelectionExpr::Box { min, max } => {
                out.insert("box".into(), json!({"min": nums(min), "max": nums(max)}));
            }
            SelectionExpr::Sphere { centre, radius } => {
                out.insert(
                    "sphere".into(),
                    json!({"centre": nums(centre), "radius": num(*radius)}),
                );
            }
            SelectionExpr::Union(v) | SelectionExpr::Intersection(v) => {
                let name = match self {
                    SelectionExpr::Union(_) => "union",
                    _ => "intersection",
                };
                out.insert(
                    name.into(),
                    Value::Array(v.iter().map(|e| e.to_json(compact)).collect()),
                );
            }
            SelectionExpr::Difference(a, b) => {
                out.insert(
                    "difference".into(),
                    json!([a.to_json(compact), b.to_json(compact)]),
                );
            }
            SelectionExpr::Grow { radius, of } if of.is_leaf() => {
                let mut leaf = of.to_json(compact);
                if let Some(o) = leaf.as_object_mut() {
                    o.insert("dilate".into(), num(*radius));
                }
                return leaf;
            }
            SelectionExpr::Grow { radius, of } | SelectionExpr::Shrink { radius, of } => {
                let name = match self {
                    SelectionExpr::Grow { .. } => "grow",
                    _ => "shrink",
                };
                out.insert(
                    name.into(),
                    json!({"radius": num(*radius), "of": of.to_json(compact)}),
                );
            }
        }
        Value::Object(out)
    }

    fn is_leaf(&self) -> bool {
        matches!(
            self,
            SelectionExpr::Query { .. }
                | SelectionExpr::Clusters(_)
                | SelectionExpr::Indices(_)
                | SelectionExpr::Box { .. }
                | SelectionExpr::Sphere { .. }
        )
    }
}

impl Serialize for SelectionExpr {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.to_json(false).serialize(s)
    }
}
