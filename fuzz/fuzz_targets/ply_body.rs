//! PLY body: `ply::read_gaussians` (with and without SH) and the streaming reader the edits use
//! (`PlyStream`, which reopens its file, so it gets the bytes through a temporary file).
#![no_main]

use std::io::{Cursor, Write};
use std::path::Path;

use libfuzzer_sys::fuzz_target;
use lightsplat_core::scene::ply::{self, PlyStream, Record};

fuzz_target!(|data: &[u8]| {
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
        let _ = stream.for_each(|r| {
            if let Record::Vertex(_, rec) = r {
                assert_eq!(rec.len(), rs);
                for &o in stream.offsets.position.iter().chain(&stream.offsets.sh) {
                    let _ = ply::get_f32(rec, o);
                }
            }
            Ok(())
        });
        let _ = stream.positions();
    }
});
