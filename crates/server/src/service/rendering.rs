//! Renders of a resident scene or kept edit from its training cameras: the selection's alpha
//! mask, an overlay on the RGB render, the plain RGB render. Knows no HTTP.
//!
//! What a render needs is loaded once per resident and shared ([`crate::resident`]): the
//! geometry and cameras are kept (and count against the resident budget), an RGB render is
//! kept per camera; the colours an RGB render needs (the whole PLY with its SH, 248 B per
//! Gaussian at degree 3) are read for that render and dropped after it, one render at a time
//! per resident.

use std::path::PathBuf;
use std::sync::Arc;

use lightsplat_core::query::{self, Selection};
use lightsplat_core::render::{Backend, CpuBackend};
use lightsplat_core::scene::{Camera, SceneError, SceneInputs, SceneSource};

use crate::resident::{RenderData, Resident, RgbImage};
use crate::service::ServiceError;
use crate::service::{client_message, internal, open_scene, Service};

impl Service {
    /// Geometry and cameras for rendering, loaded on first use (concurrent requests share
    /// one load); a failure is reported and tried again by the next request.
    pub fn render_data(
        &self,
        id: &str,
        resident: &Arc<Resident>,
    ) -> Result<Arc<RenderData>, ServiceError> {
        if let Some(data) = resident.render_data() {
            return Ok(data);
        }
        let data = resident.render_data_or_load(|| {
            self.metrics.render_data_loads.inc();
            let input = self.backing.fetch_input(id)?;
            let load = || -> Result<RenderData, String> {
                let source = self.scene_source(id, resident).map_err(|e| e.to_string())?;
                // Geometry only: the alpha mask needs no colour.
                let gaussians = source.load_gaussians(false).map_err(|e| e.to_string())?;
                resident
                    .meta
                    .check_scene(&source.ply_path, gaussians.len())
                    .map_err(|e| e.to_string())?;
                let cameras = source.views.iter().map(|v| v.mask_camera()).collect();
                Ok(RenderData { gaussians, cameras })
            };
            load().map_err(|e| {
                internal(
                    "loading the scene for rendering",
                    client_message(&input, &e),
                )
            })
        })?;
        self.enforce_resident_budget(Some(resident));
        Ok(data)
    }

    /// The scene `resident` renders: the stored input, with an edit's PLY in place of its own.
    pub fn scene_source(&self, id: &str, resident: &Resident) -> Result<SceneSource, SceneError> {
        let input = self
            .backing
            .fetch_input(id)
            .map_err(|e| SceneError::Missing(format!("the scene's input: {e}")))?;
        let mut inputs = SceneInputs::discover(&input)?;
        inputs.ply = resident.ply.clone();
        SceneSource::open_inputs(&inputs)
    }

    /// The training camera `name` of a resident scene.
    pub fn camera(
        &self,
        id: &str,
        resident: &Arc<Resident>,
        name: &str,
    ) -> Result<Camera, ServiceError> {
        let data = self.render_data(id, resident)?;
        data.cameras
            .iter()
            .find(|c| c.name == name)
            .cloned()
            .ok_or_else(|| {
                let some: Vec<&str> = data
                    .cameras
                    .iter()
                    .take(5)
                    .map(|c| c.name.as_str())
                    .collect();
                ServiceError::InvalidInput(format!(
                    "no training camera {name:?} in this scene ({} cameras, e.g. {})",
                    data.cameras.len(),
                    some.join(", ")
                ))
            })
    }

    /// The plain RGB render of a resident scene (or edit) from a training camera, as PNG.
    pub fn render_rgb_png(
        &self,
        id: &str,
        resident: &Arc<Resident>,
        camera: &str,
    ) -> Result<Vec<u8>, ServiceError> {
        let cam = self.camera(id, resident, camera)?;
        let rgb = self.rgb_render(id, resident, &cam)?;
        lightsplat_core::image::rgb_png_bytes(cam.width, cam.height, &rgb)
            .map_err(|e| internal("encoding the PNG", e))
    }

    /// The RGB render from a training camera: kept from an earlier request, or rendered from
    /// the PLY's colours now (and kept). Requests for a resident's RGB renders take turns, so
    /// its colours are read by one of them at a time.
    fn rgb_render(
        &self,
        id: &str,
        resident: &Arc<Resident>,
        cam: &Camera,
    ) -> Result<RgbImage, ServiceError> {
        let rgb = resident.rgb_or_render(&cam.name, || {
            self.metrics.rgb_renders.inc();
            let coloured = self
                .scene_source(id, resident)
                .and_then(|s| s.load_gaussians(true))
                .map_err(|e| {
                    internal(
                        "loading the scene's colours",
                        client_message(&self.store().input_dir(id), &e),
                    )
                })?;
            CpuBackend
                .rgb(&coloured, cam, [0.0; 3])
                .map_err(|e| internal("rendering", e))
        })?;
        self.enforce_resident_budget(Some(resident));
        Ok(rgb)
    }

    /// The PLY a resident scene (or edit) renders.
    pub fn ply_path(&self, id: &str, resident: &Resident) -> Result<PathBuf, ServiceError> {
        match &resident.ply {
            Some(p) => Ok(p.clone()),
            None => {
                let input = self.backing.fetch_input(id)?;
                open_scene(&input)
                    .map(|s| s.ply_path)
                    .map_err(|e| internal("finding the scene's PLY", client_message(&input, &e)))
            }
        }
    }

    /// The selection's accumulated alpha from a training camera, as a grayscale PNG; with
    /// `overlay`, the RGB render with the selection tinted red.
    pub fn render_png(
        &self,
        id: &str,
        resident: &Arc<Resident>,
        selection: &Selection,
        camera: &str,
        overlay: bool,
    ) -> Result<Vec<u8>, ServiceError> {
        let data = self.render_data(id, resident)?;
        let cam = &self.camera(id, resident, camera)?;
        let alpha =
            query::render_selection(self.backend.as_ref(), &data.gaussians, cam, selection)?;
        let png = if overlay {
            let rgb = self.rgb_render(id, resident, cam)?;
            let tinted = query::overlay(&rgb, &alpha);
            lightsplat_core::image::rgb_png_bytes(cam.width, cam.height, &tinted)
        } else {
            lightsplat_core::image::gray_png_bytes(cam.width, cam.height, &alpha)
        };
        png.map_err(|e| internal("encoding the PNG", e))
    }
}

/// Where a scene's (or edit's) `.splat` for the viewer is kept: beside its PLY.
pub fn splat_cache_path(ply: &std::path::Path) -> PathBuf {
    ply.with_extension("view.splat")
}

impl Service {
    /// Writes `target` (the `.splat` cache of scene `id`, or of its edit `eid`) from `ply`
    /// once: into `staging/`, then renamed into place unless the scene or edit was deleted
    /// meanwhile (nothing is left in staging on an error or a cancel).
    pub fn write_splat_cache(
        &self,
        id: &str,
        eid: Option<&str>,
        ply: &std::path::Path,
        target: &std::path::Path,
        cancel: &lightsplat_core::cancel::Cancel,
    ) -> Result<(), ServiceError> {
        if target.is_file() {
            return Ok(()); // another request wrote it while this one waited
        }
        // Removed on every way out but the rename.
        let tmp = tempfile::TempPath::try_from_path(
            self.store()
                .staging_dir()
                .join(format!("{}.splat", crate::store::new_id())),
        )
        .map_err(|e| ServiceError::Internal(format!("staging the .splat: {e}")))?;
        lightsplat_core::edit::write_splat(ply, &tmp, cancel)?;
        self.in_scene_dir(id, || {
            if let Some(e) = eid {
                if self.edits.get(id, e).is_none() {
                    return Err(ServiceError::NotFound(format!(
                        "scene {id:?} has no edit {e:?}"
                    )));
                }
            }
            // A cache, but one a client trusts once it exists: its bytes were fsynced by
            // write_splat, and the name is made durable with them.
            lightsplat_core::fs::rename_durable(&tmp, target)
                .map_err(|e| ServiceError::Internal(format!("keeping {}: {e}", target.display())))
        })
    }
}
