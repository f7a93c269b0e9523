//! LERF-OVS ground truth: labelme-style polygon files, rasterised the way the reference
//! evaluation rasterises them.
//!
//! One file per evaluation frame, `label/<scene>/frame_XXXXX.json`:
//!
//! ```json
//! {"info": {"name": "frame_00053.jpg", "width": 986, "height": 728},
//!  "objects": [{"category": "old camera", "bbox": [..], "segmentation": [[x, y], [x, y], ..]}]}
//! ```
//!
//! The evaluation scripts (LangSplat, OpenGaussian, ...) build each query's GT mask with
//! `cv2.fillPoly(mask, [np.array(poly, dtype=np.int32)], 1)` and OR the objects of one category
//! together. IoUs are sensitive to boundary pixels on small objects, so [`fill_poly`] reproduces
//! that call pixel for pixel (integer-truncated vertices, 8-connected edges drawn, even-odd
//! interior in 16.16 fixed point, the same clipping) instead of using a generic polygon fill.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde_json::Value;

use lightsplat_core::scene::image_stem;

/// Largest accepted image side. Masks are allocated from the file's `width`/`height`, so this
/// bounds what a hostile or corrupt file can make us allocate per category.
pub const MAX_SIDE: u32 = 16384;

/// Cap on `categories × width × height` of one file (bytes of mask memory), for the same reason:
/// real frames have a few dozen categories at about a megapixel, far below this.
pub const MAX_MASK_BYTES: usize = 1 << 30;

#[derive(Debug, thiserror::Error)]
pub enum LabelError {
    #[error("{}: cannot read: {source}", .path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: not JSON{hint}: {source}", .path.display())]
    Json {
        path: PathBuf,
        /// Extra explanation for known non-JSON output (e.g. Python's `NaN`); may be empty.
        hint: &'static str,
        source: serde_json::Error,
    },
    #[error("{}: {message}", .path.display())]
    Invalid { path: PathBuf, message: String },
    #[error("{}: no *.json label files", .dir.display())]
    EmptyDir { dir: PathBuf },
    #[error("{}: frame name {name:?} is in both {first:?} and {second:?}", .dir.display())]
    DuplicateFrame {
        dir: PathBuf,
        name: String,
        first: String,
        second: String,
    },
}

/// One evaluation frame's GT.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelFrame {
    /// Image stem (`frame_00053.jpg` -> `frame_00053`), the join key with cameras and renders.
    pub name: String,
    pub width: u32,
    pub height: u32,
    /// Category -> `height × width` row-major mask, all polygons of that category OR-ed. A
    /// category whose objects have empty segmentations still appears, with an all-false mask, so
    /// the query is still evaluated (and scores 1.0 only for an empty prediction).
    pub categories: BTreeMap<String, Vec<bool>>,
}

/// Parses one label file's text; `path` only names the file in errors.
pub fn parse_label(path: &Path, json: &str) -> Result<LabelFrame, LabelError> {
    let invalid = |message: String| LabelError::Invalid {
        path: path.to_path_buf(),
        message,
    };
    let root: Value = serde_json::from_str(json).map_err(|source| LabelError::Json {
        path: path.to_path_buf(),
        // Python's json.dump writes these for non-finite floats; say so instead of leaving the
        // reader to puzzle over "expected value at column N".
        hint: if json.contains("NaN") || json.contains("Infinity") {
            " (NaN/Infinity are not valid JSON numbers)"
        } else {
            ""
        },
        source,
    })?;

    let info = root
        .get("info")
        .ok_or_else(|| invalid("missing \"info\"".into()))?;
    let name = match info.get("name") {
        Some(Value::String(s)) => s,
        Some(other) => {
            return Err(invalid(format!(
                "info.name is not a string: {}",
                brief(other)
            )))
        }
        None => return Err(invalid("missing info.name".into())),
    };
    let width = side(info, "width").map_err(&invalid)?;
    let height = side(info, "height").map_err(&invalid)?;
    let (w, h) = (width as usize, height as usize);

    let objects = match root.get("objects") {
        Some(Value::Array(a)) => a,
        Some(other) => {
            return Err(invalid(format!(
                "\"objects\" is not a list: {}",
                brief(other)
            )))
        }
        None => return Err(invalid("missing \"objects\"".into())),
    };

    let mut categories: BTreeMap<String, Vec<bool>> = BTreeMap::new();
    for (i, obj) in objects.iter().enumerate() {
        let category = match obj.get("category") {
            Some(Value::String(s)) => s,
            Some(other) => {
                return Err(invalid(format!(
                    "objects[{i}].category is not a string: {}",
                    brief(other)
                )))
            }
            None => return Err(invalid(format!("objects[{i}]: missing \"category\""))),
        };
        let seg = obj.get("segmentation").ok_or_else(|| {
            invalid(format!(
                "objects[{i}] ({category:?}): missing \"segmentation\""
            ))
        })?;
        let polygons = parse_segmentation(seg)
            .map_err(|m| invalid(format!("objects[{i}] ({category:?}): segmentation: {m}")))?;
        if !categories.contains_key(category.as_str()) {
            let bytes = (categories.len() + 1).saturating_mul(w * h);
            if bytes > MAX_MASK_BYTES {
                return Err(invalid(format!(
                    "{} categories of {width}x{height} masks exceed the {MAX_MASK_BYTES}-byte limit",
                    categories.len() + 1
                )));
            }
            categories.insert(category.clone(), vec![false; w * h]);
        }
        if let Some(mask) = categories.get_mut(category.as_str()) {
            // fillPoly only ever sets pixels, so drawing every polygon into the same mask is
            // exactly the reference's per-object masks OR-ed together.
            for poly in &polygons {
                fill_poly(mask, w, h, poly);
            }
        }
    }

    Ok(LabelFrame {
        name: image_stem(name),
        width,
        height,
        categories,
    })
}

/// Reads and parses one label file.
pub fn read_label_file(path: &Path) -> Result<LabelFrame, LabelError> {
    let text = std::fs::read_to_string(path).map_err(|source| LabelError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_label(path, &text)
}

/// Every `*.json` in `dir` (not recursive), sorted by file name. No label file at all is an error:
/// an empty scene would otherwise evaluate to an empty (and misleadingly clean) table.
pub fn read_label_dir(dir: &Path) -> Result<Vec<LabelFrame>, LabelError> {
    let io = |source| LabelError::Io {
        path: dir.to_path_buf(),
        source,
    };
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let path = entry.map_err(io)?.path();
        let is_json = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"));
        if is_json && path.is_file() {
            files.push(path);
        }
    }
    if files.is_empty() {
        return Err(LabelError::EmptyDir {
            dir: dir.to_path_buf(),
        });
    }
    files.sort();
    let frames = files
        .par_iter()
        .map(|p| read_label_file(p))
        .collect::<Result<Vec<_>, _>>()?;

    // Two files claiming one frame would count its queries twice; refuse rather than guess.
    let mut seen: BTreeMap<&str, &Path> = BTreeMap::new();
    for (frame, file) in frames.iter().zip(&files) {
        if let Some(first) = seen.insert(&frame.name, file) {
            return Err(LabelError::DuplicateFrame {
                dir: dir.to_path_buf(),
                name: frame.name.clone(),
                first: file_name(first),
                second: file_name(file),
            });
        }
    }
    Ok(frames)
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| p.display().to_string())
}

/// Short rendering of a JSON value for error messages; a hostile file must not make the message
/// itself huge.
fn brief(v: &Value) -> String {
    let s = v.to_string();
    if s.chars().count() > 60 {
        let cut: String = s.chars().take(57).collect();
        format!("{cut}...")
    } else {
        s
    }
}

fn side(info: &Value, key: &str) -> Result<u32, String> {
    let v = info.get(key).ok_or_else(|| format!("missing info.{key}"))?;
    // labelme writes integers; an integral float (986.0) from another writer means the same.
    let n = v
        .as_f64()
        .filter(|f| f.fract() == 0.0)
        .ok_or_else(|| format!("info.{key} is not an integer: {}", brief(v)))?;
    if !(n > 0.0 && n <= MAX_SIDE as f64) {
        return Err(format!("info.{key} = {n} is outside 1..={MAX_SIDE}"));
    }
    Ok(n as u32)
}

/// Accepts one polygon `[[x, y], ...]` or a list of polygons `[[[x, y], ...], ...]`; which one is
/// decided by the depth of the first element. Empty means nothing to draw.
fn parse_segmentation(seg: &Value) -> Result<Vec<Vec<[i32; 2]>>, String> {
    let items = seg
        .as_array()
        .ok_or_else(|| format!("not a list: {}", brief(seg)))?;
    let nested = matches!(
        items.first(),
        Some(Value::Array(inner)) if matches!(inner.first(), Some(Value::Array(_)))
    );
    if !nested {
        return Ok(vec![parse_polygon(items, None)?]);
    }
    items
        .iter()
        .enumerate()
        .map(|(k, poly)| match poly {
            Value::Array(points) => parse_polygon(points, Some(k)),
            other => Err(format!("polygon {k} is not a list: {}", brief(other))),
        })
        .collect()
}

fn parse_polygon(points: &[Value], which: Option<usize>) -> Result<Vec<[i32; 2]>, String> {
    let at = |j: usize| match which {
        Some(k) => format!("polygon {k} point {j}"),
        None => format!("point {j}"),
    };
    points
        .iter()
        .enumerate()
        .map(|(j, p)| {
            let xy = match p.as_array().map(Vec::as_slice) {
                Some([x, y]) => [x, y],
                _ => return Err(format!("{} is not two numbers: {}", at(j), brief(p))),
            };
            let mut out = [0i32; 2];
            for (o, v) in out.iter_mut().zip(xy) {
                let f = v
                    .as_f64()
                    .ok_or_else(|| format!("{} is not two numbers: {}", at(j), brief(p)))?;
                if !f.is_finite() {
                    return Err(format!("{} has a non-finite coordinate", at(j)));
                }
                // np.array(poly, dtype=np.int32) truncates toward zero; values outside int32 have
                // no defined result there, so they are a defect here.
                let t = f.trunc();
                if t < i32::MIN as f64 || t > i32::MAX as f64 {
                    return Err(format!("{} coordinate {f} is outside int32", at(j)));
                }
                *o = t as i32;
            }
            Ok(out)
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// cv2.fillPoly(mask, [pts], 1) with the defaults (8-connected lines, shift 0), rebuilt from its
// observable behaviour: every edge is drawn as an 8-connected line, then the interior is filled
// row by row between pairs of edge crossings (even-odd) computed in 16.16 fixed point.
// ---------------------------------------------------------------------------------------------

const XY_SHIFT: u32 = 16;
const XY_ONE: i128 = 1 << XY_SHIFT;

/// An edge as the scanline fill sees it: active for rows `y0 <= y < y1` (half-open, so a vertex
/// shared by two edges is counted once), crossing x = `x + (y - y0) * dx` in 16.16 fixed point.
struct Edge {
    y0: i64,
    y1: i64,
    x: i128,
    dx: i128,
}

/// Fills one polygon into a `height × width` row-major mask exactly as
/// `cv2.fillPoly(mask, [np.array(points, np.int32)], 1)` does: boundary pixels included, parts
/// outside the image clipped, fewer than 3 points still drawing their point or segment. Pixels
/// are only ever set. A mask shorter than `width × height` gets the writes that fit (no panic).
pub fn fill_poly(mask: &mut [bool], width: usize, height: usize, points: &[[i32; 2]]) {
    let Some(&last) = points.last() else {
        return;
    };
    let (w, h) = (width as i64, height as i64);
    let mut edges = Vec::with_capacity(points.len());
    let mut p0 = (last[0] as i64, last[1] as i64);
    for p in points {
        let p1 = (p[0] as i64, p[1] as i64);
        draw_line(mask, w, h, p0, p1);

        // The fill's edge runs between the endpoints clipped to the image (in x, rounded to
        // integers by the clipper), over the unclipped row range. Reproducing that, rather than
        // intersecting exactly, keeps the pixels along clipped edges identical to the reference.
        let (mut t0, mut t1) = (p0, p1);
        let (mut c0y, mut c1y) = (p0.1, p1.1);
        if !inside(w, h, t0) || !inside(w, h, t1) {
            clip_line(w, h, &mut t0, &mut t1);
            if t0.1 != t1.1 {
                c0y = t0.1;
                c1y = t1.1;
            }
        }
        let c0x = (t0.0 as i128) << XY_SHIFT;
        let c1x = (t1.0 as i128) << XY_SHIFT;
        // Horizontal edges never cross a row's sample points; their pixels come from the line.
        if p0.1 != p1.1 && c1y != c0y {
            // Integer division truncating toward zero, as the reference's int64 arithmetic.
            let dx = (c1x - c0x) / (c1y - c0y) as i128;
            edges.push(if p0.1 < p1.1 {
                Edge {
                    y0: p0.1,
                    y1: p1.1,
                    x: c0x + (p0.1 - c0y) as i128 * dx,
                    dx,
                }
            } else {
                Edge {
                    y0: p1.1,
                    y1: p0.1,
                    x: c1x + (p1.1 - c1y) as i128 * dx,
                    dx,
                }
            });
        }
        p0 = p1;
    }
    fill_edges(mask, w, h, edges);
}

fn inside(w: i64, h: i64, p: (i64, i64)) -> bool {
    (0..w).contains(&p.0) && (0..h).contains(&p.1)
}

fn set(mask: &mut [bool], w: i64, h: i64, x: i64, y: i64) {
    if inside(w, h, (x, y)) {
        if let Some(px) = mask.get_mut((y * w + x) as usize) {
            *px = true;
        }
    }
}

/// Even-odd scanline fill over the rows inside the image. On each row the active edges' crossings
/// are sorted and taken in pairs; a pair fills `ceil(left) ..= floor(right)`, i.e. the pixel
/// centres (integer coordinates) between the two crossings.
fn fill_edges(mask: &mut [bool], w: i64, h: i64, mut edges: Vec<Edge>) {
    if edges.len() < 2 {
        return;
    }
    edges.sort_by_key(|e| e.y0);
    let y_start = edges[0].y0.max(0);
    let y_end = edges.iter().map(|e| e.y1).max().unwrap_or(0).min(h);
    let mut next = 0;
    let mut active: Vec<usize> = Vec::new();
    let mut xs: Vec<i128> = Vec::new();
    for y in y_start..y_end {
        while next < edges.len() && edges[next].y0 <= y {
            active.push(next);
            next += 1;
        }
        active.retain(|&i| edges[i].y1 > y);
        xs.clear();
        xs.extend(active.iter().map(|&i| {
            let e = &edges[i];
            e.x + (y - e.y0) as i128 * e.dx
        }));
        xs.sort_unstable();
        for pair in xs.chunks_exact(2) {
            let x1 = (pair[0] + XY_ONE - 1) >> XY_SHIFT;
            let x2 = pair[1] >> XY_SHIFT;
            if x1 < w as i128 && x2 >= 0 {
                let x1 = x1.max(0) as i64;
                let x2 = x2.min(w as i128 - 1) as i64;
                let row = (y * w) as usize;
                if let Some(span) = mask.get_mut(row + x1 as usize..=row + x2 as usize) {
                    span.fill(true);
                } else {
                    // Short mask: fall back to the bounds-checked writes.
                    for x in x1..=x2 {
                        set(mask, w, h, x, y);
                    }
                }
            }
        }
    }
}

/// An 8-connected line between integer points, endpoints included, walked from the left endpoint
/// (which decides the ties, as in the reference's line iterator), clipped to the image.
fn draw_line(mask: &mut [bool], w: i64, h: i64, mut a: (i64, i64), mut b: (i64, i64)) {
    if (!inside(w, h, a) || !inside(w, h, b)) && !clip_line(w, h, &mut a, &mut b) {
        return;
    }
    if b.0 < a.0 {
        std::mem::swap(&mut a, &mut b);
    }
    let mut dx = b.0 - a.0;
    let mut dy = b.1 - a.1;
    let sy = if dy < 0 { -1 } else { 1 };
    dy = dy.abs();
    let vertical = dy > dx;
    if vertical {
        std::mem::swap(&mut dx, &mut dy);
    }
    // Bresenham on the major axis: always one step along it; a step along the minor axis when the
    // error term (checked before it is updated) is negative.
    let mut err = dx - 2 * dy;
    let (mut x, mut y) = a;
    for _ in 0..=dx {
        set(mask, w, h, x, y);
        let minor = err < 0;
        err += -2 * dy + if minor { 2 * dx } else { 0 };
        if vertical {
            y += sy;
            if minor {
                x += 1;
            }
        } else {
            x += 1;
            if minor {
                y += sy;
            }
        }
    }
}

/// Cohen-Sutherland-style clip of a segment to `[0, w-1] × [0, h-1]`, in the reference's order
/// (rows first, then columns) and with its truncating integer intersections, since both the drawn
/// line and the fill's clipped edges depend on exactly where these land. Returns whether anything
/// is left to draw.
fn clip_line(w: i64, h: i64, p1: &mut (i64, i64), p2: &mut (i64, i64)) -> bool {
    if w <= 0 || h <= 0 {
        return false;
    }
    let (right, bottom) = (w - 1, h - 1);
    let code = |p: (i64, i64)| {
        (p.0 < 0) as u8
            | ((p.0 > right) as u8) << 1
            | ((p.1 < 0) as u8) << 2
            | ((p.1 > bottom) as u8) << 3
    };
    let x_code = |x: i64| (x < 0) as u8 | ((x > right) as u8) << 1;
    // (a - from) * (to_other - from_other) / (to - from), in f64 then truncated, as the reference.
    let lerp =
        |num: i64, span: i64, den: i64| -> i64 { (num as f64 * span as f64 / den as f64) as i64 };
    let (mut c1, mut c2) = (code(*p1), code(*p2));
    if c1 & c2 == 0 && c1 | c2 != 0 {
        if c1 & 12 != 0 {
            let a = if c1 < 8 { 0 } else { bottom };
            p1.0 =
                p1.0.saturating_add(lerp(a - p1.1, p2.0 - p1.0, p2.1 - p1.1));
            p1.1 = a;
            c1 = x_code(p1.0);
        }
        if c2 & 12 != 0 {
            let a = if c2 < 8 { 0 } else { bottom };
            p2.0 =
                p2.0.saturating_add(lerp(a - p2.1, p2.0 - p1.0, p2.1 - p1.1));
            p2.1 = a;
            c2 = x_code(p2.0);
        }
        if c1 & c2 == 0 && c1 | c2 != 0 {
            if c1 != 0 {
                let a = if c1 == 1 { 0 } else { right };
                p1.1 =
                    p1.1.saturating_add(lerp(a - p1.0, p2.1 - p1.1, p2.0 - p1.0));
                p1.0 = a;
                c1 = 0;
            }
            if c2 != 0 {
                let a = if c2 == 1 { 0 } else { right };
                p2.1 =
                    p2.1.saturating_add(lerp(a - p2.0, p2.1 - p1.1, p2.0 - p1.0));
                p2.0 = a;
                c2 = 0;
            }
        }
    }
    c1 | c2 == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: u32 = 10;
    const H: u32 = 8;

    fn label(objects: &str) -> String {
        format!(
            r#"{{"info": {{"name": "frame_00053.jpg", "width": {W}, "height": {H}}},
               "objects": [{objects}]}}"#
        )
    }

    fn parse(json: &str) -> Result<LabelFrame, LabelError> {
        parse_label(Path::new("label/scene/frame_00053.json"), json)
    }

    fn obj(category: &str, seg: &str) -> String {
        format!(r#"{{"category": "{category}", "bbox": [0, 0, 1, 1], "segmentation": {seg}}}"#)
    }

    /// Mask from ASCII art: one line per row, '#' set, '.' clear.
    fn art(rows: &[&str]) -> Vec<bool> {
        rows.iter()
            .flat_map(|r| r.chars().map(|c| c == '#'))
            .collect()
    }

    fn block(x0: usize, x1: usize, y0: usize, y1: usize) -> Vec<bool> {
        let mut m = vec![false; (W * H) as usize];
        for y in y0..=y1 {
            for x in x0..=x1 {
                m[y * W as usize + x] = true;
            }
        }
        m
    }

    fn raster(w: usize, h: usize, pts: &[[i32; 2]]) -> Vec<bool> {
        let mut m = vec![false; w * h];
        fill_poly(&mut m, w, h, pts);
        m
    }

    #[test]
    fn rectangle_includes_its_boundary() {
        let f = parse(&label(&obj("box", "[[2, 1], [6, 1], [6, 4], [2, 4]]"))).unwrap();
        assert_eq!(f.name, "frame_00053");
        assert_eq!((f.width, f.height), (W, H));
        let m = &f.categories["box"];
        assert_eq!(m.len(), 80);
        assert_eq!(m.iter().filter(|&&b| b).count(), 20);
        assert_eq!(m, &block(2, 6, 1, 4));
    }

    #[test]
    fn triangle_by_hand() {
        // Edge (5,0)-(0,2): x = 5 - 2.5 y. Row 0: x 0..=5. Row 1: interior x <= 2.5 -> 0..=2,
        // plus the drawn edge's pixel (3,1) (exact y at x = 3 is 0.8, rounds to row 1). Row 2:
        // the edge's pixels (0,2) and (1,2) (y = 1.6 at x = 1). Confirmed against cv2.fillPoly.
        let m = raster(10, 8, &[[0, 0], [5, 0], [0, 2]]);
        let want = art(&[
            "######....",
            "####......",
            "##........",
            "..........",
            "..........",
            "..........",
            "..........",
            "..........",
        ]);
        assert_eq!(m, want);
    }

    #[test]
    fn same_category_is_ored_and_categories_stay_apart() {
        let objects = [
            obj("cup", "[[0, 0], [1, 0], [1, 1], [0, 1]]"),
            obj("cup", "[[5, 5], [6, 5], [6, 6], [5, 6]]"),
            obj("plate", "[[8, 0], [9, 0], [9, 1], [8, 1]]"),
        ]
        .join(",");
        let f = parse(&label(&objects)).unwrap();
        assert_eq!(f.categories.len(), 2);
        let cup: Vec<bool> = block(0, 1, 0, 1)
            .iter()
            .zip(block(5, 6, 5, 6))
            .map(|(a, b)| *a || b)
            .collect();
        assert_eq!(f.categories["cup"], cup);
        assert_eq!(f.categories["plate"], block(8, 9, 0, 1));
    }

    #[test]
    fn list_of_polygons_variant() {
        let seg = "[[[0, 0], [1, 0], [1, 1], [0, 1]], [[5, 5], [6, 5], [6, 6], [5, 6]]]";
        let a = parse(&label(&obj("cup", seg))).unwrap();
        let objects = [
            obj("cup", "[[0, 0], [1, 0], [1, 1], [0, 1]]"),
            obj("cup", "[[5, 5], [6, 5], [6, 6], [5, 6]]"),
        ]
        .join(",");
        let b = parse(&label(&objects)).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.categories["cup"].iter().filter(|&&v| v).count(), 8);
    }

    #[test]
    fn float_vertices_truncate() {
        // Truncation toward zero: 2.9 -> 2, 6.99 -> 6, 4.9 -> 4, and -0.9 -> 0 (not -1).
        let seg = "[[2.9, 1.7], [6.99, 1.2], [6.5, 4.9], [2.1, 4.0]]";
        let f = parse(&label(&obj("box", seg))).unwrap();
        assert_eq!(f.categories["box"], block(2, 6, 1, 4));
        let seg = "[[-0.9, -0.5], [3.5, -0.2], [3.7, 2.2], [-0.1, 2.9]]";
        let f = parse(&label(&obj("box", seg))).unwrap();
        assert_eq!(f.categories["box"], block(0, 3, 0, 2));
    }

    #[test]
    fn clipped_to_the_image() {
        let f = parse(&label(&obj("big", "[[-3, -2], [4, -2], [4, 3], [-3, 3]]"))).unwrap();
        assert_eq!(f.categories["big"], block(0, 4, 0, 3));
        let f = parse(&label(&obj(
            "all",
            "[[-5, -5], [50, -5], [50, 50], [-5, 50]]",
        )))
        .unwrap();
        assert!(f.categories["all"].iter().all(|&b| b));
        let f = parse(&label(&obj("off", "[[20, 20], [30, 20], [30, 30]]"))).unwrap();
        assert!(f.categories["off"].iter().all(|&b| !b));
    }

    #[test]
    fn degenerate_polygons_draw_points_and_lines() {
        let m = raster(10, 8, &[[3, 3]]);
        assert_eq!(m.iter().filter(|&&b| b).count(), 1);
        assert!(m[3 * 10 + 3]);
        // Two points: the 8-connected segment (1,1)-(7,5), as cv2.fillPoly draws it.
        let m = raster(10, 8, &[[1, 1], [7, 5]]);
        let want = art(&[
            "..........",
            ".#........",
            "..##......",
            "....#.....",
            ".....##...",
            ".......#..",
            "..........",
            "..........",
        ]);
        assert_eq!(m, want);
        // Empty segmentation: the category exists with an empty mask.
        let f = parse(&label(&obj("ghost", "[]"))).unwrap();
        assert!(f.categories["ghost"].iter().all(|&b| !b));
    }

    #[test]
    fn matches_cv2_on_harder_shapes() {
        // Expected masks produced by cv2.fillPoly (OpenCV 5.1, default args) on a 12x9 image.
        // Concave arrow with slanted edges:
        let m = raster(12, 9, &[[1, 1], [10, 2], [6, 4], [11, 8], [2, 7], [4, 4]]);
        let want = art(&[
            "............",
            ".#####......",
            "..#########.",
            "...#######..",
            "....####....",
            "...#####....",
            "...#######..",
            "..#########.",
            ".......#####",
        ]);
        assert_eq!(m, want, "concave");
        // Self-intersecting bow tie (even-odd) crossing the left and bottom borders:
        let m = raster(12, 9, &[[-4, 1], [9, 11], [9, 0], [-2, 10]]);
        let want = art(&[
            ".........#..",
            "........##..",
            ".......###..",
            "#.....####..",
            "##..######..",
            "##########..",
            "###.######..",
            "##...#####..",
            "#.....####..",
        ]);
        assert_eq!(m, want, "bow tie");
    }

    #[test]
    fn extra_keys_ignored() {
        let json = r#"{"version": "4.5.6", "flags": {},
            "info": {"name": "images/frame_00001.png", "width": 10, "height": 8, "depth": 3},
            "objects": [{"category": "a", "id": 7, "bbox": [0, 0, 1, 1], "area": 4,
                         "segmentation": [[0, 0], [1, 0], [1, 1]], "iscrowd": 0}],
            "imagePath": "x.png"}"#;
        let f = parse(json).unwrap();
        assert_eq!(f.name, "frame_00001");
        assert!(f.categories.contains_key("a"));
    }

    fn err_text(json: &str) -> String {
        match parse(json) {
            Ok(_) => panic!("accepted malformed input: {json}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn malformed_inputs_are_errors() {
        let e = err_text("{not json");
        assert!(
            e.contains("frame_00053.json") && e.contains("not JSON"),
            "{e}"
        );
        let e = err_text(&label(&obj("a", "[[0, NaN], [1, 1], [2, 0]]")));
        assert!(e.contains("NaN"), "{e}");
        let e = err_text(r#"{"objects": []}"#);
        assert!(e.contains("missing \"info\""), "{e}");
        let e = err_text(r#"{"info": {"name": "a.jpg", "height": 8}, "objects": []}"#);
        assert!(e.contains("missing info.width"), "{e}");
        let e = err_text(r#"{"info": {"name": "a.jpg", "width": 8}, "objects": []}"#);
        assert!(e.contains("missing info.height"), "{e}");
        let e = err_text(r#"{"info": {"width": 8, "height": 8}, "objects": []}"#);
        assert!(e.contains("info.name"), "{e}");
        for bad in ["0", "-3", "16385", "1e9", "7.5", "\"8\""] {
            let json = format!(
                r#"{{"info": {{"name": "a.jpg", "width": {bad}, "height": 8}}, "objects": []}}"#
            );
            let e = err_text(&json);
            assert!(e.contains("info.width"), "{bad}: {e}");
        }
        let e = err_text(r#"{"info": {"name": "a.jpg", "width": 8, "height": 8}}"#);
        assert!(e.contains("objects"), "{e}");
        let e = err_text(&label(&obj("a", "[[0, 0], [1, 1, 2], [2, 0]]")));
        assert!(e.contains("point 1 is not two numbers"), "{e}");
        let e = err_text(&label(&obj("a", "[[0, 0], [1, \"y\"], [2, 0]]")));
        assert!(e.contains("point 1 is not two numbers"), "{e}");
        let e = err_text(&label(&obj("a", "[[0, 0], 5, [2, 0]]")));
        assert!(e.contains("point 1 is not two numbers"), "{e}");
        let e = err_text(&label(&obj("a", "[[[0, 0], [1, 1]], [[2, 0], [3]]]")));
        assert!(e.contains("polygon 1 point 1"), "{e}");
        let e = err_text(&label(&obj("a", "[[0, 0], [1e12, 1], [2, 0]]")));
        assert!(e.contains("int32"), "{e}");
        let e = err_text(&label(&obj("a", "{\"x\": 1}")));
        assert!(e.contains("segmentation: not a list"), "{e}");
        let e = err_text(&label(r#"{"segmentation": [[0, 0]]}"#));
        assert!(e.contains("category"), "{e}");
        let e = err_text(&label(r#"{"category": "a"}"#));
        assert!(e.contains("missing \"segmentation\""), "{e}");
    }

    #[test]
    fn mask_memory_is_bounded() {
        // 16384 x 16384 is 256 MiB per category; the fifth category crosses the 1 GiB cap.
        let objects: Vec<String> = (0..5).map(|i| obj(&format!("c{i}"), "[]")).collect();
        let json = format!(
            r#"{{"info": {{"name": "a.jpg", "width": 16384, "height": 16384}},
                "objects": [{}]}}"#,
            objects.join(",")
        );
        let e = err_text(&json);
        assert!(e.contains("limit"), "{e}");
    }

    #[test]
    fn extreme_coordinates_do_not_overflow() {
        let (lo, hi) = (i32::MIN, i32::MAX);
        for pts in [
            vec![[lo, lo], [hi, lo], [hi, hi], [lo, hi]],
            vec![[lo, 3], [hi, 4], [5, hi]],
            vec![[lo, lo], [hi, hi]],
            vec![[0, lo], [1, hi], [2, lo]],
        ] {
            let _ = raster(10, 8, &pts);
        }
        // A huge square covering the image fills all of it.
        assert!(raster(10, 8, &[[lo, lo], [hi, lo], [hi, hi], [lo, hi]])
            .iter()
            .all(|&b| b));
    }

    #[test]
    fn short_mask_does_not_panic() {
        let mut m = vec![false; 5];
        fill_poly(&mut m, 10, 8, &[[0, 0], [9, 0], [9, 7], [0, 7]]);
        assert!(m.iter().all(|&b| b));
    }

    #[test]
    fn label_dir_sorted_and_checked() {
        let dir = tempfile::tempdir().unwrap();
        let write = |file: &str, name: &str| {
            let json = label(&obj("a", "[[0, 0], [1, 0], [1, 1]]")).replace("frame_00053", name);
            std::fs::write(dir.path().join(file), json).unwrap();
        };
        let e = read_label_dir(dir.path()).unwrap_err();
        assert!(matches!(e, LabelError::EmptyDir { .. }));
        assert!(e.to_string().contains(&dir.path().display().to_string()));

        write("frame_00010.json", "frame_00010");
        write("frame_00002.json", "frame_00002");
        std::fs::write(dir.path().join("notes.txt"), "not a label").unwrap();
        let frames = read_label_dir(dir.path()).unwrap();
        let names: Vec<&str> = frames.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["frame_00002", "frame_00010"]);

        write("copy.json", "frame_00002");
        let e = read_label_dir(dir.path()).unwrap_err();
        assert!(matches!(e, LabelError::DuplicateFrame { .. }), "{e}");

        std::fs::write(dir.path().join("copy.json"), "{").unwrap();
        let e = read_label_dir(dir.path()).unwrap_err();
        assert!(e.to_string().contains("copy.json"), "{e}");

        let e = read_label_file(&dir.path().join("missing.json")).unwrap_err();
        assert!(matches!(e, LabelError::Io { .. }));
        assert!(read_label_dir(&dir.path().join("nope")).is_err());
    }
}
