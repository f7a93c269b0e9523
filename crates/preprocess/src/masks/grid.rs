//! SAM's point grids and crop boxes (`build_all_layer_point_grids`, `generate_crop_boxes`).

/// `build_point_grid(n)`: n x n points in [0, 1]^2, x varying fastest, placed as
/// `np.linspace(1/(2n), 1 - 1/(2n), n)` computes them (start + i * step, the last exactly stop).
pub fn point_grid(n: usize) -> Vec<[f64; 2]> {
    let offset = 1.0 / (2 * n.max(1)) as f64;
    let (start, stop) = (offset, 1.0 - offset);
    let side: Vec<f64> = (0..n)
        .map(|i| {
            if n > 1 && i == n - 1 {
                stop
            } else if n > 1 {
                i as f64 * ((stop - start) / (n - 1) as f64) + start
            } else {
                start
            }
        })
        .collect();
    let mut points = Vec::with_capacity(n * n);
    for &y in &side {
        for &x in &side {
            points.push([x, y]);
        }
    }
    points
}

/// One grid per crop layer, `int(n_per_side / scale_per_layer^i)` points a side.
pub fn all_layer_point_grids(
    n_per_side: usize,
    n_layers: usize,
    scale_per_layer: usize,
) -> Vec<Vec<[f64; 2]>> {
    (0..=n_layers)
        .map(|i| {
            let divisor = (scale_per_layer as f64).powi(i as i32);
            point_grid((n_per_side as f64 / divisor) as usize)
        })
        .collect()
}

/// A crop of the image in SAM's xyxy ints, with its layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CropBox {
    pub x0: usize,
    pub y0: usize,
    pub x1: usize,
    pub y1: usize,
    pub layer: usize,
}

impl CropBox {
    pub fn width(&self) -> usize {
        self.x1 - self.x0
    }
    pub fn height(&self) -> usize {
        self.y1 - self.y0
    }
}

/// `generate_crop_boxes((h, w), n_layers, overlap_ratio)`: the whole image, then per layer i
/// (2^(i+1))^2 overlapping crops, x0 outer and y0 inner as `itertools.product` orders them.
pub fn crop_boxes(
    height: usize,
    width: usize,
    n_layers: usize,
    overlap_ratio: f64,
) -> Vec<CropBox> {
    let mut boxes = vec![CropBox {
        x0: 0,
        y0: 0,
        x1: width,
        y1: height,
        layer: 0,
    }];
    let short_side = height.min(width) as f64;
    let crop_len = |orig: usize, n: usize, overlap: usize| -> usize {
        ((overlap as f64 * (n - 1) as f64 + orig as f64) / n as f64).ceil() as usize
    };
    for layer in 0..n_layers {
        let n = 1usize << (layer + 1);
        let overlap = (overlap_ratio * short_side * (2.0 / n as f64)) as usize;
        let crop_w = crop_len(width, n, overlap);
        let crop_h = crop_len(height, n, overlap);
        let step_x = crop_w as i64 - overlap as i64;
        let step_y = crop_h as i64 - overlap as i64;
        for i in 0..n {
            for j in 0..n {
                let x0 = (step_x * i as i64).max(0) as usize;
                let y0 = (step_y * j as i64).max(0) as usize;
                boxes.push(CropBox {
                    x0,
                    y0,
                    x1: (x0 + crop_w).min(width),
                    y1: (y0 + crop_h).min(height),
                    layer: layer + 1,
                });
            }
        }
    }
    boxes
}
