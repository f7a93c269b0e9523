//! # lightsplat-hash
//!
//! The one content digest of the workspace: xxh3-64, written as 16 lower-case hex digits. A
//! field's `meta.json` keeps its PLY's (`lightsplat-core`), features and fields keep their text
//! tower's (`lightsplat-text`), so both crates hash through here and the string stays the same
//! byte for byte. A leaf: it depends on no crate of ours, so neither of them depends on the
//! other for it.

use std::io::Read;
use std::path::Path;

/// The xxh3-64 of the file at `path`, as 16 hex digits, streamed in 1 MiB reads (a real CLIP
/// tower or a scene's PLY is hundreds of MB).
pub fn file_xxh3(path: &Path) -> std::io::Result<String> {
    let mut f = std::fs::File::open(path)?;
    let mut hasher = xxhash_rust::xxh3::Xxh3::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hex(hasher.digest()))
}

/// The same digest as [`file_xxh3`] of a file holding `bytes`.
pub fn bytes_xxh3(bytes: &[u8]) -> String {
    hex(xxhash_rust::xxh3::xxh3_64(bytes))
}

/// The persisted spelling: zero-padded, lower case (records written before this crate existed
/// hold the same strings).
fn hex(digest: u64) -> String {
    format!("{digest:016x}")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The strings records already hold: xxh3-64 of "" and of "lightsplat", zero-padded.
    #[test]
    fn digests_are_the_persisted_sixteen_hex_digits() {
        assert_eq!(bytes_xxh3(b""), "2d06800538d394c2");
        let d = bytes_xxh3(b"lightsplat");
        assert_eq!(d.len(), 16);
        assert!(d
            .bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)));
        assert_eq!(hex(0xab), "00000000000000ab");
    }

    /// A file hashes like its bytes, across the 1 MiB read boundary too.
    #[test]
    fn a_file_hashes_like_its_bytes() {
        let dir = tempfile::tempdir().unwrap();
        for len in [0usize, 1, (1 << 20) - 1, 1 << 20, (1 << 20) + 7, 3 << 20] {
            let bytes: Vec<u8> = (0..len).map(|i| (i * 31 % 251) as u8).collect();
            let p = dir.path().join(format!("f{len}"));
            std::fs::write(&p, &bytes).unwrap();
            assert_eq!(file_xxh3(&p).unwrap(), bytes_xxh3(&bytes), "{len} bytes");
        }
        assert!(file_xxh3(&dir.path().join("missing")).is_err());
    }
}
