//! Conformance (b): the mask generator, masks_update and the segmentation maps against the
//! reference fork + LangSplat run with the synthetic decoder (tests/fixtures/synthetic*, made by
//! models/reference/langsplat_reference.py). Set LIGHTSPLAT_MASK_FIXTURES to read another copy.

mod masks_support;

use lightsplat_preprocess::levels::{masks_update, seg_maps, MaskNmsParams};
use lightsplat_preprocess::masks::{generate, GeneratorParams};
use masks_support::*;

fn conformance(case: &str, single: bool, test: &str) {
    let dir = fixtures_dir().join(case);
    // The fixtures are committed: their absence is a broken checkout, not a skip.
    assert!(
        dir.join("amg.json.gz").exists(),
        "{test}: {} has no amg.json.gz",
        dir.display()
    );
    let image = load_png(&dir.join("image.png"));
    let mut decoder = SyntheticDecoder::new(single);
    let mut batches = 0;
    let levels = generate(
        &image,
        &mut decoder,
        &GeneratorParams::default(),
        &mut |_| batches += 1,
    )
    .expect("generate");
    assert_eq!(batches, 5 * 16, "5 crops of 1024 points in batches of 64");
    let (h, w, amg) = read_levels(&dir.join("amg.json.gz"));
    assert_eq!((h, w), (image.height, image.width));
    let amg_summary = compare_levels(&format!("{case} amg"), &levels, &amg);
    let updated = masks_update(&levels, &MaskNmsParams::default());
    let (_, _, expected_updated) = read_levels(&dir.join("updated.json.gz"));
    let updated_summary = compare_levels(&format!("{case} updated"), &updated, &expected_updated);
    let seg_path = dir.join("seg.npy.gz");
    let expected_seg = npy_f32(&read_gz(&seg_path));
    let ours = seg_maps(&updated, h, w);
    assert_eq!(ours.len(), expected_seg.len());
    let differing = ours
        .iter()
        .zip(&expected_seg)
        .filter(|(a, b)| **a as f32 != **b)
        .count();
    println!("{case}: amg per level (masks, bit-identical, worst IoU) {amg_summary:?}; updated {updated_summary:?}; seg pixels differing {differing} of {}", ours.len());
    assert!(
        differing <= ours.len() / 1000,
        "{case}: {differing} seg-map pixels differ"
    );
}

#[test]
fn synthetic_multimask_matches_the_reference() {
    conformance(
        "synthetic",
        false,
        "synthetic_multimask_matches_the_reference",
    );
}

#[test]
fn synthetic_single_mask_matches_the_reference() {
    conformance(
        "synthetic-single",
        true,
        "synthetic_single_mask_matches_the_reference",
    );
}
