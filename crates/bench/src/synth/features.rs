//! The synthetic CLIP-like feature space, anchored to a real text encoder: a class's image
//! direction comes from the encoder's embedding of its name, and text queries are the encoder's
//! own output, so `select --text "chair"` works on a synthetic scene. Measured facts it
//! reproduces (docs/synthetic-benchmark.md, "Realism targets"): crops of unrelated objects have
//! cosine ~0.6–0.8 (a shared direction plus "crop style"), one object across views 0.85–0.98,
//! text–image cosine below image–image, and some classes are confusable ("apple" / "green
//! apple", through the encoder).

use std::collections::HashMap;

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

/// The text side of the synthetic world: the encoder the scene will be queried with. Class
/// names are embedded through it, so a text query of a class name finds that class's crops.
pub trait TextSpace {
    /// Unit embeddings of `texts`, in order.
    fn embed_all(&self, texts: &[String]) -> Result<Vec<Vec<f32>>, String>;
    /// What produced the embeddings (recorded in gt/synth.json).
    fn describe(&self) -> String;
    /// The encoder as the scene records it (`language_features/encoder.json`), when known.
    fn identity(&self) -> Option<lightsplat_core::scene::FeatureEncoder> {
        None
    }
}

impl TextSpace for lightsplat_text::TextEncoder {
    fn embed_all(&self, texts: &[String]) -> Result<Vec<Vec<f32>>, String> {
        self.encode_batch(texts).map_err(|e| e.to_string())
    }
    fn describe(&self) -> String {
        self.model_path().display().to_string()
    }
    fn identity(&self) -> Option<lightsplat_core::scene::FeatureEncoder> {
        let id = lightsplat_text::TextEncoder::identity(self);
        Some(lightsplat_core::scene::FeatureEncoder {
            name: id.name.clone(),
            dim: id.dim,
            xxh3: Some(id.xxh3.clone()),
            image: None,
        })
    }
}

/// Share of a class's image direction that its name's text embedding determines; the rest is
/// appearance the name does not say (a direction seeded by the name). With the test encoder,
/// 0.8 keeps every class's own text embedding its best match by a margin of >= 0.11 in cosine
/// over every other class or part name of the generator, while unrelated classes' image
/// directions stay within about +-0.4 of orthogonal (text embeddings alone spread +-0.6).
const TEXT_SHARE: f32 = 0.8;

/// Class pairs whose image crops CLIP confuses beyond what their names share (two containers,
/// two seats, two flat-fronted boxes): what `SamFailures::near_duplicate` mixes.
pub const NEAR_DUPLICATES: &[(&str, &str)] =
    &[("cup", "bowl"), ("chair", "sofa"), ("cabinet", "door")];

struct Word {
    text: Vec<f32>,
    direction: Vec<f32>,
}

pub struct FeatureSpace {
    pub dim: usize,
    seed: u64,
    common: Vec<f32>,
    style: Vec<Vec<f32>>,
    words: HashMap<String, Word>,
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
    /// Embeds `vocabulary` (every class and part name the scene uses, and any others that
    /// should shape the space) through `text`. A name's image direction is its text embedding
    /// minus the vocabulary's mean (what all texts share says nothing about the class), mixed
    /// with a seeded appearance direction.
    pub fn new(text: &dyn TextSpace, vocabulary: &[String], seed: u64) -> Result<Self, String> {
        let mut names: Vec<String> = vocabulary.to_vec();
        names.sort();
        names.dedup();
        if names.is_empty() {
            return Err("the synthetic vocabulary is empty".into());
        }
        let embedded = text.embed_all(&names)?;
        let dim = embedded.first().map(Vec::len).unwrap_or(0);
        if dim == 0 || embedded.iter().any(|e| e.len() != dim) {
            return Err(format!(
                "the text encoder returned embeddings of inconsistent or zero dimension ({dim})"
            ));
        }
        if embedded.iter().flatten().any(|x| !x.is_finite()) {
            return Err("the text encoder returned a non-finite embedding".into());
        }
        let mut mean = vec![0.0f32; dim];
        for e in &embedded {
            axpy(&mut mean, 1.0 / embedded.len() as f32, e);
        }
        let appearance = (1.0 - TEXT_SHARE * TEXT_SHARE).sqrt();
        let words = names
            .into_iter()
            .zip(embedded)
            .map(|(name, e)| {
                let mut own = e.clone();
                axpy(&mut own, -1.0, &mean);
                let mut d = vec![0.0; dim];
                axpy(&mut d, TEXT_SHARE, &normalized(own));
                axpy(&mut d, appearance, &unit_from(seed ^ name_seed(&name), dim));
                let word = Word {
                    text: e,
                    direction: normalized(d),
                };
                (name, word)
            })
            .collect();
        Ok(FeatureSpace {
            dim,
            seed,
            common: unit_from(seed ^ 0xC0FFEE, dim),
            style: (0..STYLE_DIMS)
                .map(|k| unit_from(seed ^ (0x57E1 + k as u64), dim))
                .collect(),
            words,
        })
    }

    /// Pulls each class of every pair of [`NEAR_DUPLICATES`] toward the other's image
    /// direction, `weight` of the mixture: crops of a cup then look like crops of a bowl, as
    /// CLIP's image embeddings of near-synonymous classes do, while the text queries stay the
    /// encoder's. 0 changes nothing.
    pub fn with_near_duplicates(mut self, weight: f32) -> Self {
        if weight <= 0.0 {
            return self;
        }
        for (a, b) in NEAR_DUPLICATES {
            let (Some(da), Some(db)) = (self.words.get(*a), self.words.get(*b)) else {
                continue;
            };
            let mix = |own: &[f32], other: &[f32]| {
                let mut v = vec![0.0; own.len()];
                axpy(&mut v, 1.0 - weight, own);
                axpy(&mut v, weight, other);
                normalized(v)
            };
            let (na, nb) = (
                mix(&da.direction, &db.direction),
                mix(&db.direction, &da.direction),
            );
            if let Some(w) = self.words.get_mut(*a) {
                w.direction = na;
            }
            if let Some(w) = self.words.get_mut(*b) {
                w.direction = nb;
            }
        }
        self
    }

    fn word(&self, name: &str) -> &Word {
        // Every name the generator uses is put in the vocabulary first; a miss is a bug here.
        self.words
            .get(name)
            .unwrap_or_else(|| panic!("synthetic name {name:?} is not in the vocabulary"))
    }

    /// A name's image direction.
    pub fn class_direction(&self, name: &str) -> Vec<f32> {
        self.word(name).direction.clone()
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

    /// A text query's embedding: exactly what the encoder returns for it.
    pub fn text_embedding(&self, text: &str) -> Vec<f32> {
        self.word(text).text.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cos(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).map(|(x, y)| x * y).sum()
    }

    /// The realism targets (docs/synthetic-benchmark.md), averaged over many crops: unrelated
    /// classes 0.6–0.8, one object across views 0.85–0.98, text below image–image.
    #[test]
    fn cosines_look_like_clip() {
        let Some(encoder) = lightsplat_text::test_encoder_or_skip("cosines_look_like_clip") else {
            return;
        };
        let mut vocabulary: Vec<String> = crate::synth::layout::vocabulary();
        vocabulary.extend(["sofa", "lamp"].map(String::from));
        let fs = FeatureSpace::new(&encoder, &vocabulary, 3).unwrap();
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
        // Every class's own text embedding is its best match among the classes.
        for c in classes {
            let q = fs.text_embedding(c);
            let own = cos(&q, &fs.image_prototype(c));
            for o in classes.iter().filter(|o| *o != &c) {
                let other = cos(&q, &fs.image_prototype(o));
                assert!(own > other + 0.05, "{c:?}: own {own}, {o:?} {other}");
            }
        }
        // Confusable pair (through the encoder: the two texts share a word): "apple" is closer
        // to "green apple" than to the unrelated classes on average, and closest to "apple".
        let qa = fs.text_embedding("apple");
        let ga = cos(&qa, &fs.image_prototype("green apple"));
        let ap = cos(&qa, &fs.image_prototype("apple"));
        let unrelated = mean(
            &classes
                .iter()
                .map(|c| cos(&qa, &fs.image_prototype(c)))
                .collect::<Vec<_>>(),
        );
        eprintln!("apple query: apple {ap:.3}, green apple {ga:.3}, unrelated {unrelated:.3}");
        assert!(
            ga > unrelated + 0.05 && ga < ap,
            "apple vs green apple: {ap} / {ga} (unrelated mean {unrelated})"
        );
    }

    /// Near-duplicates: a cup's prototype moves toward the bowl's (and back), unrelated
    /// classes and text embeddings do not move, and weight 0 is the space as it was.
    #[test]
    fn near_duplicates_pull_pairs_together_and_nothing_else() {
        let Some(encoder) = lightsplat_text::test_encoder_or_skip("near_duplicates") else {
            return;
        };
        let vocabulary = crate::synth::layout::vocabulary();
        let base = FeatureSpace::new(&encoder, &vocabulary, 5).unwrap();
        let same = FeatureSpace::new(&encoder, &vocabulary, 5)
            .unwrap()
            .with_near_duplicates(0.0);
        let near = FeatureSpace::new(&encoder, &vocabulary, 5)
            .unwrap()
            .with_near_duplicates(0.4);
        for c in ["cup", "bowl", "chair", "book"] {
            assert_eq!(base.image_prototype(c), same.image_prototype(c));
            assert_eq!(base.text_embedding(c), near.text_embedding(c));
        }
        let pair = |fs: &FeatureSpace, a: &str, b: &str| {
            cos(&fs.image_prototype(a), &fs.image_prototype(b))
        };
        let (before, after) = (pair(&base, "cup", "bowl"), pair(&near, "cup", "bowl"));
        eprintln!("cup-bowl prototypes: {before:.3} -> {after:.3}");
        assert!(after > before + 0.05, "{before} -> {after}");
        assert!(pair(&near, "sofa", "chair") > pair(&base, "sofa", "chair") + 0.05);
        assert_eq!(base.image_prototype("book"), near.image_prototype("book"));
        // The cup query now scores bowls closer to cups than before.
        let q = near.text_embedding("cup");
        let gap = |fs: &FeatureSpace| {
            cos(&q, &fs.image_prototype("cup")) - cos(&q, &fs.image_prototype("bowl"))
        };
        assert!(gap(&near) < gap(&base), "{} vs {}", gap(&near), gap(&base));
    }
}
