//! A photo in memory: 8-bit RGB, row-major, interleaved.

use std::path::Path;

use crate::PreprocessError;

/// 8-bit RGB pixels, row-major, `data.len() == width * height * 3`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl RgbImage {
    /// An image from its pixels; refuses a buffer of the wrong length.
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Result<Self, PreprocessError> {
        if data.len() != width * height * 3 {
            return Err(PreprocessError::Invalid(format!(
                "an RGB image of {width}x{height} needs {} bytes, got {}",
                width * height * 3,
                data.len()
            )));
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// The pixel at (x, y).
    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = (y * self.width + x) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// The rectangle `[x0, x1) x [y0, y1)` as its own image (SAM's crops).
    pub fn crop(&self, x0: usize, y0: usize, x1: usize, y1: usize) -> RgbImage {
        let (x1, y1) = (x1.min(self.width), y1.min(self.height));
        let (w, h) = (x1.saturating_sub(x0), y1.saturating_sub(y0));
        let mut data = Vec::with_capacity(w * h * 3);
        for y in y0..y0 + h {
            let row = (y * self.width + x0) * 3;
            data.extend_from_slice(&self.data[row..row + w * 3]);
        }
        RgbImage {
            width: w,
            height: h,
            data,
        }
    }
}

/// Reads a PNG or JPEG as RGB, refusing one over `max_pixels` from its header before it is
/// decoded.
pub fn load(path: &Path, max_pixels: u64) -> Result<RgbImage, PreprocessError> {
    let image_err = |reason: String| PreprocessError::Image {
        path: path.to_path_buf(),
        reason,
    };
    let reader = image::ImageReader::open(path)
        .map_err(|e| PreprocessError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| PreprocessError::io(path, e))?;
    let (w, h) = reader
        .into_dimensions()
        .map_err(|e| image_err(format!("not a readable PNG or JPEG: {e}")))?;
    let pixels = u64::from(w) * u64::from(h);
    if pixels > max_pixels {
        return Err(PreprocessError::TooLarge {
            path: path.to_path_buf(),
            width: w.into(),
            height: h.into(),
            pixels,
            budget: max_pixels,
        });
    }
    if pixels == 0 {
        return Err(image_err("has no pixels".into()));
    }
    let decoded = image::ImageReader::open(path)
        .map_err(|e| PreprocessError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| PreprocessError::io(path, e))?
        .decode()
        .map_err(|e| image_err(format!("does not decode: {e}")))?
        .into_rgb8();
    let (w, h) = decoded.dimensions();
    RgbImage::new(w as usize, h as usize, decoded.into_raw())
}
