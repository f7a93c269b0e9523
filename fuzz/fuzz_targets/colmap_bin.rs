//! COLMAP binary model: a little-endian u16 `n`, then `n` bytes of `cameras.bin` (fewer if the
//! input is shorter), then `images.bin`.
#![no_main]

use std::path::PathBuf;

use libfuzzer_sys::fuzz_target;
use lightsplat_core::scene::colmap::{read_colmap_from_readers, ColmapFiles};

fuzz_target!(|data: &[u8]| {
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
});
