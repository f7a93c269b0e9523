//! Upload unpacking: tar, tar.gz or zip (sniffed from the bytes, as the server does), written to
//! a temporary file and unpacked into a temporary directory with small limits; both are removed
//! after every input. Set TMPDIR to a tmpfs (scripts/fuzz.sh does) to keep the disk out of it.
#![no_main]

use std::io::Write;

use libfuzzer_sys::fuzz_target;
use lightsplat_server::archive::{unpack_within, ArchiveLimits, StagingBudget};

const LIMITS: ArchiveLimits = ArchiveLimits {
    max_entries: 32,
    max_unpacked_bytes: 256 << 10,
};

fuzz_target!(|data: &[u8]| {
    let (Ok(mut file), Ok(dest)) = (tempfile::NamedTempFile::new(), tempfile::tempdir()) else {
        return;
    };
    if file.write_all(data).and_then(|()| file.flush()).is_err() {
        return;
    }
    let staging = StagingBudget::new(1 << 20);
    let result = unpack_within(file.path(), dest.path(), LIMITS, Some(&staging));
    // Whatever happened, the upload's share of the staging budget is given back.
    assert_eq!(staging.used(), 0);
    if let Ok((entries, bytes)) = result {
        assert!(entries <= LIMITS.max_entries && bytes <= LIMITS.max_unpacked_bytes);
    }
});
