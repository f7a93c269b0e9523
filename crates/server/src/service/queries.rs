//! Queries on a resident scene or kept edit: the text encoders, embeddings, selections and
//! segmentations.

use super::{Answer, NamedEncoder, QueryInput, Resident, Service, ServiceError, TextOptions};
use lightsplat_core::query::{self, SelectMode, Selection};
use lightsplat_text::TextEncoder;
use std::sync::Arc;

impl Service {
    /// The scene `id`, or its kept edit `eid`, in memory (an edit's field is loaded on use
    /// and counts against the resident budget like a scene's).
    pub fn target(&self, id: &str, eid: Option<&str>) -> Result<Arc<Resident>, ServiceError> {
        match eid {
            None => self.resident(id),
            Some(eid) => {
                // The scene must still be there (and ready) for its edits to be.
                self.resident(id)?;
                let entry = self.edit(id, eid)?;
                let was_loaded = entry.loaded().is_some();
                let resident = entry
                    .resident()
                    .map_err(|e| ServiceError::Internal(format!("loading edit {eid}: {e}")))?;
                if !was_loaded {
                    self.enforce_resident_budget(Some(&resident));
                }
                Ok(resident)
            }
        }
    }

    pub fn backend_name(&self) -> String {
        self.backend.name()
    }

    /// The default text encoder (the first given).
    pub fn encoder(&self) -> Result<&Arc<TextEncoder>, ServiceError> {
        self.encoders()
            .and_then(|e| {
                e.first()
                    .ok_or_else(|| ServiceError::EncoderUnavailable("none".into()))
            })
            .map(|e| &e.encoder)
    }

    pub(super) fn encoders(&self) -> Result<&[NamedEncoder], ServiceError> {
        self.encoders
            .as_deref()
            .map_err(|e| ServiceError::EncoderUnavailable(e.clone()))
    }

    /// (name, dimension) of every encoder, or why there are none: for /readyz.
    pub fn encoder_status(&self) -> Result<Vec<(String, usize)>, String> {
        self.encoders
            .as_ref()
            .map(|list| {
                list.iter()
                    .map(|e| (e.name.clone(), e.encoder.dim()))
                    .collect()
            })
            .map_err(|e| e.clone())
    }

    /// The encoder for a text query on `resident`: the one named, else the one the scene's
    /// features record (same content hash, else same name), else the default.
    pub(super) fn encoder_for(
        &self,
        resident: &Resident,
        model: Option<&str>,
    ) -> Result<&NamedEncoder, ServiceError> {
        let list = self.encoders()?;
        if let Some(name) = model {
            return list.iter().find(|e| e.name == name).ok_or_else(|| {
                ServiceError::InvalidInput(format!(
                    "no text encoder named {name:?}; this server has {}",
                    list.iter()
                        .map(|e| e.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            });
        }
        if let Some(scene) = &resident.meta.feature_encoder {
            let by_hash = scene
                .xxh3
                .as_ref()
                .and_then(|h| list.iter().find(|e| e.identity.xxh3.as_ref() == Some(h)));
            if let Some(e) = by_hash.or_else(|| list.iter().find(|e| e.identity.name == scene.name))
            {
                return Ok(e);
            }
        }
        Ok(&list[0])
    }

    /// The encoder a question needs, if it needs one ([`query::Question::needs_encoder`]):
    /// a server without encoders still answers embeddings.
    fn encoder_if(
        &self,
        needed: bool,
        resident: &Resident,
        text: &TextOptions,
    ) -> Result<Option<&TextEncoder>, ServiceError> {
        if !needed {
            return Ok(None);
        }
        let named = self.encoder_for(resident, text.model.as_deref())?;
        Ok(Some(&*named.encoder))
    }

    /// The query embedding for `resident` with the warning a text's answer carries (or under
    /// `strict` its refusal) and whether it names anything in the scene: for an edit, which
    /// selects when it is applied.
    pub(crate) fn checked_embedding(
        &self,
        resident: &Resident,
        input: &QueryInput,
        text: &TextOptions,
    ) -> Result<(Vec<f32>, Option<String>, bool), ServiceError> {
        let asked = input.asked();
        let encoder = self.encoder_if(matches!(asked, query::Asked::Text(_)), resident, text)?;
        let answer = query::answer_embedding(
            &resident.field,
            resident.meta.feature_encoder.as_ref(),
            asked,
            encoder,
        )?;
        let matched = answer.match_test.is_none_or(|m| m.matched);
        Ok((
            answer.value,
            Self::refuse_if_strict(answer.warning, text)?,
            matched,
        ))
    }

    /// The pipeline's answer on `resident` as the service gives it: its warning, or under
    /// `strict` the refusal it becomes.
    fn served<T>(
        resident: Arc<Resident>,
        answer: query::Answer<T>,
        text: &TextOptions,
    ) -> Result<Answer<T>, ServiceError> {
        Ok(Answer {
            warning: Self::refuse_if_strict(answer.warning, text)?,
            encoder: answer.encoder,
            resident,
            value: answer.value,
            match_test: answer.match_test,
        })
    }

    /// A warning, or under `strict` the refusal it becomes.
    fn refuse_if_strict(
        warning: Option<String>,
        text: &TextOptions,
    ) -> Result<Option<String>, ServiceError> {
        match warning {
            Some(w) if text.strict => Err(ServiceError::EncoderMismatch(w)),
            w => Ok(w),
        }
    }

    pub fn select(
        &self,
        id: &str,
        input: &QueryInput,
        mode: SelectMode,
        negatives: Option<&[String]>,
        text: &TextOptions,
    ) -> Result<Answer<Selection>, ServiceError> {
        self.select_in(self.resident(id)?, input, mode, negatives, text)
    }

    /// [`Service::select`] on a resident scene or edit, through the one query pipeline
    /// ([`query::answer`]); ranked by relevancy against `negatives` (phrases, encoded with
    /// the query's encoder) when given.
    pub fn select_in(
        &self,
        resident: Arc<Resident>,
        input: &QueryInput,
        mode: SelectMode,
        negatives: Option<&[String]>,
        text: &TextOptions,
    ) -> Result<Answer<Selection>, ServiceError> {
        let question = query::Question {
            asked: input.asked(),
            mode,
            negatives,
            always_select: text.always_select,
        };
        question.check()?;
        let encoder = self.encoder_if(question.needs_encoder(), &resident, text)?;
        let answer = query::answer(
            &resident.field,
            Some(resident.cluster_index()),
            resident.meta.feature_encoder.as_ref(),
            &question,
            encoder,
        )?;
        Self::served(resident, answer, text)
    }

    /// Labels per Gaussian for `classes` (each a text or an embedding); a cluster that no
    /// class matches is unlabelled unless `label_all`.
    pub fn segment(
        &self,
        id: &str,
        classes: &[QueryInput],
        text: &TextOptions,
        label_all: bool,
    ) -> Result<Answer<Vec<i32>>, ServiceError> {
        self.segment_in(self.resident(id)?, classes, text, label_all)
    }

    /// [`Service::segment`] on a resident scene or edit ([`query::answer_segment`]).
    pub fn segment_in(
        &self,
        resident: Arc<Resident>,
        classes: &[QueryInput],
        text: &TextOptions,
        label_all: bool,
    ) -> Result<Answer<Vec<i32>>, ServiceError> {
        if classes.is_empty() {
            return Err(ServiceError::InvalidInput("the class list is empty".into()));
        }
        let max = self.config.limits.max_classes;
        if classes.len() > max {
            return Err(ServiceError::TooLarge(format!(
                "{} classes; this server takes at most {max} per request (--max-classes)",
                classes.len()
            )));
        }
        let asked: Vec<query::Asked> = classes.iter().map(QueryInput::asked).collect();
        let needs = asked.iter().any(|a| matches!(a, query::Asked::Text(_)));
        let encoder = self.encoder_if(needs, &resident, text)?;
        let answer = query::answer_segment(
            &resident.field,
            resident.meta.feature_encoder.as_ref(),
            &asked,
            encoder,
            label_all,
        )?;
        Self::served(resident, answer, text)
    }
}
