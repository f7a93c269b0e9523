//! Corpus replay, not fuzzing: every committed input of `fuzz/corpus/<target>/` (the seeds and
//! every input that once crashed a reader) goes once through the very code its cargo-fuzz target
//! runs (`fuzz/checks.rs`, included here as `crate::fuzz_checks`), on stable, in the ordinary
//! test run. It finds no new inputs; `scripts/fuzz.sh` (nightly, libFuzzer) does that
//! (docs/fuzzing.md).

use std::collections::BTreeSet;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::fuzz_checks::TARGETS;

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz")
}

/// The regular files directly in `dir`, sorted; a panic when `dir` is missing or has none, so a
/// renamed or emptied corpus cannot make the replay pass by replaying nothing.
fn corpus_files(dir: &Path) -> Vec<PathBuf> {
    let entries = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("corpus directory {} is missing: {e}", dir.display()));
    let mut files: Vec<PathBuf> = entries
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    assert!(
        !files.is_empty(),
        "corpus directory {} has no inputs",
        dir.display()
    );
    files
}

#[test]
fn every_committed_fuzz_corpus_input_passes_its_target_check() {
    let start = Instant::now();
    let mut failures = Vec::new();
    let mut inputs = 0;
    for &(name, check) in TARGETS {
        for file in corpus_files(&fuzz_dir().join("corpus").join(name)) {
            let data = std::fs::read(&file).unwrap();
            inputs += 1;
            if let Err(panic) = catch_unwind(AssertUnwindSafe(|| check(&data))) {
                let msg = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                failures.push(format!("{name}: {}: {msg}", file.display()));
            }
        }
    }
    println!(
        "corpus replay: {inputs} inputs of {} targets in {:.2?}",
        TARGETS.len(),
        start.elapsed()
    );
    assert!(
        failures.is_empty(),
        "{} of {inputs} corpus inputs failed their target's check:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

/// The replay covers every fuzz target: each `fuzz/fuzz_targets/<name>.rs` is in `TARGETS` and
/// calls `checks::<name>`, and every corpus directory belongs to a target.
#[test]
fn every_fuzz_target_and_corpus_directory_is_replayed() {
    let names: BTreeSet<&str> = TARGETS.iter().map(|&(n, _)| n).collect();
    assert_eq!(names.len(), TARGETS.len(), "a target is listed twice");
    let mut wrappers = BTreeSet::new();
    for e in std::fs::read_dir(fuzz_dir().join("fuzz_targets")).unwrap() {
        let path = e.unwrap().path();
        let stem = path.file_stem().unwrap().to_string_lossy().into_owned();
        let src = std::fs::read_to_string(&path).unwrap();
        assert!(
            src.contains(&format!("checks::{stem}(data)")),
            "{} does not run checks::{stem}",
            path.display()
        );
        wrappers.insert(stem);
    }
    let corpora: BTreeSet<String> = std::fs::read_dir(fuzz_dir().join("corpus"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    let names: BTreeSet<String> = names.into_iter().map(String::from).collect();
    assert_eq!(
        wrappers, names,
        "fuzz/fuzz_targets/*.rs vs fuzz/checks.rs TARGETS"
    );
    assert_eq!(corpora, names, "fuzz/corpus/* vs fuzz/checks.rs TARGETS");
}
