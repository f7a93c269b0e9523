//! Which size each photo is segmented at: LangSplat's rule.

use std::fmt;
use std::str::FromStr;

/// The height LangSplat scales larger photos down to by default.
pub const DEFAULT_MAX_HEIGHT: usize = 1080;

/// `--resolution`: how a photo is scaled before segmentation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Resolution {
    /// LangSplat's default (`-r -1`): a photo taller than 1080 pixels is scaled to 1080 high,
    /// others are kept as they are.
    #[default]
    Auto,
    /// Keep every photo at its own size.
    Full,
    /// Scale every photo to this width (LangSplat's `-r N`: `global_down = width / N`).
    Width(usize),
}

impl Resolution {
    /// The (width, height) a `width`×`height` photo is segmented at. As LangSplat computes it:
    /// `scale = orig_h / 1080` (auto) or `orig_w / N`, then `int(orig / scale)` per side
    /// (truncation, in f64 as Python does).
    pub fn target(self, width: usize, height: usize) -> (usize, usize) {
        let scale = match self {
            Resolution::Full => return (width, height),
            Resolution::Auto if height > DEFAULT_MAX_HEIGHT => {
                height as f64 / DEFAULT_MAX_HEIGHT as f64
            }
            Resolution::Auto => return (width, height),
            Resolution::Width(n) => width as f64 / n.max(1) as f64,
        };
        let w = (width as f64 / scale) as usize;
        let h = (height as f64 / scale) as usize;
        (w.max(1), h.max(1))
    }
}

impl FromStr for Resolution {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" | "-1" => Ok(Resolution::Auto),
            "full" | "original" => Ok(Resolution::Full),
            n => match n.parse::<usize>() {
                Ok(w) if w >= 16 => Ok(Resolution::Width(w)),
                _ => Err(format!(
                    "resolution {s:?}: expected auto (LangSplat's rule: taller than 1080 → 1080 \
                     high), full, or a width in pixels (at least 16)"
                )),
            },
        }
    }
}

impl fmt::Display for Resolution {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Resolution::Auto => f.write_str("auto"),
            Resolution::Full => f.write_str("full"),
            Resolution::Width(w) => write!(f, "{w}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn langsplat_scales_tall_photos_to_1080_and_keeps_the_rest() {
        assert_eq!(Resolution::Auto.target(1920, 1080), (1920, 1080));
        assert_eq!(Resolution::Auto.target(3840, 2160), (1920, 1080));
        // 4032x3024 (a phone): scale 2.8 → int(1440.0) x int(1080.0)
        assert_eq!(Resolution::Auto.target(4032, 3024), (1440, 1080));
        // Truncation, not rounding: 1000/ (1081/1080) = 999.07...
        assert_eq!(Resolution::Auto.target(1000, 1081), (999, 1080));
        assert_eq!(Resolution::Full.target(4032, 3024), (4032, 3024));
        assert_eq!(Resolution::Width(800).target(1600, 1200), (800, 600));
    }

    #[test]
    fn resolution_parses_its_three_forms_and_refuses_nonsense() {
        assert_eq!("auto".parse(), Ok(Resolution::Auto));
        assert_eq!("-1".parse(), Ok(Resolution::Auto));
        assert_eq!("full".parse(), Ok(Resolution::Full));
        assert_eq!("640".parse(), Ok(Resolution::Width(640)));
        assert!("1".parse::<Resolution>().unwrap_err().contains("width"));
        assert!("big".parse::<Resolution>().is_err());
    }
}
