//! Distillation hyperparameters: the paper's per-dataset presets, the per-value overrides a
//! user gives (the same type on the command line and in the HTTP API), and the Table 4
//! ablations.

use serde::{Deserialize, Serialize};

/// The paper's per-dataset settings (supplement §B.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// LERF-OVS: (contrib 0.04, noise 200, IoU 0.6, feat 0.75).
    #[default]
    Lerf,
    /// ScanNet: (0.04, 500, 0.35, 0.8).
    Scannet,
    /// DL3DV-OVS: (0.09, 450, 0.5, 0.8).
    Dl3dv,
}

impl std::str::FromStr for Preset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "lerf" => Ok(Preset::Lerf),
            "scannet" => Ok(Preset::Scannet),
            "dl3dv" => Ok(Preset::Dl3dv),
            other => Err(format!(
                "unknown preset {other:?} (expected lerf, scannet or dl3dv)"
            )),
        }
    }
}

/// Which part of the method to switch off (the paper's Table 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Ablation {
    /// The full method.
    #[default]
    None,
    /// Keep every mask that reached at least one Gaussian (no 3D-aware filtering).
    NoFilter,
    /// Edges by 3D IoU alone (no CLIP cosine condition).
    NoSemantic,
    /// Edges by CLIP cosine alone (no 3D IoU condition).
    NoGeometric,
}

/// Where τ_contrib and τ_noise come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Thresholds {
    /// The preset's absolute values (the paper's, exactly).
    #[default]
    Preset,
    /// Derived from the scene by a probe of a few views (`distill::calibrate`): τ_contrib
    /// keeps the reference scene's share of blended weight above it, τ_noise scales with the
    /// memberships a view gathers, so they hold at any density.
    Auto,
}

/// Which method distills: the paper's exactly, or the paper's with the refinements of
/// [`Refinements`] (docs/refined-method.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// LightSplat as published, bit for bit.
    #[default]
    Paper,
    /// The paper's pipeline with the refinements that won on the tuning seeds
    /// ([`Refinements::REFINED`]), plus any named by `with`, less any named by `without`.
    Refined,
}

/// The refinements past the paper, each its own switch so that each can be ablated. All off
/// is the paper's method exactly.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct Refinements {
    /// Kept masks that hold most of a mask of another established cluster with another
    /// feature (SAM's "table with what stands on it") are set aside before clustering, and
    /// the Gaussians re-assigned without them.
    pub composite: bool,
    /// The mask graph's IoU counts only the Gaussians visible in both masks' views: two views
    /// of one object see different sides of it, so their plain IoU is low although they
    /// agree wherever both can see.
    pub covis: bool,
    /// A second, cluster-level pass merges a cluster into another that contains it (shared
    /// Gaussians over the smaller one's) when their features agree: parts and single-view
    /// fragments join their object.
    pub merge: bool,
    /// Cluster features weighted by each mask's influence (Σ α·T), masks whose feature
    /// disagrees with their cluster's dropped from its mean.
    pub features: bool,
    /// Gaussians no mask assigned take the cluster their 3D neighbours agree on (within a
    /// radius scaled by the Gaussian's size); a Gaussian with no assigned neighbour stays
    /// unassigned.
    pub coverage: bool,
    /// Whole objects (docs/whole-objects.md): each cluster's seeds outside its spatial extent
    /// are unassigned, then labels spread over the 3D neighbour graph until nothing changes,
    /// by opacity- and distance-weighted votes with a confidence, inside each cluster's
    /// extent. After `coverage` when both are on.
    #[serde(default)]
    pub whole: bool,
}

impl Refinements {
    /// What `method=refined` turns on: every refinement that won on the tuning seeds
    /// (docs/refined-method.md). `covis` lost there and stays opt-in (`with=covis`).
    pub const REFINED: Refinements = Refinements {
        composite: true,
        covis: false,
        merge: true,
        features: true,
        coverage: false,
        whole: true,
    };
    /// The names `with` and `without` take, in order.
    pub const NAMES: [&'static str; 6] = [
        "composite",
        "covis",
        "merge",
        "features",
        "coverage",
        "whole",
    ];

    pub fn any(&self) -> bool {
        self.composite || self.covis || self.merge || self.features || self.coverage || self.whole
    }

    /// The method these switches amount to: `paper` when none is on.
    pub fn method(&self) -> Method {
        if self.any() {
            Method::Refined
        } else {
            Method::Paper
        }
    }

    /// The switch named `name` (one of [`Refinements::NAMES`]).
    fn slot(&mut self, name: &str) -> Option<&mut bool> {
        Some(match name {
            "composite" => &mut self.composite,
            "covis" => &mut self.covis,
            "merge" => &mut self.merge,
            "features" => &mut self.features,
            "coverage" => &mut self.coverage,
            "whole" => &mut self.whole,
            _ => return None,
        })
    }

    /// Whether the refinement named `name` (one of [`Refinements::NAMES`]) is on.
    pub fn get(&self, name: &str) -> Option<bool> {
        let mut copy = *self;
        copy.slot(name).map(|on| *on)
    }

    fn set(&mut self, name: &str, on: bool) -> Result<(), String> {
        let slot = self.slot(name).ok_or_else(|| {
            format!(
                "unknown refinement {name:?} (expected some of {})",
                Refinements::NAMES.join(", ")
            )
        })?;
        *slot = on;
        Ok(())
    }

    /// `method`'s refinements with the comma-separated names of `with` switched on and those
    /// of `without` switched off (both only under `method=refined`).
    pub fn resolve(
        method: Method,
        with: Option<&str>,
        without: Option<&str>,
    ) -> Result<Refinements, String> {
        let mut r = match method {
            Method::Paper => Refinements::default(),
            Method::Refined => Refinements::REFINED,
        };
        for (list, on, what) in [(with, true, "with"), (without, false, "without")] {
            let Some(list) = list.filter(|l| !l.trim().is_empty()) else {
                continue;
            };
            if method == Method::Paper {
                return Err(format!(
                    "{what} names refinements to switch {}, so it needs method=refined",
                    if on { "on" } else { "off" }
                ));
            }
            for name in list.split(',').map(str::trim) {
                r.set(name, on).map_err(|e| format!("{what}: {e}"))?;
            }
        }
        Ok(r)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DistillParams {
    /// τ_contrib: minimum w = α·T for a Gaussian to join a mask's set.
    pub contrib: f32,
    /// τ_noise: minimum |G_k| for a mask to be kept.
    pub noise: u32,
    /// τ_IoU: minimum 3D IoU of two masks' Gaussian sets for an edge.
    pub iou: f32,
    /// τ_feat: minimum cosine of two masks' CLIP features for an edge.
    pub feat: f32,
    /// LangSplat mask level, the plane of `_s.npy` read: 0 (LangSplat's "default" masks),
    /// 1 small, 2 medium, 3 large.
    pub level: usize,
    pub ablation: Ablation,
    /// `auto`: τ_contrib and τ_noise above are the preset's and are replaced by values derived
    /// from the scene when the distillation starts (the report then holds the derived ones).
    #[serde(default)]
    pub thresholds: Thresholds,
    /// The refinements past the paper in force (all off: the paper's method).
    #[serde(default)]
    pub refine: Refinements,
}

impl DistillParams {
    pub fn preset(preset: Preset) -> Self {
        let (contrib, noise, iou, feat) = match preset {
            Preset::Lerf => (0.04, 200, 0.6, 0.75),
            Preset::Scannet => (0.04, 500, 0.35, 0.8),
            Preset::Dl3dv => (0.09, 450, 0.5, 0.8),
        };
        DistillParams {
            contrib,
            noise,
            iou,
            feat,
            level: 3,
            ablation: Ablation::None,
            thresholds: Thresholds::Preset,
            refine: Refinements::default(),
        }
    }

    /// Rejects values that cannot mean anything (a clear error instead of an empty field).
    pub fn validate(&self) -> Result<(), String> {
        let unit = |name: &str, v: f32, lo: f32| {
            if v.is_finite() && v >= lo && v <= 1.0 {
                Ok(())
            } else {
                Err(format!("{name} must be in [{lo}, 1], got {v}"))
            }
        };
        unit("contrib", self.contrib, 0.0)?;
        unit("iou", self.iou, 0.0)?;
        unit("feat", self.feat, -1.0)?;
        if self.level > 3 {
            return Err(format!(
                "level must be 0..=3 (LangSplat has four), got {}",
                self.level
            ));
        }
        Ok(())
    }

    /// τ_noise in force (0 under the no-filter ablation).
    pub fn effective_noise(&self) -> u32 {
        if self.ablation == Ablation::NoFilter {
            0
        } else {
            self.noise
        }
    }
}

impl Default for DistillParams {
    fn default() -> Self {
        DistillParams::preset(Preset::Lerf)
    }
}

/// A preset with per-value overrides: what a user asks for, on the command line
/// (`--preset --contrib --noise --iou --feat --level`) and in an upload's query string alike.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
#[serde(deny_unknown_fields)]
pub struct DistillOverrides {
    /// Dataset preset for (contrib, noise, iou, feat): lerf (0.04, 200, 0.6, 0.75), scannet
    /// (0.04, 500, 0.35, 0.8), dl3dv (0.09, 450, 0.5, 0.8).
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = Preset::Lerf))]
    #[serde(default)]
    pub preset: Preset,
    /// τ_contrib: minimum α·T for a Gaussian to join a mask (default: the preset's).
    #[cfg_attr(feature = "clap", arg(long))]
    pub contrib: Option<f32>,
    /// τ_noise: minimum Gaussians for a mask to be kept (default: the preset's).
    #[cfg_attr(feature = "clap", arg(long))]
    pub noise: Option<u32>,
    /// τ_IoU: minimum 3D IoU for an edge between two masks (default: the preset's).
    #[cfg_attr(feature = "clap", arg(long))]
    pub iou: Option<f32>,
    /// τ_feat: minimum CLIP cosine for an edge between two masks (default: the preset's).
    #[cfg_attr(feature = "clap", arg(long))]
    pub feat: Option<f32>,
    /// LangSplat mask level, the plane of each view's _s.npy that is read: 0 (LangSplat's
    /// "default" SAM masks), 1 small, 2 medium or 3 large; 3 when not given.
    #[cfg_attr(feature = "clap", arg(long, value_name = "0..3"))]
    pub level: Option<usize>,
    /// preset: the preset's τ_contrib and τ_noise as they are; auto: derived from the scene's
    /// density by a probe of a few views (scaled from the preset's; see docs/thresholds.md).
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = Thresholds::Preset))]
    #[serde(default)]
    pub thresholds: Thresholds,
    /// paper: LightSplat as published; refined: with the refinements past it (composite,
    /// merge, features, whole; covis and coverage by `--with`; docs/refined-method.md,
    /// docs/whole-objects.md).
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = Method::Paper))]
    #[serde(default)]
    pub method: Method,
    /// Refinements to switch on beyond method=refined's, comma-separated (e.g. covis or
    /// coverage).
    #[cfg_attr(feature = "clap", arg(long, value_name = "LIST"))]
    #[serde(default)]
    pub with: Option<String>,
    /// Refinements to switch off under method=refined, comma-separated (e.g. whole,merge).
    #[cfg_attr(feature = "clap", arg(long, value_name = "LIST"))]
    #[serde(default)]
    pub without: Option<String>,
}

impl DistillOverrides {
    /// The preset with every given value in its place, validated.
    pub fn resolve(&self) -> Result<DistillParams, String> {
        if self.thresholds == Thresholds::Auto {
            let given: Vec<&str> = [self.contrib.map(|_| "contrib"), self.noise.map(|_| "noise")]
                .into_iter()
                .flatten()
                .collect();
            if !given.is_empty() {
                return Err(format!(
                    "thresholds=auto derives τ_contrib and τ_noise from the scene, so {} cannot \
                     be given with it; drop it or use thresholds=preset",
                    given.join(" and ")
                ));
            }
        }
        let mut p = DistillParams::preset(self.preset);
        p.thresholds = self.thresholds;
        p.contrib = self.contrib.unwrap_or(p.contrib);
        p.noise = self.noise.unwrap_or(p.noise);
        p.iou = self.iou.unwrap_or(p.iou);
        p.feat = self.feat.unwrap_or(p.feat);
        p.level = self.level.unwrap_or(p.level);
        p.refine =
            Refinements::resolve(self.method, self.with.as_deref(), self.without.as_deref())?;
        p.validate()?;
        Ok(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn method_with_and_without_choose_the_refinements() {
        let resolve = |method, with: Option<&str>, without: Option<&str>| {
            DistillOverrides {
                method,
                with: with.map(String::from),
                without: without.map(String::from),
                ..Default::default()
            }
            .resolve()
            .map(|p| p.refine)
        };
        assert_eq!(
            resolve(Method::Paper, None, None),
            Ok(Refinements::default())
        );
        assert_eq!(
            resolve(Method::Refined, None, None),
            Ok(Refinements::REFINED)
        );
        let r = resolve(Method::Refined, Some("covis"), Some("coverage, merge")).unwrap();
        assert!(r.covis && !r.coverage && !r.merge && r.composite && r.features);
        assert!(resolve(Method::Refined, None, Some("speed"))
            .unwrap_err()
            .contains("unknown refinement \"speed\""));
        assert!(resolve(Method::Paper, None, Some("merge"))
            .unwrap_err()
            .contains("needs method=refined"));
        assert_eq!(Refinements::REFINED.method(), Method::Refined);
        assert_eq!(Refinements::default().method(), Method::Paper);
        // A field written before the refinements existed reads as the paper's method.
        let old: DistillParams = serde_json::from_str(
            r#"{"contrib":0.04,"noise":200,"iou":0.6,"feat":0.75,"level":3,"ablation":"none"}"#,
        )
        .unwrap();
        assert_eq!(old.refine, Refinements::default());
    }

    #[test]
    fn overrides_replace_only_what_they_name() {
        let o = DistillOverrides {
            preset: Preset::Scannet,
            noise: Some(50),
            ..Default::default()
        };
        let p = o.resolve().unwrap();
        assert_eq!(
            p,
            DistillParams {
                noise: 50,
                ..DistillParams::preset(Preset::Scannet)
            }
        );
        assert_eq!(
            DistillOverrides::default().resolve().unwrap(),
            DistillParams::default()
        );
        let bad = DistillOverrides {
            iou: Some(1.5),
            ..Default::default()
        };
        assert!(bad.resolve().unwrap_err().contains("iou"));
        let bad = DistillOverrides {
            level: Some(4),
            ..Default::default()
        };
        assert!(bad.resolve().unwrap_err().contains("level"));
    }
}
