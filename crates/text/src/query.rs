//! The encoder in the query pipeline (feature `query`): what `lightsplat_core::query::answer`
//! asks of a text encoder, answered by [`TextEncoder`] itself, so the CLI and the server embed
//! and record a text query one way.

use lightsplat_core::query::TextEmbedder;
use lightsplat_core::scene::FeatureEncoder;

use crate::{TextEncoder, TextError};

impl TextEmbedder for TextEncoder {
    type Error = TextError;

    fn feature_encoder(&self) -> FeatureEncoder {
        let id = self.identity();
        FeatureEncoder {
            name: id.name.clone(),
            dim: id.dim,
            xxh3: Some(id.xxh3.clone()),
            image: None,
        }
    }

    fn check_dim(&self, dim: usize) -> Result<(), TextError> {
        TextEncoder::check_dim(self, dim)
    }

    fn embed(&self, text: &str) -> Result<Vec<f32>, TextError> {
        self.encode(text)
    }

    fn embed_batch(&self, texts: &[String]) -> Result<Vec<Vec<f32>>, TextError> {
        self.encode_batch(texts)
    }

    fn only_its_own_scenes(&self) -> bool {
        TextEncoder::only_its_own_scenes(self)
    }
}
