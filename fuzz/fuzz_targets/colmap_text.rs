//! COLMAP text model: `cameras.txt` and `images.txt`, split at the input's first NUL byte (none:
//! the whole input is `cameras.txt` and `images.txt` is empty).
#![no_main]

use std::path::PathBuf;

use libfuzzer_sys::fuzz_target;
use lightsplat_core::scene::colmap::{read_colmap_from_readers, ColmapFiles};

fuzz_target!(|data: &[u8]| {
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
});
