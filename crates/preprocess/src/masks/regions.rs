//! SAM's `remove_small_regions` (holes, then islands) with 8-connected components as
//! `cv2.connectedComponentsWithStats(mask, 8)` finds them, on the mask's bounding box (plus a
//! one-pixel ring for holes) rather than the whole image.

use super::bitmask::BitMask;

/// The outcome of both passes: the new mask and whether either pass changed it.
pub struct Cleaned {
    pub mask: BitMask,
    pub changed: bool,
}

/// `remove_small_regions(mask, min_area, "holes")` then `(.., "islands")`.
pub fn remove_small_regions(mask: &BitMask, min_area: u64) -> Cleaned {
    let (after_holes, holes_changed) = fill_small_holes(mask, min_area);
    let (after_islands, islands_changed) = drop_small_islands(&after_holes, min_area);
    Cleaned {
        mask: after_islands,
        changed: holes_changed || islands_changed,
    }
}

/// A window of the image, and the components of `foreground` pixels in it.
struct Components {
    /// Label per window pixel, 0 = not foreground.
    labels: Vec<u32>,
    /// Pixels per label (index label - 1).
    sizes: Vec<u64>,
    /// The first 2x2 block (image coordinates / 2, row then column) of each label: OpenCV's
    /// block-based labelling numbers components in that order.
    first_block: Vec<(usize, usize)>,
}

fn components(
    x0: usize,
    y0: usize,
    w: usize,
    h: usize,
    foreground: impl Fn(usize, usize) -> bool,
) -> Components {
    let mut labels = vec![0u32; w * h];
    let mut sizes = Vec::new();
    let mut first_block = Vec::new();
    let mut stack = Vec::new();
    for y in 0..h {
        for x in 0..w {
            if labels[y * w + x] != 0 || !foreground(x0 + x, y0 + y) {
                continue;
            }
            let label = sizes.len() as u32 + 1;
            labels[y * w + x] = label;
            stack.push((x, y));
            let mut size = 0u64;
            let mut block = (usize::MAX, usize::MAX);
            while let Some((cx, cy)) = stack.pop() {
                size += 1;
                block = block.min(((y0 + cy) / 2, (x0 + cx) / 2));
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let (nx, ny) = (cx as i64 + dx, cy as i64 + dy);
                        if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                            continue;
                        }
                        let (nx, ny) = (nx as usize, ny as usize);
                        if labels[ny * w + nx] == 0 && foreground(x0 + nx, y0 + ny) {
                            labels[ny * w + nx] = label;
                            stack.push((nx, ny));
                        }
                    }
                }
            }
            sizes.push(size);
            first_block.push(block);
        }
    }
    Components {
        labels,
        sizes,
        first_block,
    }
}

/// Holes: components of the complement smaller than `min_area` become mask pixels. A
/// component reaching outside the bounding box contains a whole strip of the outside (every
/// pixel there is background), so when every such strip holds at least `min_area` pixels only
/// the enclosed components can be small, and the box plus a ring suffices; otherwise the whole
/// image is labelled.
fn fill_small_holes(mask: &BitMask, min_area: u64) -> (BitMask, bool) {
    let (width, height) = (mask.width(), mask.height());
    let Some([bx0, by0, bx1, by1]) = mask.extent() else {
        // All background: one component (the image) unless the image is small.
        if ((width * height) as u64) < min_area && width * height > 0 {
            return (
                BitMask::from_bools(width, height, &vec![true; width * height]),
                true,
            );
        }
        return (mask.clone(), false);
    };
    let strips = [
        by0 * width,
        (height - 1 - by1) * width,
        bx0 * height,
        (width - 1 - bx1) * height,
    ];
    let smallest_strip = strips
        .iter()
        .copied()
        .filter(|&s| s > 0)
        .min()
        .unwrap_or(usize::MAX) as u64;
    let (x0, y0, x1, y1) = if smallest_strip >= min_area {
        (
            bx0.saturating_sub(1),
            by0.saturating_sub(1),
            (bx1 + 2).min(width),
            (by1 + 2).min(height),
        )
    } else {
        (0, 0, width, height)
    };
    let (w, h) = (x1 - x0, y1 - y0);
    let found = components(x0, y0, w, h, |x, y| !mask.contains(x, y));
    let whole_image = (x0, y0, w, h) == (0, 0, width, height);
    // Components with a pixel in the ring reach outside the box (see above).
    let mut touches_outside = vec![false; found.sizes.len()];
    if !whole_image {
        for y in 0..h {
            for x in 0..w {
                let (gx, gy) = (x0 + x, y0 + y);
                let label = found.labels[y * w + x];
                if label != 0 && (gx < bx0 || gx > bx1 || gy < by0 || gy > by1) {
                    touches_outside[label as usize - 1] = true;
                }
            }
        }
    }
    let mut small = vec![false; found.sizes.len()];
    let mut any = false;
    for (label, &size) in found.sizes.iter().enumerate() {
        if size < min_area && !touches_outside[label] {
            small[label] = true;
            any = true;
        }
    }
    if !any {
        return (mask.clone(), false);
    }
    let mut pixels = mask.to_bools();
    for y in 0..h {
        for x in 0..w {
            let label = found.labels[y * w + x];
            if label != 0 && small[label as usize - 1] {
                pixels[(y0 + y) * width + x0 + x] = true;
            }
        }
    }
    (BitMask::from_bools(width, height, &pixels), true)
}

/// Islands: components of the mask smaller than `min_area` are removed; when all are, the
/// largest stays (the first of equal sizes in OpenCV's label order: its 2x2-block scan).
fn drop_small_islands(mask: &BitMask, min_area: u64) -> (BitMask, bool) {
    let Some([x0, y0, x1, y1]) = mask.extent() else {
        return (mask.clone(), false);
    };
    let (w, h) = (x1 - x0 + 1, y1 - y0 + 1);
    let found = components(x0, y0, w, h, |x, y| mask.contains(x, y));
    if found.sizes.iter().all(|&s| s >= min_area) {
        return (mask.clone(), false);
    }
    let mut keep: Vec<bool> = found.sizes.iter().map(|&s| s >= min_area).collect();
    if !keep.iter().any(|&k| k) {
        let mut order: Vec<usize> = (0..found.sizes.len()).collect();
        order.sort_by_key(|&l| found.first_block[l]);
        let mut best = order[0];
        for &l in &order {
            if found.sizes[l] > found.sizes[best] {
                best = l;
            }
        }
        keep[best] = true;
    }
    let (width, height) = (mask.width(), mask.height());
    let mut pixels = vec![false; width * height];
    for y in 0..h {
        for x in 0..w {
            let label = found.labels[y * w + x];
            if label != 0 && keep[label as usize - 1] {
                pixels[(y0 + y) * width + x0 + x] = true;
            }
        }
    }
    (BitMask::from_bools(width, height, &pixels), true)
}
