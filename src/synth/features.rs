//! The synthetic CLIP-like feature space. Measured facts it reproduces (DESIGN.md): crops of
//! unrelated objects have cosine ~0.6–0.8 (a shared direction plus "crop style"), one object
//! across views 0.85–0.98, text embeddings sit closer to each other than to images (lower
//! text–image cosine), and some classes are confusable ("apple" / "green apple").

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Weight of the direction every image crop shares.
const IMAGE_COMMON: f32 = 0.877;
/// Weight of the class's own direction in an image prototype.
const IMAGE_CLASS: f32 = 0.48;
/// Per-instance offset (two chairs are not the same crop).
const INSTANCE: f32 = 0.2;
/// Offset of a non-principal part (a table leg does not look like a table top).
const PART: f32 = 0.55;
/// Crop-style directions shared by all crops, and their per-crop strength.
const STYLE_DIMS: usize = 8;
const STYLE: f32 = 0.08;
/// Isotropic per-crop noise (per component).
const NOISE: f32 = 0.01;
/// Text embeddings: class direction, image-common and text-common weights.
const TEXT_CLASS: f32 = 0.35;
const TEXT_IMAGE_COMMON: f32 = 0.25;
const TEXT_COMMON: f32 = 0.9;

pub struct FeatureSpace {
    pub dim: usize,
    seed: u64,
    common: Vec<f32>,
    text_common: Vec<f32>,
    style: Vec<Vec<f32>>,
}

fn unit_from(seed: u64, dim: usize) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let v: Vec<f32> = (0..dim).map(|_| normal(&mut rng)).collect();
    normalized(v)
}

pub fn normalized(v: Vec<f32>) -> Vec<f32> {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if n > 0.0 {
        v.into_iter().map(|x| x / n).collect()
    } else {
        v
    }
}

pub fn normal(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

fn axpy(acc: &mut [f32], a: f32, x: &[f32]) {
    for (o, v) in acc.iter_mut().zip(x) {
        *o += a * v;
    }
}

fn name_seed(name: &str) -> u64 {
    xxhash_rust::xxh3::xxh3_64(name.as_bytes())
}

impl FeatureSpace {
    pub fn new(dim: usize, seed: u64) -> Self {
        let common = unit_from(seed ^ 0xC0FFEE, dim);
        let text_common = unit_from(seed ^ 0x7E47, dim);
        let style = (0..STYLE_DIMS)
            .map(|k| unit_from(seed ^ (0x57E1 + k as u64), dim))
            .collect();
        FeatureSpace {
            dim,
            seed,
            common,
            text_common,
            style,
        }
    }

    /// A word's own direction. Multi-word names mix their head noun with the modifier, which is
    /// what makes "green apple" confusable with "apple".
    pub fn class_direction(&self, name: &str) -> Vec<f32> {
        let words: Vec<&str> = name.split_whitespace().collect();
        if words.len() >= 2 {
            let head = self.class_direction(words[words.len() - 1]);
            let modifier = unit_from(
                self.seed ^ name_seed(&words[..words.len() - 1].join(" ")),
                self.dim,
            );
            let mut v = vec![0.0; self.dim];
            axpy(&mut v, 0.8, &head);
            axpy(&mut v, 0.6, &modifier);
            return normalized(v);
        }
        unit_from(self.seed ^ name_seed(name), self.dim)
    }

    /// Unit image prototype of a class.
    pub fn image_prototype(&self, class: &str) -> Vec<f32> {
        let mut v = vec![0.0; self.dim];
        axpy(&mut v, IMAGE_COMMON, &self.common);
        axpy(&mut v, IMAGE_CLASS, &self.class_direction(class));
        normalized(v)
    }

    /// An object instance's prototype for one of its parts (part 0 is the object as a whole).
    pub fn part_prototype(&self, class: &str, object: u32, part: u32, part_name: &str) -> Vec<f32> {
        let mut v = self.image_prototype(class);
        axpy(
            &mut v,
            INSTANCE,
            &unit_from(self.seed ^ 0x1457 ^ ((object as u64) << 20), self.dim),
        );
        if part > 0 {
            let mut p = vec![0.0; self.dim];
            axpy(&mut p, IMAGE_COMMON, &self.common);
            axpy(&mut p, IMAGE_CLASS, &self.class_direction(part_name));
            axpy(&mut v, PART, &normalized(p));
        }
        normalized(v)
    }

    /// One mask crop's feature: a mixture of the prototypes it covers, plus crop style and noise.
    pub fn crop(&self, mixture: &[(Vec<f32>, f32)], rng: &mut ChaCha8Rng) -> Vec<f32> {
        let mut v = vec![0.0; self.dim];
        let total: f32 = mixture.iter().map(|m| m.1).sum::<f32>().max(f32::EPSILON);
        for (p, w) in mixture {
            axpy(&mut v, w / total, p);
        }
        let v = normalized(v);
        let mut out = v.clone();
        for s in &self.style {
            axpy(&mut out, STYLE * normal(rng), s);
        }
        for o in out.iter_mut() {
            *o += NOISE * normal(rng);
        }
        normalized(out)
    }

    /// A spurious blob: the image-common direction with a random content direction.
    pub fn junk(&self, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let content = unit_from(rng.random(), self.dim);
        let mut v = vec![0.0; self.dim];
        axpy(&mut v, IMAGE_COMMON, &self.common);
        axpy(&mut v, IMAGE_CLASS, &content);
        self.crop(&[(normalized(v), 1.0)], rng)
    }

    /// A text query's embedding: mostly the text modality's shared direction, so its cosine to
    /// image prototypes is low (~0.4 for its class, ~0.2 for others) as with CLIP.
    pub fn text_embedding(&self, text: &str) -> Vec<f32> {
        let mut v = vec![0.0; self.dim];
        axpy(&mut v, TEXT_CLASS, &self.class_direction(text));
        axpy(&mut v, TEXT_IMAGE_COMMON, &self.common);
        axpy(&mut v, TEXT_COMMON, &self.text_common);
        normalized(v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cos(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).map(|(x, y)| x * y).sum()
    }

    /// The realism targets of DESIGN.md, averaged over many crops: unrelated classes 0.6–0.8,
    /// one object across views 0.85–0.98, text below image–image.
    #[test]
    fn cosines_look_like_clip() {
        let fs = FeatureSpace::new(512, 3);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let classes = [
            "chair", "sofa", "table", "lamp", "cup", "book", "bottle", "door", "floor", "wall",
        ];
        let protos: Vec<Vec<f32>> = classes
            .iter()
            .enumerate()
            .map(|(i, c)| fs.part_prototype(c, i as u32, 0, c))
            .collect();
        let (mut same, mut other) = (vec![], vec![]);
        for (i, p) in protos.iter().enumerate() {
            let a = fs.crop(&[(p.clone(), 1.0)], &mut rng);
            let b = fs.crop(&[(p.clone(), 1.0)], &mut rng);
            same.push(cos(&a, &b));
            for q in &protos[i + 1..] {
                other.push(cos(&a, &fs.crop(&[(q.clone(), 1.0)], &mut rng)));
            }
        }
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        let (ms, mo) = (mean(&same), mean(&other));
        eprintln!("same object {ms:.3}, unrelated {mo:.3}");
        assert!((0.85..0.98).contains(&ms), "same object across views: {ms}");
        assert!((0.6..0.8).contains(&mo), "unrelated crops: {mo}");
        let q = fs.text_embedding("chair");
        let own = cos(&q, &fs.image_prototype("chair"));
        let not = cos(&q, &fs.image_prototype("sofa"));
        assert!(
            own > not + 0.1 && own < mo,
            "text-image: own {own}, other {not}"
        );
        // Confusable pair: "apple" is closer to "green apple" than to an unrelated class.
        let qa = fs.text_embedding("apple");
        let ga = cos(&qa, &fs.image_prototype("green apple"));
        let ap = cos(&qa, &fs.image_prototype("apple"));
        assert!(
            ga > not + 0.05 && ga < ap,
            "apple vs green apple: {ap} / {ga}"
        );
    }
}
