//! The one query pipeline the CLI and the server share: a question (an embedding or a text, a
//! selection rule, optional negative phrases) is embedded through a [`TextEmbedder`], scored
//! once against every cluster, and answered with the selection, how the query scored, and for
//! a text the warning its encoder deserves. Whether a warning refuses the answer (`--strict`,
//! `strict=true`) and how it is shown is the caller's.

use super::error::QueryError;
use super::relevancy::{check_negative_phrases, relevancy_from_cosines, Negatives};
use super::score::{class_cosines, cluster_scores, encoder_warning, ScoreSummary};
use super::segment::labels_from_cosines;
use super::select::{check_mode, select_scored, ClusterIndex, SelectMode, Selection};
use crate::field::Field;
use crate::scene::FeatureEncoder;

/// What a query is: numbers given by the caller, or a text for the encoder.
#[derive(Debug, Clone, Copy)]
pub enum Asked<'a> {
    Embedding(&'a [f32]),
    Text(&'a str),
}

/// A text encoder as the pipeline uses it. `lightsplat-text` implements it for its
/// `TextEncoder` (feature `query`); the errors stay the encoder's own, so each caller maps
/// them as it maps the encoder's errors elsewhere.
pub trait TextEmbedder {
    type Error;
    /// The encoder as a scene records it (name, dimension, content hash).
    fn feature_encoder(&self) -> FeatureEncoder;
    /// Refuses a scene whose features have another dimension than the encoder's.
    fn check_dim(&self, dim: usize) -> Result<(), Self::Error>;
    fn embed(&self, text: &str) -> Result<Vec<f32>, Self::Error>;
    fn embed_batch(&self, texts: &[String]) -> Result<Vec<Vec<f32>>, Self::Error>;
}

#[derive(Debug, thiserror::Error)]
pub enum AnswerError<E> {
    #[error(transparent)]
    Query(#[from] QueryError),
    /// The text encoder's own error.
    #[error(transparent)]
    Encoder(E),
    /// A text or negative phrases were asked without an encoder (a caller's bug: see
    /// [`Question::needs_encoder`]).
    #[error("this query needs a text encoder and none was given")]
    NoEncoder,
}

/// A selection query.
#[derive(Debug, Clone, Copy)]
pub struct Question<'a> {
    pub asked: Asked<'a>,
    pub mode: SelectMode,
    /// Rank by relevancy against these phrases (encoded with the query's encoder) instead of
    /// by cosine.
    pub negatives: Option<&'a [String]>,
}

impl Question<'_> {
    /// Whether answering needs a text encoder: a text, or negatives to encode.
    pub fn needs_encoder(&self) -> bool {
        matches!(self.asked, Asked::Text(_)) || self.negatives.is_some()
    }

    /// What is refused before anything is encoded: the negatives list.
    pub fn check(&self) -> Result<(), QueryError> {
        match self.negatives {
            Some(phrases) => check_negative_phrases(phrases),
            None => Ok(()),
        }
    }
}

/// A query's answer and what it says of the query.
#[derive(Debug, Clone, PartialEq)]
pub struct Answer<T> {
    pub value: T,
    /// For a text, how the query (for a segmentation: its most confident class) scored by
    /// cosine, which its warning is judged on; `None` for an embedding (nothing is judged, so
    /// nothing is summed up) and when no cluster owns a Gaussian.
    pub summary: Option<ScoreSummary>,
    /// The encoder that made a text query's embedding; `None` for an embedding.
    pub encoder: Option<FeatureEncoder>,
    /// Why the answer deserves a warning ([`encoder_warning`]); only for a text.
    pub warning: Option<String>,
}

/// A query's embedding, and for a text the encoder that made it.
pub type Embedded = (Vec<f32>, Option<FeatureEncoder>);

/// The embedding of `asked` for a scene of dimension `dim`, and for a text the encoder that
/// made it. An embedding is returned as given (it is checked where it is scored).
pub fn embed<E: TextEmbedder>(
    asked: Asked<'_>,
    dim: usize,
    encoder: Option<&E>,
) -> Result<Embedded, AnswerError<E::Error>> {
    match asked {
        Asked::Embedding(e) => Ok((e.to_vec(), None)),
        Asked::Text(t) => {
            let encoder = encoder.ok_or(AnswerError::NoEncoder)?;
            encoder.check_dim(dim).map_err(AnswerError::Encoder)?;
            let embedding = encoder.embed(t).map_err(AnswerError::Encoder)?;
            Ok((embedding, Some(encoder.feature_encoder())))
        }
    }
}

/// Answers a selection query on `field` (through `index` when the caller keeps one; the
/// selection is the same). `scene` is the encoder the scene's features record. The cosine of
/// the query against every cluster is computed once: the selection, its relevancy (with
/// negatives) and the score summary all come from it.
pub fn answer<E: TextEmbedder>(
    field: &Field,
    index: Option<&ClusterIndex>,
    scene: Option<&FeatureEncoder>,
    question: &Question<'_>,
    encoder: Option<&E>,
) -> Result<Answer<Selection>, AnswerError<E::Error>> {
    question.check()?;
    let (query, used) = embed(question.asked, field.dim, encoder)?;
    let negatives = match question.negatives {
        Some(phrases) => {
            let encoder = encoder.ok_or(AnswerError::NoEncoder)?;
            encoder.check_dim(field.dim).map_err(AnswerError::Encoder)?;
            let rows = encoder.embed_batch(phrases).map_err(AnswerError::Encoder)?;
            Some(Negatives::new(phrases.to_vec(), &rows, field.dim)?)
        }
        None => None,
    };
    check_mode(question.mode)?;
    let cosines = cluster_scores(field, &query)?;
    let selection = match &negatives {
        Some(n) => {
            let relevancy = relevancy_from_cosines(field, &cosines, n)?;
            select_scored(field, index, &relevancy, question.mode)?
        }
        None => select_scored(field, index, &cosines, question.mode)?,
    };
    let summary = used
        .as_ref()
        .and_then(|_| ScoreSummary::of(field, &cosines));
    finish(selection, summary, scene, used)
}

/// Answers a segmentation: each cluster takes the class (an embedding or a text each) whose
/// embedding is most similar to its feature, each Gaussian its cluster's class
/// ([`super::NO_LABEL`] for none). One cosine per class and cluster serves the labels and the
/// summary of the most confident class.
pub fn answer_segment<E: TextEmbedder>(
    field: &Field,
    scene: Option<&FeatureEncoder>,
    classes: &[Asked<'_>],
    encoder: Option<&E>,
) -> Result<Answer<Vec<i32>>, AnswerError<E::Error>> {
    let dim = field.dim;
    let mut rows = Vec::with_capacity(classes.len() * dim);
    let mut used = None;
    for (index, class) in classes.iter().enumerate() {
        let (embedding, encoder) = embed(*class, dim, encoder)?;
        if embedding.len() != dim {
            return Err(QueryError::ClassDimension {
                index,
                found: embedding.len(),
                expected: dim,
            }
            .into());
        }
        used = used.or(encoder);
        rows.extend(embedding);
    }
    let cosines = class_cosines(field, &rows, classes.len())?;
    let labels = labels_from_cosines(field, &cosines);
    let summary = used
        .as_ref()
        .and_then(|_| ScoreSummary::most_confident(field, &cosines));
    finish(labels, summary, scene, used)
}

/// The warning a text query's answer carries (`None` for an embedding), from its summary.
fn finish<T, E>(
    value: T,
    summary: Option<ScoreSummary>,
    scene: Option<&FeatureEncoder>,
    encoder: Option<FeatureEncoder>,
) -> Result<Answer<T>, AnswerError<E>> {
    let warning = match &encoder {
        Some(e) => {
            let summary = summary.ok_or(QueryError::EmptyField)?;
            encoder_warning(summary, scene, e)
        }
        None => None,
    };
    Ok(Answer {
        value,
        summary,
        encoder,
        warning,
    })
}

/// The embedding of `asked` with, for a text, the warning it deserves on `field`: for a caller
/// that selects later (an edit records its selector and selects when it is applied).
pub fn answer_embedding<E: TextEmbedder>(
    field: &Field,
    scene: Option<&FeatureEncoder>,
    asked: Asked<'_>,
    encoder: Option<&E>,
) -> Result<Answer<Vec<f32>>, AnswerError<E::Error>> {
    let (embedding, used) = embed(asked, field.dim, encoder)?;
    let summary = match &used {
        Some(_) => ScoreSummary::of(field, &cluster_scores(field, &embedding)?),
        None => None,
    };
    finish(embedding, summary, scene, used)
}

#[cfg(test)]
mod tests {
    use super::super::tests::random_field;
    use super::super::{cluster_scores, encoder_warning, segment, select, select_relevant};
    use super::*;
    use std::cell::Cell;

    /// A deterministic stand-in encoder: a text's embedding is a pseudo-random vector seeded
    /// by its bytes; counts how often it is asked.
    struct FakeEncoder {
        dim: usize,
        calls: Cell<usize>,
    }

    impl TextEmbedder for FakeEncoder {
        type Error = String;
        fn feature_encoder(&self) -> FeatureEncoder {
            FeatureEncoder {
                name: "fake".into(),
                dim: self.dim,
                xxh3: Some("f00".into()),
                image: None,
            }
        }
        fn check_dim(&self, dim: usize) -> Result<(), String> {
            (dim == self.dim)
                .then_some(())
                .ok_or(format!("fake is {}, scene {dim}", self.dim))
        }
        fn embed(&self, text: &str) -> Result<Vec<f32>, String> {
            self.calls.set(self.calls.get() + 1);
            let mut state = text
                .bytes()
                .fold(7u64, |h, b| h.wrapping_mul(31) ^ b as u64);
            Ok((0..self.dim)
                .map(|_| {
                    state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
                    ((state >> 33) as f32 / u32::MAX as f32) - 0.25
                })
                .collect())
        }
        fn embed_batch(&self, texts: &[String]) -> Result<Vec<Vec<f32>>, String> {
            texts.iter().map(|t| self.embed(t)).collect()
        }
    }

    fn fake(dim: usize) -> FakeEncoder {
        FakeEncoder {
            dim,
            calls: Cell::new(0),
        }
    }

    #[test]
    fn a_text_answer_is_the_selection_summary_and_warning_of_its_embedding() {
        let field = random_field(3000, 40, 16, 5);
        let encoder = fake(16);
        let scene = FeatureEncoder {
            name: "other".into(),
            dim: 16,
            xxh3: Some("0ther".into()),
            image: None,
        };
        for mode in [SelectMode::Top1, SelectMode::Multi { delta: 0.1 }] {
            let question = Question {
                asked: Asked::Text("a red mug"),
                mode,
                negatives: None,
            };
            let got = answer(&field, None, Some(&scene), &question, Some(&encoder)).unwrap();
            let embedding = encoder.embed("a red mug").unwrap();
            assert_eq!(got.value, select(&field, &embedding, mode).unwrap());
            let summary = ScoreSummary::of(&field, &cluster_scores(&field, &embedding).unwrap());
            assert_eq!(got.summary, summary);
            assert_eq!(got.encoder, Some(encoder.feature_encoder()));
            let warning =
                encoder_warning(summary.unwrap(), Some(&scene), &encoder.feature_encoder());
            assert!(
                warning.is_some(),
                "another encoder than the scene's is warned of"
            );
            assert_eq!(got.warning, warning);
        }
    }

    #[test]
    fn negatives_rank_by_relevancy_and_an_embedding_needs_no_encoder() {
        let field = random_field(2000, 30, 16, 9);
        let encoder = fake(16);
        let query = encoder.embed("chair").unwrap();
        let phrases: Vec<String> = vec!["object".into(), "stuff".into()];
        let question = Question {
            asked: Asked::Embedding(&query),
            mode: SelectMode::Multi { delta: 0.05 },
            negatives: Some(&phrases),
        };
        assert!(question.needs_encoder());
        let got = answer(&field, None, None, &question, Some(&encoder)).unwrap();
        let rows = encoder.embed_batch(&phrases).unwrap();
        let negatives = Negatives::new(phrases.clone(), &rows, 16).unwrap();
        let want = select_relevant(&field, None, &query, question.mode, &negatives).unwrap();
        assert_eq!(got.value, want);
        assert_eq!((got.encoder, got.warning), (None, None));

        let plain = Question {
            negatives: None,
            ..question
        };
        assert!(!plain.needs_encoder());
        let got = answer::<FakeEncoder>(&field, None, None, &plain, None).unwrap();
        assert_eq!(got.value, select(&field, &query, plain.mode).unwrap());
        let text = Question {
            asked: Asked::Text("chair"),
            ..plain
        };
        let err = answer::<FakeEncoder>(&field, None, None, &text, None).unwrap_err();
        assert!(matches!(err, AnswerError::NoEncoder), "{err}");
        let wrong = fake(8);
        let err = answer(&field, None, None, &text, Some(&wrong)).unwrap_err();
        assert!(matches!(err, AnswerError::Encoder(_)), "{err}");
    }

    #[test]
    fn a_segmentation_answer_labels_as_segment_does_and_names_a_wrong_class() {
        let field = random_field(2500, 25, 16, 11);
        let encoder = fake(16);
        let names = ["cup", "table", "floor"];
        let classes: Vec<Asked> = names.iter().map(|n| Asked::Text(n)).collect();
        let got = answer_segment(&field, None, &classes, Some(&encoder)).unwrap();
        assert_eq!(encoder.calls.get(), 3, "each class is embedded once");
        let rows: Vec<f32> = names
            .iter()
            .flat_map(|n| encoder.embed(n).unwrap())
            .collect();
        assert_eq!(got.value, segment(&field, &rows, 3).unwrap());
        let best = names
            .iter()
            .map(|n| {
                let e = encoder.embed(n).unwrap();
                ScoreSummary::of(&field, &cluster_scores(&field, &e).unwrap()).unwrap()
            })
            .fold(None::<ScoreSummary>, |o, s| match o {
                Some(o) if o.best >= s.best => Some(o),
                _ => Some(s),
            });
        assert_eq!(got.summary, best);

        let short = [0.5f32; 8];
        let mixed = [Asked::Text("cup"), Asked::Embedding(&short)];
        let err = answer_segment(&field, None, &mixed, Some(&encoder)).unwrap_err();
        assert_eq!(
            err.to_string(),
            "class 1 has dimension 8, the scene's features have dimension 16"
        );
    }
}
