//! What a ready scene (or a kept edit) holds in memory: the u16 field and cluster table always;
//! the Gaussians' geometry and the cameras once a PNG or the camera list was asked for; the
//! cluster index once a selection ran; the RGB renders of the cameras overlays used.
//!
//! Loads are single-flight per resident: concurrent requests wait for the one load in
//! progress and take its result (32 overlay requests on a cold scene read its PLY once, not
//! 32 times). The slots themselves are locked only to copy an `Arc` in or out, so reading a
//! resident's size (`/metrics`, a scene's status) never waits for a load.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Instant;

use parking_lot::Mutex;

use lightsplat_core::field::{Field, FieldMeta};
use lightsplat_core::query;
use lightsplat_core::scene::{Camera, Gaussians};

/// An RGB render, shared between the cache and the requests using it.
pub type RgbImage = Arc<Vec<[f32; 3]>>;

/// The most bytes of RGB renders a resident scene keeps (a 986×730 render is 8.6 MB).
pub const RGB_CACHE_BYTES: usize = 64 << 20;

pub struct RenderData {
    pub gaussians: Gaussians,
    pub cameras: Vec<Camera>,
}

impl RenderData {
    pub fn bytes(&self) -> usize {
        let g = &self.gaussians;
        g.positions.len() * 12
            + g.scales.len() * 12
            + g.rotations.len() * 16
            + g.opacities.len() * 4
            + g.sh.len() * 4
    }
}

/// A monotonic tick for "last used" (nanoseconds since the process started).
pub fn tick() -> u64 {
    static START: OnceLock<Instant> = OnceLock::new();
    START.get_or_init(Instant::now).elapsed().as_nanos() as u64
}

pub struct Resident {
    pub field: Field,
    pub meta: FieldMeta,
    /// An edit's own PLY (with the scene's cameras); `None`: the scene's.
    pub ply: Option<PathBuf>,
    /// Loaded on first use. A failed load is not kept: the next request tries again.
    render: Mutex<Option<Arc<RenderData>>>,
    /// Held while this resident loads or renders something it then keeps (render data, an
    /// RGB render): one load at a time, the others wait and find its result.
    loading: Mutex<()>,
    /// Each cluster's Gaussians, built on the first selection (4 bytes per assigned Gaussian):
    /// a selection then copies its clusters' rows instead of scanning every id.
    cluster_index: OnceLock<query::ClusterIndex>,
    /// The RGB renders from training cameras by camera name, least recently used first (the
    /// `lru` crate's map, unbounded by count: [`Resident::keep_rgb`] bounds it by bytes): an
    /// overlay is the render tinted by the selection's alpha, so only the first overlay from a
    /// camera reads the PLY's colours and renders them (at most [`RGB_CACHE_BYTES`] kept per
    /// scene).
    rgb_renders: Mutex<lru::LruCache<String, RgbImage>>,
    /// When a request last used this resident (for dropping the least recently used).
    last_used: AtomicU64,
}

impl Resident {
    pub fn new(field: Field, meta: FieldMeta) -> Self {
        Resident {
            field,
            meta,
            ply: None,
            render: Mutex::new(None),
            loading: Mutex::new(()),
            cluster_index: OnceLock::new(),
            rgb_renders: Mutex::new(lru::LruCache::unbounded()),
            last_used: AtomicU64::new(tick()),
        }
    }

    /// An edit: its field, and its PLY rendered with the scene's cameras.
    pub fn edited(field: Field, meta: FieldMeta, ply: PathBuf) -> Self {
        Resident {
            ply: Some(ply),
            ..Resident::new(field, meta)
        }
    }

    pub fn touch(&self) {
        self.last_used.store(tick(), Ordering::Relaxed);
    }

    pub fn last_used(&self) -> u64 {
        self.last_used.load(Ordering::Relaxed)
    }

    /// The cluster index, built now if this is the first selection.
    pub fn cluster_index(&self) -> &query::ClusterIndex {
        self.cluster_index
            .get_or_init(|| query::ClusterIndex::build(&self.field))
    }

    /// The render data if loaded.
    pub fn render_data(&self) -> Option<Arc<RenderData>> {
        self.render.lock().clone()
    }

    /// The render data, loaded by `load` if no other request has: one load at a time, and
    /// a failed load is not kept.
    pub fn render_data_or_load<E>(
        &self,
        load: impl FnOnce() -> Result<RenderData, E>,
    ) -> Result<Arc<RenderData>, E> {
        if let Some(data) = self.render_data() {
            return Ok(data);
        }
        let _one = self.loading.lock();
        if let Some(data) = self.render_data() {
            return Ok(data); // loaded while this request waited
        }
        let data = Arc::new(load()?);
        *self.render.lock() = Some(data.clone());
        Ok(data)
    }

    /// The kept RGB render from camera `name`, made the most recent.
    fn cached_rgb(&self, name: &str) -> Option<RgbImage> {
        self.rgb_renders.lock().get(name).cloned()
    }

    /// The RGB render from camera `name`: kept from an earlier request, or made by `render`
    /// (one at a time per resident; requests for a camera being rendered wait for it) and kept.
    pub fn rgb_or_render<E>(
        &self,
        name: &str,
        render: impl FnOnce() -> Result<Vec<[f32; 3]>, E>,
    ) -> Result<RgbImage, E> {
        if let Some(rgb) = self.cached_rgb(name) {
            return Ok(rgb);
        }
        let _one = self.loading.lock();
        if let Some(rgb) = self.cached_rgb(name) {
            return Ok(rgb);
        }
        let rgb = Arc::new(render()?);
        self.keep_rgb(name, rgb.clone());
        Ok(rgb)
    }

    /// Keeps `rgb` as camera `name`'s render (replacing one kept before, made the most
    /// recent), then drops the least recently used while they pass [`RGB_CACHE_BYTES`]; the
    /// newest stays even alone over it.
    fn keep_rgb(&self, name: &str, rgb: RgbImage) {
        let mut kept = self.rgb_renders.lock();
        kept.put(name.to_string(), rgb);
        while kept.len() > 1 && rgb_bytes(&kept) > RGB_CACHE_BYTES {
            kept.pop_lru();
        }
    }

    /// Bytes of the kept RGB renders.
    pub fn rgb_bytes(&self) -> usize {
        rgb_bytes(&self.rgb_renders.lock())
    }

    /// Everything this resident holds: field, render data, cluster index, RGB renders.
    pub fn bytes(&self) -> usize {
        self.field.resident_bytes()
            + self.render_data().map_or(0, |r| r.bytes())
            + self.cluster_index.get().map_or(0, |i| i.bytes())
            + self.rgb_bytes()
    }
}

/// Bytes of RGB renders (12 per pixel).
fn rgb_bytes(kept: &lru::LruCache<String, RgbImage>) -> usize {
    kept.iter().map(|(_, r)| r.len() * 12).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicUsize;

    fn resident() -> Resident {
        use lightsplat_core::field::meta::{Counts, DistillReport, SceneIdentity, Timings};
        let meta = FieldMeta {
            format_version: 1,
            lightsplat_version: "test".into(),
            created_unix: 0,
            feature_dim: 2,
            clusters: 2,
            scene: SceneIdentity {
                ply: "point_cloud.ply".into(),
                ply_iteration: None,
                ply_iterations: Vec::new(),
                camera_source: String::new(),
                views_skipped: Vec::new(),
                ply_bytes: 0,
                ply_xxh3: String::new(),
                gaussians: 3,
                views: Vec::new(),
            },
            feature_encoder: None,
            inputs: Vec::new(),
            distill: DistillReport {
                params: Default::default(),
                backend: "cpu".into(),
                counts: Counts::default(),
                timings: Timings::default(),
                calibration: None,
                warnings: Vec::new(),
            },
            label_classes: None,
        };
        let field = Field {
            cluster_ids: vec![0, 0, 1],
            cluster_features: vec![1.0, 0.0, 0.0, 1.0],
            dim: 2,
            cluster_sizes: vec![2, 1],
            masks: Default::default(),
        };
        Resident::new(field, meta)
    }

    /// Past [`RGB_CACHE_BYTES`] the least recently used renders go (a kept render asked for
    /// again counts as a use); the newest stays even alone over the budget.
    #[test]
    fn rgb_renders_past_the_budget_drop_the_least_recently_used() {
        let r = resident();
        // Zeroed, so the allocator hands out untouched pages: no real 20 MiB per image.
        let image = |mib: usize| move || Ok::<_, ()>(vec![[0.0f32; 3]; (mib << 20) / 12]);
        let mib = |bytes: usize| bytes as f64 / (1 << 20) as f64;
        for cam in ["a", "b", "c"] {
            r.rgb_or_render(cam, image(20)).unwrap();
        }
        assert!((mib(r.rgb_bytes()) - 60.0).abs() < 0.01);
        // "a" asked for again: kept, not rendered, and now the most recent (b, c, a).
        r.rgb_or_render("a", || -> Result<Vec<[f32; 3]>, ()> { panic!("a is kept") })
            .unwrap();
        r.rgb_or_render("d", image(20)).unwrap(); // 80 MiB: b goes
        {
            let kept = r.rgb_renders.lock();
            let names: Vec<&str> = kept.iter().rev().map(|(n, _)| n.as_str()).collect();
            assert_eq!(names, ["c", "a", "d"], "least recently used first");
        }
        assert!(r.rgb_bytes() <= RGB_CACHE_BYTES);
        // One render over the budget by itself is kept alone.
        r.rgb_or_render("e", image(70)).unwrap();
        let kept = r.rgb_renders.lock();
        assert_eq!(kept.len(), 1);
        assert!(kept.contains("e"));
    }

    /// Concurrent requests for a cold resident's render data share one load, and reading the
    /// resident's size meanwhile does not wait for it.
    #[test]
    fn concurrent_loads_share_one_and_the_size_never_waits() {
        let r = Arc::new(resident());
        let loads = Arc::new(AtomicUsize::new(0));
        let threads: Vec<_> = (0..8)
            .map(|_| {
                let (r, loads) = (r.clone(), loads.clone());
                std::thread::spawn(move || {
                    r.render_data_or_load(|| -> Result<RenderData, ()> {
                        loads.fetch_add(1, Ordering::SeqCst);
                        std::thread::sleep(std::time::Duration::from_millis(200));
                        Ok(RenderData {
                            gaussians: Gaussians::default(),
                            cameras: Vec::new(),
                        })
                    })
                    .map(|_| ())
                })
            })
            .collect();
        std::thread::sleep(std::time::Duration::from_millis(50));
        let started = Instant::now();
        let _ = r.bytes();
        assert!(
            started.elapsed() < std::time::Duration::from_millis(100),
            "bytes() waited for the load"
        );
        for t in threads {
            t.join().expect("thread").expect("loaded");
        }
        assert_eq!(loads.load(Ordering::SeqCst), 1);
        // A failed load is not kept.
        let r = resident();
        assert!(r
            .rgb_or_render("c", || Err::<Vec<[f32; 3]>, _>("no"))
            .is_err());
        let rgb = r
            .rgb_or_render("c", || Ok::<_, ()>(vec![[0.5; 3]; 4]))
            .unwrap();
        assert_eq!(rgb.len(), 4);
        assert_eq!(r.rgb_bytes(), 48);
    }
}
