//! A binary mask over the whole image that stores only the rows between its first and last set
//! pixel, each row bit-packed in 64-bit words: a 1440x1080 mask is at most 194 KiB and usually
//! much less, and set operations between masks are word ANDs and popcounts.

/// A binary mask of an image of `width x height` pixels.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BitMask {
    width: usize,
    height: usize,
    /// The first stored row; rows outside `first_row..first_row + rows` are empty.
    first_row: usize,
    rows: usize,
    /// `rows * words_per_row` words, row-major, bit `x % 64` of word `x / 64`.
    words: Vec<u64>,
    /// Set pixels.
    area: u64,
    /// Inclusive `[x_min, y_min, x_max, y_max]` of the set pixels, `None` when empty.
    extent: Option<[usize; 4]>,
}

/// The words one row of an image `width` pixels wide takes.
pub fn words_per_row(width: usize) -> usize {
    width.div_ceil(64)
}

/// Builds a [`BitMask`] row by row, keeping only rows from the first non-empty one.
pub struct BitMaskBuilder {
    width: usize,
    height: usize,
    first_row: Option<usize>,
    last_nonempty: usize,
    words: Vec<u64>,
}

impl BitMaskBuilder {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            first_row: None,
            last_nonempty: 0,
            words: Vec::new(),
        }
    }

    /// Adds row `y` (rows must come in increasing order; skipped rows are empty).
    pub fn push_row(&mut self, y: usize, row: &[u64]) {
        let wpr = words_per_row(self.width);
        if row.iter().all(|&w| w == 0) {
            return;
        }
        match self.first_row {
            None => self.first_row = Some(y),
            Some(first) => {
                let stored = self.words.len() / wpr;
                let gap = (y - first).saturating_sub(stored);
                self.words.resize(self.words.len() + gap * wpr, 0);
            }
        }
        self.words.extend_from_slice(&row[..wpr]);
        self.last_nonempty = y;
    }

    pub fn finish(self) -> BitMask {
        let wpr = words_per_row(self.width);
        let first_row = self.first_row.unwrap_or(0);
        let rows = if self.first_row.is_some() {
            self.last_nonempty - first_row + 1
        } else {
            0
        };
        let mut words = self.words;
        words.truncate(rows * wpr);
        BitMask::from_parts(self.width, self.height, first_row, rows, words)
    }
}

impl BitMask {
    /// An empty mask.
    pub fn empty(width: usize, height: usize) -> Self {
        Self::from_parts(width, height, 0, 0, Vec::new())
    }

    fn from_parts(
        width: usize,
        height: usize,
        first_row: usize,
        rows: usize,
        words: Vec<u64>,
    ) -> Self {
        let wpr = words_per_row(width);
        let mut area = 0u64;
        let mut extent: Option<[usize; 4]> = None;
        for r in 0..rows {
            let row = &words[r * wpr..(r + 1) * wpr];
            let count: u64 = row.iter().map(|w| u64::from(w.count_ones())).sum();
            if count == 0 {
                continue;
            }
            area += count;
            let y = first_row + r;
            let left = row
                .iter()
                .position(|&w| w != 0)
                .map(|i| i * 64 + row[i].trailing_zeros() as usize);
            let right = row
                .iter()
                .rposition(|&w| w != 0)
                .map(|i| i * 64 + 63 - row[i].leading_zeros() as usize);
            if let (Some(l), Some(r)) = (left, right) {
                extent = Some(match extent {
                    None => [l, y, r, y],
                    Some([x0, y0, x1, _]) => [x0.min(l), y0, x1.max(r), y],
                });
            }
        }
        Self {
            width,
            height,
            first_row,
            rows,
            words,
            area,
            extent,
        }
    }

    /// A mask from a row-major boolean image.
    pub fn from_bools(width: usize, height: usize, pixels: &[bool]) -> Self {
        let wpr = words_per_row(width);
        let mut builder = BitMaskBuilder::new(width, height);
        let mut row = vec![0u64; wpr];
        for y in 0..height {
            row.fill(0);
            for x in 0..width {
                if pixels.get(y * width + x).copied().unwrap_or(false) {
                    row[x / 64] |= 1 << (x % 64);
                }
            }
            builder.push_row(y, &row);
        }
        builder.finish()
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// Set pixels (`area_from_rle`).
    pub fn area(&self) -> u64 {
        self.area
    }

    /// Inclusive `[x_min, y_min, x_max, y_max]` of the set pixels, `None` when empty.
    pub fn extent(&self) -> Option<[usize; 4]> {
        self.extent
    }

    /// SAM's `batched_mask_to_box`: the inclusive extent, `[0, 0, 0, 0]` for an empty mask.
    pub fn box_xyxy(&self) -> [i64; 4] {
        self.extent.map_or([0; 4], |[a, b, c, d]| {
            [a as i64, b as i64, c as i64, d as i64]
        })
    }

    /// The stored words of row `y`, `None` when the row is empty by construction.
    pub fn row_words(&self, y: usize) -> Option<&[u64]> {
        if y < self.first_row || y >= self.first_row + self.rows {
            return None;
        }
        let wpr = words_per_row(self.width);
        let r = y - self.first_row;
        Some(&self.words[r * wpr..(r + 1) * wpr])
    }

    /// Whether pixel (x, y) is set (false outside the image).
    pub fn contains(&self, x: usize, y: usize) -> bool {
        if x >= self.width {
            return false;
        }
        self.row_words(y)
            .is_some_and(|row| row[x / 64] >> (x % 64) & 1 == 1)
    }

    /// The set pixels as (x, y), row by row.
    pub fn iter_set(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        let wpr = words_per_row(self.width);
        (0..self.rows).flat_map(move |r| {
            let y = self.first_row + r;
            (0..wpr).flat_map(move |i| {
                let mut word = self.words[r * wpr + i];
                std::iter::from_fn(move || {
                    if word == 0 {
                        return None;
                    }
                    let bit = word.trailing_zeros() as usize;
                    word &= word - 1;
                    Some((i * 64 + bit, y))
                })
            })
        })
    }

    /// Pixels set in both masks (masks of the same image).
    pub fn intersection(&self, other: &BitMask) -> u64 {
        let (Some(a), Some(b)) = (self.extent, other.extent) else {
            return 0;
        };
        let (x0, y0) = (a[0].max(b[0]), a[1].max(b[1]));
        let (x1, y1) = (a[2].min(b[2]), a[3].min(b[3]));
        if x0 > x1 || y0 > y1 {
            return 0;
        }
        let mut total = 0u64;
        for y in y0..=y1 {
            if let (Some(ra), Some(rb)) = (self.row_words(y), other.row_words(y)) {
                for i in x0 / 64..=x1 / 64 {
                    total += u64::from((ra[i] & rb[i]).count_ones());
                }
            }
        }
        total
    }

    /// SAM's uncompressed RLE counts: column-major runs, the first run of zeros (possibly 0).
    pub fn to_rle_counts(&self) -> Vec<u64> {
        let mut counts = Vec::new();
        let mut current = false;
        let mut run = 0u64;
        for x in 0..self.width {
            for y in 0..self.height {
                let bit = self.contains(x, y);
                if bit != current {
                    counts.push(run);
                    run = 0;
                    current = bit;
                }
                run += 1;
            }
        }
        counts.push(run);
        counts
    }

    /// The mask from SAM's uncompressed RLE counts; `None` when they do not cover the image
    /// exactly.
    pub fn from_rle_counts(width: usize, height: usize, counts: &[u64]) -> Option<Self> {
        let total = (width * height) as u64;
        if counts.iter().try_fold(0u64, |acc, &c| acc.checked_add(c))? != total {
            return None;
        }
        let mut pixels = vec![false; width * height];
        let mut index = 0u64;
        for (i, &count) in counts.iter().enumerate() {
            if i % 2 == 1 {
                for k in index..index + count {
                    let (x, y) = ((k / height as u64) as usize, (k % height as u64) as usize);
                    pixels[y * width + x] = true;
                }
            }
            index += count;
        }
        Some(Self::from_bools(width, height, &pixels))
    }

    /// The mask as a row-major boolean image.
    pub fn to_bools(&self) -> Vec<bool> {
        let mut out = vec![false; self.width * self.height];
        for (x, y) in self.iter_set() {
            out[y * self.width + x] = true;
        }
        out
    }
}
