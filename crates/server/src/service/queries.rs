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

    /// The query embedding for `resident`, and for text the encoder that made it.
    pub(crate) fn embedding(
        &self,
        resident: &Resident,
        input: &QueryInput,
        text: &TextOptions,
    ) -> Result<(Vec<f32>, Option<&NamedEncoder>), ServiceError> {
        match input {
            QueryInput::Embedding(e) => Ok((e.clone(), None)),
            QueryInput::Text(t) => {
                let named = self.encoder_for(resident, text.model.as_deref())?;
                named.encoder.check_dim(resident.field.dim)?;
                Ok((named.encoder.encode(t)?, Some(named)))
            }
        }
    }

    /// The warning a text query's answer carries, or under `strict` the refusal.
    pub(crate) fn check_text(
        resident: &Resident,
        encoder: Option<&NamedEncoder>,
        queries: &[f32],
        text: &TextOptions,
    ) -> Result<Option<String>, ServiceError> {
        let Some(encoder) = encoder else {
            return Ok(None);
        };
        let warning = query::encoder_warning(
            query::score_summary(&resident.field, queries)?,
            resident.meta.feature_encoder.as_ref(),
            &encoder.identity,
        );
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

    /// [`Service::select`] on a resident scene or edit; ranked by relevancy against
    /// `negatives` (phrases, encoded with the query's encoder) when given.
    pub fn select_in(
        &self,
        resident: Arc<Resident>,
        input: &QueryInput,
        mode: SelectMode,
        negatives: Option<&[String]>,
        text: &TextOptions,
    ) -> Result<Answer<Selection>, ServiceError> {
        if let Some(phrases) = negatives {
            query::check_negative_phrases(phrases)?;
        }
        let (q, encoder) = self.embedding(&resident, input, text)?;
        let index = resident.cluster_index();
        let selection = match negatives {
            Some(phrases) => {
                let named = self.encoder_for(&resident, text.model.as_deref())?;
                let dim = resident.field.dim;
                named.encoder.check_dim(dim)?;
                let embeddings = named.encoder.encode_batch(phrases)?;
                let negatives = query::Negatives::new(phrases.to_vec(), &embeddings, dim)?;
                query::select_relevant(&resident.field, Some(index), &q, mode, &negatives)?
            }
            None => query::select_indexed(&resident.field, index, &q, mode)?,
        };
        let warning = Self::check_text(&resident, encoder, &q, text)?;
        Ok(Answer {
            encoder: encoder.map(|e| e.identity.clone()),
            resident,
            value: selection,
            warning,
        })
    }

    /// Labels per Gaussian for `classes` (each a text or an embedding).
    pub fn segment(
        &self,
        id: &str,
        classes: &[QueryInput],
        text: &TextOptions,
    ) -> Result<Answer<Vec<i32>>, ServiceError> {
        self.segment_in(self.resident(id)?, classes, text)
    }

    /// [`Service::segment`] on a resident scene or edit.
    pub fn segment_in(
        &self,
        resident: Arc<Resident>,
        classes: &[QueryInput],
        text: &TextOptions,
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
        let dim = resident.field.dim;
        let mut rows = Vec::with_capacity(classes.len() * dim);
        let mut text_encoder = None;
        for (i, c) in classes.iter().enumerate() {
            let (e, encoder) = self.embedding(&resident, c, text)?;
            if e.len() != dim {
                return Err(ServiceError::DimensionMismatch(format!(
                    "class {i} has dimension {}, the scene's features have dimension {dim}",
                    e.len()
                )));
            }
            text_encoder = text_encoder.or(encoder);
            rows.extend(e);
        }
        let labels = query::segment(&resident.field, &rows, classes.len())?;
        let warning = match text_encoder {
            Some(_) => Self::check_text(&resident, text_encoder, &rows, text)?,
            None => None,
        };
        Ok(Answer {
            encoder: text_encoder.map(|e| e.identity.clone()),
            resident,
            value: labels,
            warning,
        })
    }
}
