//! The body of every fuzz target, one function per target: what a reader of untrusted input is
//! given and what it must promise (an error or a checked value, never a panic). Shared, with no
//! copy, by two users (docs/fuzzing.md):
//! - the cargo-fuzz wrappers `fuzz/fuzz_targets/<target>.rs` (nightly, libFuzzer, `scripts/dev/fuzz.sh`),
//!   each `fuzz_target!(|data| checks::<target>(data))`;
//! - the corpus replay in the workspace tests (`tests/it/corpus_replay.rs`, stable, CI), which
//!   runs every committed input of `fuzz/corpus/<target>/` through [`TARGETS`] once. That is a
//!   regression replay of known inputs, not fuzzing.
//!
//! Depends on lightsplat-core, -bench, -server and tempfile only, which both users have.

use std::io::{Cursor, Write};
use std::path::{Path, PathBuf};

use lightsplat_bench::eval::labelme;
use lightsplat_core::npy;
use lightsplat_core::scene::cameras;
use lightsplat_core::scene::colmap::{read_colmap_from_readers, ColmapFiles};
use lightsplat_core::scene::ply::{self, PlyStream, Record};
use lightsplat_server::api::fuzzing;
use lightsplat_server::archive::{unpack_within, ArchiveLimits, StagingBudget};

/// A target's check: runs one input, panics when a reader broke its promise.
pub type Check = fn(&[u8]);

/// Every target by name (the name of its `fuzz_targets/<name>.rs`, its `[[bin]]` and its
/// `fuzz/corpus/<name>/`), in the order `scripts/dev/fuzz.sh` runs them.
pub const TARGETS: &[(&str, Check)] = &[
    ("ply_header", ply_header),
    ("ply_body", ply_body),
    ("npy", npy),
    ("cameras_json", cameras_json),
    ("colmap_text", colmap_text),
    ("colmap_bin", colmap_bin),
    ("labelme", labelme),
    ("archive", archive),
    ("http_query", http_query),
    ("http_json", http_json),
    ("http_auth", http_auth),
    ("path_ids", path_ids),
];

/// PLY header: `ply::check_header` on arbitrary bytes (the whole input is the file).
pub fn ply_header(data: &[u8]) {
    let len = data.len() as u64;
    let _ = ply::check_header_from_reader(Path::new("fuzz.ply"), &mut Cursor::new(data), len);
}

/// PLY body: `ply::read_gaussians` (with and without SH) and the streaming reader the edits use
/// (`PlyStream`, which reopens its file, so it gets the bytes through a temporary file).
pub fn ply_body(data: &[u8]) {
    let path = Path::new("fuzz.ply");
    let len = data.len() as u64;
    for with_sh in [false, true] {
        if let Ok(g) = ply::read_gaussians_from_reader(path, &mut Cursor::new(data), len, with_sh) {
            // What the readers promise: one entry per vertex, activated values finite.
            let n = g.positions.len();
            assert!(g.scales.len() == n && g.rotations.len() == n && g.opacities.len() == n);
            assert!(g.positions.iter().flatten().all(|v| v.is_finite()));
            assert!(g
                .scales
                .iter()
                .flatten()
                .all(|v| v.is_finite() && *v >= 0.0));
            assert!(g.rotations.iter().flatten().all(|v| v.is_finite()));
            if with_sh {
                assert_eq!(g.sh.len(), n * g.sh_coeffs() * 3);
            }
        }
    }
    let Ok(mut file) = tempfile::NamedTempFile::new() else {
        return;
    };
    if file.write_all(data).and_then(|()| file.flush()).is_err() {
        return;
    }
    if let Ok(stream) = PlyStream::open(file.path()) {
        let _ = stream.header_with(stream.count(), &[("ushort", "cluster_id")]);
        let rs = stream.record_size();
        let never = lightsplat_core::cancel::Cancel::never();
        let _ = stream.for_each(
            &never,
            |r| -> Result<(), lightsplat_core::scene::SceneError> {
                if let Record::Vertex(_, rec) = r {
                    assert_eq!(rec.len(), rs);
                    for &o in stream.offsets.position.iter().chain(&stream.offsets.sh) {
                        let _ = ply::get_f32(rec, o);
                    }
                }
                Ok(())
            },
        );
        let _ = stream.positions(&never);
    }
}

/// `.npy`: header validation and the float and integer readers.
pub fn npy(data: &[u8]) {
    let path = Path::new("fuzz.npy");
    let len = data.len() as u64;
    if let Ok((shape, v)) = npy::read_f32_from_reader(path, &mut Cursor::new(data), len) {
        assert_eq!(shape.iter().product::<u64>(), v.len() as u64);
    }
    if let Ok((shape, v)) = npy::read_i32_from_reader(path, &mut Cursor::new(data), len) {
        assert_eq!(shape.iter().product::<u64>(), v.len() as u64);
    }
}

/// The 3DGS trainer's `cameras.json`.
pub fn cameras_json(data: &[u8]) {
    if let Ok(cams) = cameras::read_cameras_json_from_reader(Path::new("cameras.json"), data) {
        for c in &cams {
            assert!(c.width > 0 && c.height > 0 && c.fx > 0.0 && c.fy > 0.0);
            assert!(c.translation.iter().all(|v| v.is_finite()));
        }
    }
}

/// COLMAP text model: `cameras.txt` and `images.txt`, split at the input's first NUL byte (none:
/// the whole input is `cameras.txt` and `images.txt` is empty).
pub fn colmap_text(data: &[u8]) {
    let (cameras, images) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &[][..]),
    };
    let files = ColmapFiles {
        cameras: PathBuf::from("cameras.txt"),
        images: PathBuf::from("images.txt"),
        binary: false,
    };
    let _ = read_colmap_from_readers(
        &files,
        (cameras, cameras.len() as u64),
        (images, images.len() as u64),
    );
}

/// COLMAP binary model: a little-endian u16 `n`, then `n` bytes of `cameras.bin` (fewer if the
/// input is shorter), then `images.bin`.
pub fn colmap_bin(data: &[u8]) {
    let Some((head, rest)) = data.split_first_chunk::<2>() else {
        return;
    };
    let n = (u16::from_le_bytes(*head) as usize).min(rest.len());
    let (cameras, images) = rest.split_at(n);
    let files = ColmapFiles {
        cameras: PathBuf::from("cameras.bin"),
        images: PathBuf::from("images.bin"),
        binary: true,
    };
    let _ = read_colmap_from_readers(
        &files,
        (cameras, cameras.len() as u64),
        (images, images.len() as u64),
    );
}

/// LERF-OVS labelme ground truth (`label/<scene>/frame_*.json`): parsing and rasterising.
pub fn labelme(data: &[u8]) {
    // The file reader refuses non-UTF-8 (read_to_string) before parsing.
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(frame) = labelme::parse_label(Path::new("frame.json"), text) {
        let px = frame.width as usize * frame.height as usize;
        assert!(frame.categories.values().all(|m| m.len() == px));
    }
}

/// The limits the `archive` target unpacks under (small, so that the fuzzer reaches them).
const ARCHIVE_LIMITS: ArchiveLimits = ArchiveLimits {
    max_entries: 32,
    max_unpacked_bytes: 256 << 10,
};

/// Upload unpacking: tar, tar.gz or zip (sniffed from the bytes, as the server does), written to
/// a temporary file and unpacked into a temporary directory with small limits; both are removed
/// after every input. Set TMPDIR to a tmpfs (scripts/dev/fuzz.sh does) to keep the disk out of it.
pub fn archive(data: &[u8]) {
    let (Ok(mut file), Ok(dest)) = (tempfile::NamedTempFile::new(), tempfile::tempdir()) else {
        return;
    };
    if file.write_all(data).and_then(|()| file.flush()).is_err() {
        return;
    }
    let staging = StagingBudget::new(1 << 20);
    let result = unpack_within(file.path(), dest.path(), ARCHIVE_LIMITS, Some(&staging));
    // Whatever happened, the upload's share of the staging budget is given back.
    assert_eq!(staging.used(), 0);
    if let Ok((entries, bytes)) = result {
        assert!(
            entries <= ARCHIVE_LIMITS.max_entries && bytes <= ARCHIVE_LIMITS.max_unpacked_bytes
        );
    }
}

/// The HTTP routes' query strings (upload overrides and name, select, render, export).
pub fn http_query(data: &[u8]) {
    // axum hands the handlers the raw query as a `String`.
    if let Ok(raw) = std::str::from_utf8(data) {
        fuzzing::parse_query_strings(raw);
    }
}

/// The HTTP routes' JSON bodies (select, segment, edit with its selection, export).
pub fn http_json(data: &[u8]) {
    fuzzing::parse_json_bodies(data);
}

/// The `Authorization` header: the bearer-key check on arbitrary header bytes.
pub fn http_auth(data: &[u8]) {
    fuzzing::check_authorization(data);
}

/// The `{id}` and `{eid}` path parameters (axum hands them over percent-decoded, as text).
pub fn path_ids(data: &[u8]) {
    if let Ok(raw) = std::str::from_utf8(data) {
        fuzzing::check_path_ids(raw);
    }
}
