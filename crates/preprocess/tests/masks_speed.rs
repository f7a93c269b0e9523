//! How long the generator takes on a 1440x1080 image with the synthetic decoder (release:
//! `cargo test --release -p lightsplat-preprocess --test masks_speed -- --ignored --nocapture`).
//! The decoder's own time is measured apart, so what is printed as the generator's is the
//! post-processing a real model's run would add.

mod masks_support;

use std::time::{Duration, Instant};

use lightsplat_preprocess::levels::{masks_update, seg_maps, MaskNmsParams};
use lightsplat_preprocess::masks::{generate, GeneratorParams};
use lightsplat_preprocess::{LowResMasks, PreprocessError, PromptSegmenter, RgbImage};
use masks_support::*;

struct Timed<S> {
    inner: S,
    spent: Duration,
}

impl<S: PromptSegmenter> PromptSegmenter for Timed<S> {
    fn set_image(&mut self, image: &RgbImage) -> Result<(), PreprocessError> {
        let t = Instant::now();
        let r = self.inner.set_image(image);
        self.spent += t.elapsed();
        r
    }
    fn decode(&mut self, points: &[[f32; 2]]) -> Result<LowResMasks, PreprocessError> {
        let t = Instant::now();
        let r = self.inner.decode(points);
        self.spent += t.elapsed();
        r
    }
    fn masks_per_prompt(&self) -> usize {
        self.inner.masks_per_prompt()
    }
}

/// The synthetic fixture image scaled (nearest) to 1440x1080, or a drawn one without it.
fn big_image() -> RgbImage {
    let path = fixtures_dir().join("synthetic/image.png");
    let (w, h) = (1440, 1080);
    let mut data = vec![0u8; w * h * 3];
    if path.exists() {
        let small = load_png(&path);
        for y in 0..h {
            for x in 0..w {
                let p = small.pixel(x * small.width / w, y * small.height / h);
                data[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&p);
            }
        }
    } else {
        for y in 0..h {
            for x in 0..w {
                let c = [
                    ((x / 180) * 37 % 256) as u8,
                    ((y / 135) * 53 % 256) as u8,
                    200,
                ];
                data[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&c);
            }
        }
    }
    RgbImage::new(w, h, data).expect("image")
}

#[test]
#[ignore = "a timing, run by hand in release"]
fn generator_speed_on_1440x1080() {
    let image = big_image();
    for single in [false, true] {
        let mut decoder = Timed {
            inner: SyntheticDecoder::new(single),
            spent: Duration::ZERO,
        };
        let start = Instant::now();
        let levels = generate(
            &image,
            &mut decoder,
            &GeneratorParams::default(),
            &mut |_| {},
        )
        .expect("generate");
        let total = start.elapsed();
        let t = Instant::now();
        let updated = masks_update(&levels, &MaskNmsParams::default());
        let maps = seg_maps(&updated, image.height, image.width);
        let update_time = t.elapsed();
        let counts: Vec<usize> = levels.levels.iter().map(Vec::len).collect();
        println!(
            "single={single}: generate {:.2} s of which the synthetic decoder {:.2} s -> generator {:.2} s/image; masks_update + seg_maps {:.2} s; masks per level {counts:?}, {} seg values",
            total.as_secs_f64(),
            decoder.spent.as_secs_f64(),
            (total - decoder.spent).as_secs_f64(),
            update_time.as_secs_f64(),
            maps.len()
        );
    }
}
