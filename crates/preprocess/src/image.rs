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

/// A photo's (width, height) from its header, without decoding it.
pub fn dimensions(path: &Path) -> Result<(usize, usize), PreprocessError> {
    let (w, h) = image::ImageReader::open(path)
        .map_err(|e| PreprocessError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| PreprocessError::io(path, e))?
        .into_dimensions()
        .map_err(|e| PreprocessError::Image {
            path: path.to_path_buf(),
            reason: format!("not a readable PNG or JPEG: {e}"),
        })?;
    Ok((w as usize, h as usize))
}

/// Reads a PNG or JPEG as RGB, refusing one over `max_pixels` from its header before it is
/// decoded.
pub fn load(path: &Path, max_pixels: u64) -> Result<RgbImage, PreprocessError> {
    let image_err = |reason: String| PreprocessError::Image {
        path: path.to_path_buf(),
        reason,
    };
    let (w, h) = dimensions(path)?;
    let pixels = w as u64 * h as u64;
    if pixels > max_pixels {
        return Err(PreprocessError::TooLarge {
            path: path.to_path_buf(),
            width: w as u64,
            height: h as u64,
            pixels,
            budget: max_pixels,
        });
    }
    if pixels == 0 {
        return Err(image_err("has no pixels".into()));
    }
    let mut reader = image::ImageReader::open(path)
        .map_err(|e| PreprocessError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| PreprocessError::io(path, e))?;
    // The decoder's own allocation bound, beside the pixel check above (a header can lie).
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(max_pixels.saturating_mul(4).max(1 << 20));
    reader.limits(limits);
    let decoded = reader
        .decode()
        .map_err(|e| image_err(format!("does not decode: {e}")))?
        .into_rgb8();
    let (w, h) = decoded.dimensions();
    RgbImage::new(w as usize, h as usize, decoded.into_raw())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_truncated_or_foreign_file_is_named_and_a_large_one_refused_before_decoding() {
        let dir = tempfile::tempdir().expect("tmp");
        let bad = dir.path().join("frame_1.png");
        std::fs::write(&bad, b"\x89PNG\r\n\x1a\n truncated").expect("write");
        let e = load(&bad, 1 << 20).unwrap_err().to_string();
        assert!(e.contains("frame_1.png"), "{e}");
        let text = dir.path().join("notes.jpg");
        std::fs::write(&text, b"hello").expect("write");
        assert!(load(&text, 1 << 20)
            .unwrap_err()
            .to_string()
            .contains("notes.jpg"));
        // A real 8x4 PNG over a budget of 16 pixels: refused from the header.
        let png_path = dir.path().join("big.png");
        let file = std::fs::File::create(&png_path).expect("create");
        let mut enc = png::Encoder::new(file, 8, 4);
        enc.set_color(png::ColorType::Rgb);
        enc.write_header()
            .expect("header")
            .write_image_data(&[7u8; 8 * 4 * 3])
            .expect("data");
        let e = load(&png_path, 16).unwrap_err().to_string();
        assert!(
            e.contains("big.png") && e.contains("8x4") && e.contains("budget"),
            "{e}"
        );
        let ok = load(&png_path, 1 << 20).expect("loads");
        assert_eq!((ok.width, ok.height, ok.pixel(7, 3)), (8, 4, [7, 7, 7]));
        assert_eq!(dimensions(&png_path).expect("dims"), (8, 4));
    }
}
