use std::path::Path;

use npyz::WriterBuilder;

use super::*;
use crate::scene::test_util::scene_tiny;

const H: usize = 3;
const W: usize = 4;
const DIM: usize = 8;

/// Level 0: ids 0..=2, level 1: 3..=4, level 2: 5, level 3: 6..=8 (row 9 of level 3 unused).
fn sample_seg() -> Vec<i32> {
    let mut seg = vec![-1; 4 * H * W];
    let levels: [&[i32]; 4] = [&[0, 1, 2], &[3, 4], &[5], &[6, 7, 8]];
    for (l, ids) in levels.iter().enumerate() {
        for (i, &id) in ids.iter().enumerate() {
            seg[l * H * W + i * 2] = id;
        }
    }
    seg
}

fn sample_features(rows: usize) -> Vec<f32> {
    (0..rows * DIM).map(|i| i as f32).collect()
}

fn write_sample(dir: &Path) -> (std::path::PathBuf, std::path::PathBuf) {
    write_language_features(dir, "v", &sample_seg(), H, W, &sample_features(10), DIM).unwrap();
    feature_paths(dir, "v")
}

fn write_npy<T: npyz::Serialize + npyz::AutoSerialize + Copy>(
    path: &Path,
    shape: &[u64],
    data: &[T],
    order: npyz::Order,
) {
    let mut f = std::fs::File::create(path).unwrap();
    let mut w = npyz::WriteOptions::<T>::new()
        .default_dtype()
        .shape(shape)
        .order(order)
        .writer(&mut f)
        .begin_nd()
        .unwrap();
    w.extend(data.iter().copied()).unwrap();
    w.finish().unwrap();
}

#[test]
fn round_trip_and_levels() {
    let dir = tempfile::tempdir().unwrap();
    let (s, f) = write_sample(dir.path());
    assert_eq!(read_header_shape(&s).unwrap(), vec![4, H as u64, W as u64]);
    assert_eq!(read_header_shape(&f).unwrap(), vec![10, DIM as u64]);

    let v3 = read_view_features(&s, &f, 3).unwrap();
    assert_eq!((v3.width, v3.height, v3.dim), (W, H, DIM));
    assert_eq!(v3.feature_rows, vec![6, 7, 8, 9]);
    assert_eq!(v3.masks_visible, 3);
    assert_eq!(v3.features, sample_features(10)[6 * DIM..].to_vec());
    assert_eq!(&v3.mask_ids[..6], &[0, -1, 1, -1, 2, -1]);

    let v1 = read_view_features(&s, &f, 1).unwrap();
    assert_eq!(v1.feature_rows, vec![3, 4]);
    assert_eq!(&v1.mask_ids[..4], &[0, -1, 1, -1]);
    let v0 = read_view_features(&s, &f, 0).unwrap();
    assert_eq!(v0.feature_rows, vec![0, 1, 2]);

    let m = read_segmentation(&s, 2).unwrap();
    assert_eq!((m.start, m.end, m.level_max), (5, Some(6), [2, 4, 5, 8]));
    assert!(read_segmentation(&s, 4)
        .unwrap_err()
        .to_string()
        .contains("level 4"));
}

#[test]
fn integer_segmentation_dtypes_accepted() {
    let dir = tempfile::tempdir().unwrap();
    let (s, f) = write_sample(dir.path());
    let seg = sample_seg();
    write_npy(&s, &[4, H as u64, W as u64], &seg, npyz::Order::C);
    assert_eq!(read_view_features(&s, &f, 3).unwrap().masks_visible, 3);
    let seg64: Vec<i64> = seg.iter().map(|&v| v as i64).collect();
    write_npy(&s, &[4, H as u64, W as u64], &seg64, npyz::Order::C);
    assert_eq!(read_view_features(&s, &f, 3).unwrap().masks_visible, 3);
}

fn err_contains(e: SceneError, words: &[&str]) {
    let e = e.to_string();
    for w in words {
        assert!(e.contains(w), "{e:?} lacks {w:?}");
    }
}

#[test]
fn id_outside_table() {
    let dir = tempfile::tempdir().unwrap();
    let mut seg = sample_seg();
    seg[3 * H * W + 1] = 10; // table has rows 0..=9
    write_language_features(dir.path(), "v", &seg, H, W, &sample_features(10), DIM).unwrap();
    let (s, f) = feature_paths(dir.path(), "v");
    err_contains(
        read_view_features(&s, &f, 3).unwrap_err(),
        &["v_s.npy", "level 3", "id 10", "10 rows"],
    );
}

#[test]
fn id_of_lower_level() {
    let dir = tempfile::tempdir().unwrap();
    let mut seg = sample_seg();
    seg[3 * H * W + 1] = 4; // belongs to level 1
    write_language_features(dir.path(), "v", &seg, H, W, &sample_features(10), DIM).unwrap();
    let (s, f) = feature_paths(dir.path(), "v");
    err_contains(
        read_view_features(&s, &f, 3).unwrap_err(),
        &["v_s.npy", "level 3", "id 4", "lower level"],
    );
}

#[test]
fn bad_values() {
    let dir = tempfile::tempdir().unwrap();
    let (s, f) = write_sample(dir.path());
    let shape = [4, H as u64, W as u64];
    let mut seg: Vec<f32> = sample_seg().iter().map(|&v| v as f32).collect();
    seg[5] = 1.5;
    write_npy(&s, &shape, &seg, npyz::Order::C);
    err_contains(read_segmentation(&s, 3).unwrap_err(), &["v_s.npy", "1.5"]);
    seg[5] = f32::NAN;
    write_npy(&s, &shape, &seg, npyz::Order::C);
    err_contains(read_segmentation(&s, 3).unwrap_err(), &["v_s.npy", "NaN"]);
    seg[5] = -2.0;
    write_npy(&s, &shape, &seg, npyz::Order::C);
    err_contains(read_segmentation(&s, 3).unwrap_err(), &["v_s.npy", "-2"]);

    let mut feats = sample_features(10);
    feats[3 * DIM + 2] = f32::INFINITY;
    write_npy(&f, &[10, DIM as u64], &feats, npyz::Order::C);
    err_contains(
        read_features(&f).unwrap_err(),
        &["v_f.npy", "non-finite", "row 3"],
    );
}

#[test]
fn wrong_shape_dtype_order() {
    let dir = tempfile::tempdir().unwrap();
    let (s, f) = write_sample(dir.path());
    write_npy(&s, &[H as u64, W as u64], &[0f32; H * W], npyz::Order::C);
    err_contains(
        read_segmentation(&s, 3).unwrap_err(),
        &["v_s.npy", "expected shape (4, H, W)", "[3, 4]"],
    );
    write_npy(&f, &[10, DIM as u64], &vec![0f64; 10 * DIM], npyz::Order::C);
    err_contains(
        read_features(&f).unwrap_err(),
        &["v_f.npy", "expected float32", "<f8"],
    );
    write_npy(
        &f,
        &[10, DIM as u64],
        &vec![0f32; 10 * DIM],
        npyz::Order::Fortran,
    );
    err_contains(read_features(&f).unwrap_err(), &["v_f.npy", "fortran"]);
    write_npy(&f, &[10, DIM as u64], &[0u8; 10 * DIM], npyz::Order::C);
    err_contains(read_features(&f).unwrap_err(), &["v_f.npy", "dtype"]);
}

#[test]
fn corrupt_files() {
    let dir = tempfile::tempdir().unwrap();
    let (s, f) = write_sample(dir.path());
    let bytes = std::fs::read(&f).unwrap();
    std::fs::write(&f, &bytes[..bytes.len() - 4]).unwrap();
    err_contains(
        read_header_shape(&f).unwrap_err(),
        &["v_f.npy", "truncated"],
    );
    let mut extra = bytes.clone();
    extra.extend([0u8; 4]);
    std::fs::write(&f, &extra).unwrap();
    err_contains(read_header_shape(&f).unwrap_err(), &["v_f.npy", "trailing"]);
    std::fs::write(&f, b"PK\x03\x04 not npy").unwrap();
    err_contains(read_header_shape(&f).unwrap_err(), &["v_f.npy", "magic"]);
    std::fs::write(&f, b"\x93NU").unwrap();
    err_contains(read_header_shape(&f).unwrap_err(), &["v_f.npy"]);
    // A header that claims a huge length, and one whose shape product overflows u64.
    let mut long = b"\x93NUMPY\x02\x00".to_vec();
    long.extend(u32::MAX.to_le_bytes());
    std::fs::write(&s, &long).unwrap();
    err_contains(read_header_shape(&s).unwrap_err(), &["v_s.npy", "header"]);
    let text =
        "{'descr': '<f4', 'fortran_order': False, 'shape': (4294967296, 4294967296, 16), }\n";
    let mut huge = b"\x93NUMPY\x01\x00".to_vec();
    huge.extend((text.len() as u16).to_le_bytes());
    huge.extend(text.as_bytes());
    std::fs::write(&s, &huge).unwrap();
    err_contains(read_header_shape(&s).unwrap_err(), &["v_s.npy", "overflow"]);
}

#[test]
fn writer_checks_lengths() {
    let dir = tempfile::tempdir().unwrap();
    assert!(write_language_features(dir.path(), "v", &[0; 5], H, W, &[0.0; 8], DIM).is_err());
    assert!(write_language_features(dir.path(), "v", &sample_seg(), H, W, &[0.0; 7], DIM).is_err());
}

#[test]
fn scene_tiny_view() {
    let Some(root) = scene_tiny() else { return };
    let (s, f) = feature_paths(&root.join("language_features"), "frame_00001");
    assert_eq!(read_header_shape(&s).unwrap(), vec![4, 120, 160]);
    let v = read_view_features(&s, &f, 3).unwrap();
    assert_eq!(v.dim, 512);
    let k = v.feature_rows.len();
    assert!(k > 0 && v.masks_visible <= k);
    assert!(v.mask_ids.iter().all(|&i| i >= -1 && (i as i64) < k as i64));
}

/// A `.npy` file written byte by byte: version 1, `descr`, C order, `shape`, then `data`.
fn raw_npy(path: &Path, descr: &str, shape: &[usize], data: &[u8]) {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let mut dict = format!(
        "{{'descr': '{descr}', 'fortran_order': False, 'shape': ({},), }}",
        dims.join(", ")
    );
    while (10 + dict.len() + 1) % 64 != 0 {
        dict.push(' ');
    }
    dict.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    bytes.extend_from_slice(dict.as_bytes());
    bytes.extend_from_slice(data);
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn segmentation_reads_alike_in_either_byte_order_and_across_read_blocks() {
    // 4 × 150 × 200 ids: 480 000 bytes as f32, several of the reader's 64 KiB blocks.
    let (h, w) = (150usize, 200usize);
    let plane = h * w;
    let ids: Vec<i32> = (0..4 * plane)
        .map(|i| {
            let (l, p) = (i / plane, i % plane);
            if p % 7 == 0 {
                -1
            } else {
                (l * 10 + p % 10) as i32
            }
        })
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v_s.npy");
    let mut expected = None;
    for (descr, bytes) in [
        (
            "<f4",
            ids.iter()
                .flat_map(|&v| (v as f32).to_le_bytes())
                .collect::<Vec<u8>>(),
        ),
        (
            ">f4",
            ids.iter().flat_map(|&v| (v as f32).to_be_bytes()).collect(),
        ),
        (
            "<f8",
            ids.iter().flat_map(|&v| (v as f64).to_le_bytes()).collect(),
        ),
        (
            ">i2",
            ids.iter().flat_map(|&v| (v as i16).to_be_bytes()).collect(),
        ),
        (
            "<i2",
            ids.iter().flat_map(|&v| (v as i16).to_le_bytes()).collect(),
        ),
        (
            "<i8",
            ids.iter().flat_map(|&v| (v as i64).to_le_bytes()).collect(),
        ),
    ] {
        raw_npy(&path, descr, &[4, h, w], &bytes);
        let map = read_segmentation(&path, 2).unwrap();
        assert_eq!(map.ids, ids[2 * plane..3 * plane], "{descr}");
        let got = (map.start, map.end, map.level_max);
        assert_eq!(*expected.get_or_insert(got), got, "{descr}");
    }
    assert_eq!(expected, Some((20, Some(30), [9, 19, 29, 39])));
    // A bad id in the last block is still found, at its element.
    let mut bad: Vec<u8> = ids.iter().flat_map(|&v| (v as f32).to_le_bytes()).collect();
    let last = 4 * plane - 1;
    bad[4 * last..].copy_from_slice(&2_147_483_648.0f32.to_le_bytes());
    raw_npy(&path, "<f4", &[4, h, w], &bad);
    err_contains(
        read_segmentation(&path, 0).unwrap_err(),
        &["v_s.npy", "2147483648", &format!("element {last}")],
    );
}
