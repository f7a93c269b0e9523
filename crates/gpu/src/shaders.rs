//! The WGSL sources as the build script composed and validated them (the constants of
//! [`crate::constants`] first, then the file in `shaders/`), and the layout check against the
//! host structs of [`crate::layouts`].

macro_rules! composed {
    ($file:literal) => {
        include_str!(concat!(env!("OUT_DIR"), "/", $file))
    };
}

pub const PROJECT_WGSL: &str = composed!("project.wgsl");
pub const RADIX_WGSL: &str = composed!("radix.wgsl");
pub const SCAN_WGSL: &str = composed!("scan.wgsl");
pub const BIN_WGSL: &str = composed!("bin.wgsl");
pub const RASTER_WGSL: &str = composed!("raster.wgsl");
pub const REDUCE_WGSL: &str = composed!("reduce.wgsl");

/// (file name, composed source) of every shader.
pub const ALL: &[(&str, &str)] = &[
    ("project.wgsl", PROJECT_WGSL),
    ("radix.wgsl", RADIX_WGSL),
    ("scan.wgsl", SCAN_WGSL),
    ("bin.wgsl", BIN_WGSL),
    ("raster.wgsl", RASTER_WGSL),
    ("reduce.wgsl", REDUCE_WGSL),
];

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layouts::host_layouts;

    /// (size, [(member, offset)]) of struct `name` as naga lays it out in `source`.
    fn shader_layout(source: &str, name: &str) -> Option<(u32, Vec<(String, u32)>)> {
        let module = naga::front::wgsl::parse_str(source).ok()?;
        let found = module.types.iter().find_map(|(_, ty)| match &ty.inner {
            naga::TypeInner::Struct { members, span } if ty.name.as_deref() == Some(name) => {
                Some((
                    *span,
                    members
                        .iter()
                        .map(|m| (m.name.clone().unwrap_or_default(), m.offset))
                        .collect(),
                ))
            }
            _ => None,
        });
        found
    }

    #[test]
    fn every_host_struct_matches_its_shader_struct_field_for_field() {
        for host in host_layouts() {
            let source = ALL
                .iter()
                .find(|(f, _)| *f == host.shader)
                .map(|(_, s)| *s)
                .unwrap_or_else(|| panic!("no shader {}", host.shader));
            let (size, members) = shader_layout(source, host.name)
                .unwrap_or_else(|| panic!("{} declares no struct {}", host.shader, host.name));
            let want: Vec<(String, u32)> = host
                .fields
                .iter()
                .map(|(n, o)| (n.to_string(), *o as u32))
                .collect();
            assert_eq!(
                members, want,
                "{}::{}: shader members (name, offset) vs host",
                host.shader, host.name
            );
            assert_eq!(
                size as usize, host.size,
                "{}::{}: shader size vs host size",
                host.shader, host.name
            );
        }
    }

    #[test]
    fn a_layout_mismatch_is_caught() {
        // The check itself: a shader struct with a field moved must not match.
        let bad = "struct Sort { shift: u32, n: u32, blocks: u32, dispatch_x: u32, }";
        let (_, members) = shader_layout(bad, "Sort").unwrap();
        let host = host_layouts()
            .into_iter()
            .find(|h| h.name == "Sort")
            .unwrap();
        let want: Vec<(String, u32)> = host
            .fields
            .iter()
            .map(|(n, o)| (n.to_string(), *o as u32))
            .collect();
        assert_ne!(members, want);
    }

    #[test]
    fn shaders_declare_no_constant_of_their_own() {
        // The shared constants come from constants.rs only: a file redefining one would not
        // compile (WGSL forbids redeclaration), and none may shadow them under another name.
        let prelude = crate::constants::wgsl_prelude();
        for (file, source) in ALL {
            let body = source
                .strip_prefix(prelude.as_str())
                .unwrap_or_else(|| panic!("{file} does not start with the generated constants"));
            for line in body.lines().map(str::trim_start) {
                assert!(
                    !line.starts_with("const "),
                    "{file} declares a constant of its own: {line}"
                );
            }
        }
    }

    #[test]
    fn rasterization_constants_equal_the_cpu_reference() {
        use crate::constants as g;
        use lightsplat_core::render::project as c;
        assert_eq!(g::TILE, c::TILE);
        assert_eq!(g::NEAR, c::NEAR_PLANE as f32);
        assert_eq!(g::DILATION, c::DILATION as f32);
        assert_eq!(g::ALPHA_MAX, c::ALPHA_MAX);
        assert_eq!(g::ALPHA_MIN, c::ALPHA_MIN);
        assert_eq!(g::T_MIN, c::T_MIN);
        assert_eq!(g::CUTOFF_MARGIN, c::CUTOFF_MARGIN as f32);
        assert_eq!(g::PIXELS_PER_TILE, g::TILE * g::TILE);
        assert_eq!(g::SCAN_BLOCK, 4 * g::WORKGROUP);
        assert_eq!(g::RADIX_BLOCK % g::WORKGROUP, 0);
    }
}
