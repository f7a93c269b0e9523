//! The one query pipeline the CLI and the server share: a question (an embedding or a text, a
//! selection rule, optional negative phrases) is embedded through a [`TextEmbedder`], scored
//! once against every cluster, and answered with the selection, how the query scored, and for
//! a text the warning its encoder deserves. Whether a warning refuses the answer (`--strict`,
//! `strict=true`) and how it is shown is the caller's.

use super::error::QueryError;
use super::matching::{match_test, negatives_margin, MatchTest};
use super::relevancy::{
    check_negative_phrases, relevancy_from_cosines, Negatives, CANONICAL_NEGATIVES,
};
use super::score::{
    class_cosines, cluster_scores, encoder_warning, scene_encoder_warning, ScoreSummary,
};
use super::segment::{labels_from_cosines, labels_of_matching};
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
    /// Whether the encoder answers only scenes whose features record it: the random-weight
    /// test encoder, unless its user allowed it, says yes (a real scene queried with it gets
    /// noise for every answer).
    fn only_its_own_scenes(&self) -> bool {
        false
    }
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
    /// Select the best clusters even when the query matches nothing ([`match_test`]); else
    /// such a query's selection is empty.
    pub always_select: bool,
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
    /// Whether the query names anything in the scene ([`match_test`]), for a selection or an
    /// embedding; `None` for a segmentation (each cluster is judged there) and when no
    /// cluster owns a Gaussian.
    pub match_test: Option<MatchTest>,
}

/// A query's embedding, and for a text the encoder that made it.
pub type Embedded = (Vec<f32>, Option<FeatureEncoder>);

/// The embedding of `asked` for a scene of dimension `dim` whose features record `scene`, and
/// for a text the encoder that made it. An embedding is returned as given (it is checked where
/// it is scored). A text is refused when the encoder answers only its own scenes and the
/// scene does not record it ([`TextEmbedder::only_its_own_scenes`]).
pub fn embed<E: TextEmbedder>(
    asked: Asked<'_>,
    dim: usize,
    scene: Option<&FeatureEncoder>,
    encoder: Option<&E>,
) -> Result<Embedded, AnswerError<E::Error>> {
    match asked {
        Asked::Embedding(e) => Ok((e.to_vec(), None)),
        Asked::Text(t) => {
            if t.trim().is_empty() {
                return Err(QueryError::EmptyText.into());
            }
            let encoder = encoder.ok_or(AnswerError::NoEncoder)?;
            // A wrong dimension is the more basic fault: named first.
            encoder.check_dim(dim).map_err(AnswerError::Encoder)?;
            check_scene_space(scene, encoder)?;
            let embedding = encoder.embed(t).map_err(AnswerError::Encoder)?;
            Ok((embedding, Some(encoder.feature_encoder())))
        }
    }
}

/// Refuses a text for an encoder that answers only its own scenes when the scene's features
/// record another encoder, or none.
fn check_scene_space<E: TextEmbedder>(
    scene: Option<&FeatureEncoder>,
    encoder: &E,
) -> Result<(), QueryError> {
    if !encoder.only_its_own_scenes() {
        return Ok(());
    }
    let own = encoder.feature_encoder();
    let recorded = scene.is_some_and(|s| match (&s.xxh3, &own.xxh3) {
        (Some(a), Some(b)) => a == b,
        _ => s.name == own.name,
    });
    if recorded {
        Ok(())
    } else {
        Err(QueryError::TestEncoder {
            scene: scene.map(|s| s.name.clone()),
        })
    }
}

/// The scale of the "no match" test on `field` ([`negatives_margin`]): the canonical negatives'
/// margins, encoded by `encoder`; `None` (not judged) without an encoder of the field's
/// dimension.
fn match_scale<E: TextEmbedder>(
    field: &Field,
    encoder: Option<&E>,
) -> Result<Option<f32>, AnswerError<E::Error>> {
    // An encoder of another dimension cannot say anything of this field's clusters (an
    // embedding query beside it is not refused for that): not judged.
    let Some(encoder) = encoder.filter(|e| e.check_dim(field.dim).is_ok()) else {
        return Ok(None);
    };
    let phrases = CANONICAL_NEGATIVES.map(String::from);
    let rows = encoder
        .embed_batch(&phrases)
        .map_err(AnswerError::Encoder)?;
    let cosines = rows
        .iter()
        .map(|r| cluster_scores(field, r))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(negatives_margin(field, &cosines))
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
    let (query, used) = embed(question.asked, field.dim, scene, encoder)?;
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
    let verdict = match_test(field, &cosines, match_scale(field, encoder)?);
    let selection = if verdict.is_some_and(|v| !v.matched) && !question.always_select {
        Selection::default()
    } else {
        match &negatives {
            Some(n) => {
                let relevancy = relevancy_from_cosines(field, &cosines, n)?;
                select_scored(field, index, &relevancy, question.mode)?
            }
            None => select_scored(field, index, &cosines, question.mode)?,
        }
    };
    let summary = used
        .as_ref()
        .and_then(|_| ScoreSummary::of(field, &cosines));
    let mut answer = finish(selection, summary, scene, used)?;
    if verdict.is_some_and(|v| !v.matched) && !question.always_select {
        // The empty answer says "no match"; an "implausible score" warning would blame the
        // encoder for it. (Asked for its best clusters anyway, the user hears both.)
        answer.warning = answer
            .encoder
            .as_ref()
            .and_then(|e| scene_encoder_warning(scene, e));
    }
    Ok(Answer {
        match_test: verdict,
        ..answer
    })
}

/// Answers a segmentation: each cluster takes the class (an embedding or a text each) whose
/// embedding is most similar to its feature, each Gaussian its cluster's class
/// ([`super::NO_LABEL`] for none). Unless `label_all`, a cluster keeps its class only when it
/// stands out for that class as a matching query's best cluster does (the "no match" test,
/// [`super::matching`]); the others are "none". One cosine per class and cluster serves the
/// labels and the summary of the most confident class.
pub fn answer_segment<E: TextEmbedder>(
    field: &Field,
    scene: Option<&FeatureEncoder>,
    classes: &[Asked<'_>],
    encoder: Option<&E>,
    label_all: bool,
) -> Result<Answer<Vec<i32>>, AnswerError<E::Error>> {
    let dim = field.dim;
    let mut rows = Vec::with_capacity(classes.len() * dim);
    let mut used = None;
    for (index, class) in classes.iter().enumerate() {
        let (embedding, encoder) = embed(*class, dim, scene, encoder)?;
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
    let labels = if label_all {
        labels_from_cosines(field, &cosines)
    } else {
        labels_of_matching(field, &cosines, match_scale(field, encoder)?)
    };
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
        match_test: None,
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
    let (embedding, used) = embed(asked, field.dim, scene, encoder)?;
    let cosines = cluster_scores(field, &embedding)?;
    let summary = used
        .as_ref()
        .and_then(|_| ScoreSummary::of(field, &cosines));
    Ok(Answer {
        match_test: match_test(field, &cosines, match_scale(field, encoder)?),
        ..finish(embedding, summary, scene, used)?
    })
}

#[cfg(test)]
mod tests {
    use super::super::tests::random_field;
    use super::super::{
        cluster_scores, encoder_warning, segment, select, select_relevant, NO_LABEL,
    };
    use super::*;
    use std::cell::Cell;

    /// A deterministic stand-in encoder: a text's embedding is a pseudo-random vector seeded
    /// by its bytes; counts how often it is asked.
    struct FakeEncoder {
        dim: usize,
        calls: Cell<usize>,
        /// Answers only scenes that record it (as the test encoder does).
        own_only: bool,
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
        fn only_its_own_scenes(&self) -> bool {
            self.own_only
        }
    }

    fn fake(dim: usize) -> FakeEncoder {
        FakeEncoder {
            dim,
            calls: Cell::new(0),
            own_only: false,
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
                always_select: true,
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
            always_select: true,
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
        let got = answer_segment(&field, None, &classes, Some(&encoder), true).unwrap();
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
        let err = answer_segment(&field, None, &mixed, Some(&encoder), true).unwrap_err();
        assert_eq!(
            err.to_string(),
            "class 1 has dimension 8, the scene's features have dimension 16"
        );
    }

    /// A field of `clusters` clusters (10 Gaussians each, dimension 64): cluster 0's feature is
    /// `target`, the others random.
    fn field_with_target(clusters: usize, target: &[f32]) -> Field {
        let mut field = random_field(10 * clusters, clusters, 64, 21);
        field.cluster_ids = (0..10 * clusters).map(|i| (i / 10) as u16).collect();
        field.cluster_sizes = vec![10; clusters];
        let norm = target.iter().map(|v| v * v).sum::<f32>().sqrt();
        for (slot, v) in field.cluster_features[..64].iter_mut().zip(target) {
            *slot = v / norm;
        }
        field
    }

    #[test]
    fn a_query_that_matches_nothing_selects_nothing_unless_asked_to() {
        let encoder = fake(64);
        let chair = encoder.embed("chair").unwrap();
        let field = field_with_target(40, &chair);
        let ask = |asked, always_select| {
            let question = Question {
                asked,
                mode: SelectMode::Multi { delta: 0.05 },
                negatives: None,
                always_select,
            };
            answer(&field, None, None, &question, Some(&encoder)).unwrap()
        };
        let hit = ask(Asked::Text("chair"), false);
        let verdict = hit.match_test.unwrap();
        assert!(
            verdict.matched && verdict.score.unwrap() > 3.0,
            "{verdict:?}"
        );
        assert_eq!(hit.value.clusters[0].id, 0);
        assert!(!hit.value.indices.is_empty());

        // A direction orthogonal to the chair's: every cluster scores as chance has it.
        let norm_sq: f32 = chair.iter().map(|v| v * v).sum();
        let elsewhere: Vec<f32> = (0..64)
            .map(|i| f32::from(i == 3) - chair[3] * chair[i] / norm_sq)
            .collect();
        let miss = ask(Asked::Embedding(&elsewhere), false);
        let verdict = miss.match_test.unwrap();
        assert!(!verdict.matched, "no cluster stands out: {verdict:?}");
        assert_eq!(miss.value, Selection::default());
        let forced = ask(Asked::Embedding(&elsewhere), true);
        assert_eq!(forced.match_test, miss.match_test);
        assert!(!forced.value.clusters.is_empty());
    }

    #[test]
    fn segmentation_leaves_clusters_that_match_no_class_unlabelled() {
        let encoder = fake(64);
        let chair = encoder.embed("chair").unwrap();
        let field = field_with_target(40, &chair);
        let classes = [Asked::Text("chair"), Asked::Text("table")];
        let judged = answer_segment(&field, None, &classes, Some(&encoder), false).unwrap();
        let all = answer_segment(&field, None, &classes, Some(&encoder), true).unwrap();
        assert!(
            judged.value[..10].iter().all(|&l| l == 0),
            "the chair cluster"
        );
        assert!(all.value.iter().all(|&l| l == 0 || l == 1));
        let unlabelled = judged.value.iter().filter(|&&l| l == NO_LABEL).count();
        assert!(
            unlabelled >= 10 * 38,
            "the random clusters are neither chair nor table: {unlabelled} unlabelled"
        );
        for (j, a) in judged.value.iter().zip(&all.value) {
            assert!(*j == NO_LABEL || j == a, "a kept label is the plain one");
        }
    }

    #[test]
    fn an_empty_or_blank_text_is_refused_before_it_is_encoded() {
        let encoder = fake(16);
        let field = random_field(500, 20, 16, 3);
        for text in ["", "  \t\n"] {
            let question = Question {
                asked: Asked::Text(text),
                mode: SelectMode::Top1,
                negatives: None,
                always_select: false,
            };
            let err = answer(&field, None, None, &question, Some(&encoder)).unwrap_err();
            assert!(
                matches!(err, AnswerError::Query(QueryError::EmptyText)),
                "{err}"
            );
            let classes = [Asked::Text("chair"), Asked::Text(text)];
            let err = answer_segment(&field, None, &classes, Some(&encoder), false).unwrap_err();
            assert!(
                matches!(err, AnswerError::Query(QueryError::EmptyText)),
                "{err}"
            );
        }
        assert_eq!(encoder.calls.get(), 2, "only the two chairs were encoded");
    }

    #[test]
    fn the_test_encoder_refuses_a_scene_that_does_not_record_it() {
        let encoder = FakeEncoder {
            own_only: true,
            ..fake(16)
        };
        let field = random_field(500, 20, 16, 3);
        let question = Question {
            asked: Asked::Text("chair"),
            mode: SelectMode::Top1,
            negatives: None,
            always_select: false,
        };
        let other = FeatureEncoder {
            name: "ViT-B-16".into(),
            dim: 16,
            xxh3: Some("0ther".into()),
            image: None,
        };
        for scene in [None, Some(&other)] {
            let err = answer(&field, None, scene, &question, Some(&encoder)).unwrap_err();
            assert!(
                matches!(err, AnswerError::Query(QueryError::TestEncoder { .. })),
                "{err}"
            );
            assert!(err.to_string().contains("fetch-clip.sh"), "{err}");
            let err =
                answer_embedding(&field, scene, Asked::Text("chair"), Some(&encoder)).unwrap_err();
            assert!(matches!(
                err,
                AnswerError::Query(QueryError::TestEncoder { .. })
            ));
            let err = answer_segment(
                &field,
                scene,
                &[Asked::Text("chair")],
                Some(&encoder),
                false,
            )
            .unwrap_err();
            assert!(matches!(
                err,
                AnswerError::Query(QueryError::TestEncoder { .. })
            ));
        }
        let own = encoder.feature_encoder();
        assert!(answer(&field, None, Some(&own), &question, Some(&encoder)).is_ok());
        let embedding = encoder.embed("chair").unwrap();
        let by_embedding = Question {
            asked: Asked::Embedding(&embedding),
            ..question
        };
        assert!(
            answer(&field, None, None, &by_embedding, Some(&encoder)).is_ok(),
            "an embedding query is the caller's own numbers: never refused"
        );
    }
}
