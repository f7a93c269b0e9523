//! Corpus replay: every committed input of `fuzz/corpus/<target>/` (the seeds and every input
//! that once crashed a reader) goes once through the very code its cargo-fuzz target runs
//! (`fuzz/checks.rs`, included here as `crate::fuzz_checks`), on stable, in the ordinary test
//! run; then a short smoke run of seeded random mutations of that corpus. Neither is
//! coverage-guided; `scripts/dev/fuzz.sh` (nightly, libFuzzer) is the real fuzzing
//! (docs/fuzzing.md).

use std::collections::BTreeSet;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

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

/// The message a panic carried (empty when it was not a string).
fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_default()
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
                let msg = panic_message(panic.as_ref());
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

/// A mutation of `input`: one to four random edits of the kinds that break readers (bit flips,
/// boundary bytes, truncation, a repeated or deleted slice, random bytes, a splice of `other`).
fn mutate(rng: &mut ChaCha8Rng, input: &[u8], other: &[u8]) -> Vec<u8> {
    const BOUNDARY: [u8; 8] = [0x00, 0x01, 0x7f, 0x80, 0xfe, 0xff, b'9', b'-'];
    let mut data = input.to_vec();
    for _ in 0..rng.random_range(1..=4) {
        let len = data.len();
        let at = rng.random_range(0..=len);
        match rng.random_range(0..7) {
            0 if len > 0 => {
                let i = rng.random_range(0..len);
                data[i] ^= 1 << rng.random_range(0..8);
            }
            1 if len > 0 => {
                let i = rng.random_range(0..len);
                data[i] = BOUNDARY[rng.random_range(0..BOUNDARY.len())];
            }
            2 => data.truncate(at),
            3 if at < len => {
                let end = rng.random_range(at..=len.min(at + 64));
                let slice = data[at..end].to_vec();
                let times = rng.random_range(1..=8);
                for _ in 0..times {
                    data.splice(at..at, slice.iter().copied());
                }
            }
            4 if at < len => {
                let end = rng.random_range(at..=len.min(at + 64));
                data.drain(at..end);
            }
            5 => {
                let n = rng.random_range(1..=16);
                let bytes: Vec<u8> = (0..n).map(|_| rng.random()).collect();
                data.splice(at..at, bytes);
            }
            _ => {
                let from = rng.random_range(0..=other.len());
                data.truncate(at);
                data.extend_from_slice(&other[from..]);
            }
        }
    }
    data
}

/// A short smoke run in CI, on stable: each target's check on seeded random mutations of its
/// committed corpus for a bounded time (0.8 s a target; `LIGHTSPLAT_FUZZ_SMOKE_SECONDS` sets
/// another). Not coverage-guided, so it reaches far less than `scripts/dev/fuzz.sh`; it catches a
/// reader that panics or breaks its promise on a nearby malformed input. A failing input is
/// written to `target/fuzz-smoke/<target>-<n>` (replayable by copying it into the corpus).
#[test]
fn seeded_mutations_of_the_corpus_pass_their_target_checks() {
    let seconds: f64 = std::env::var("LIGHTSPLAT_FUZZ_SMOKE_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.8);
    let out = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("target")
        .join("fuzz-smoke");
    let mut failures = Vec::new();
    let mut report = Vec::new();
    for (t, &(name, check)) in TARGETS.iter().enumerate() {
        let corpus: Vec<Vec<u8>> = corpus_files(&fuzz_dir().join("corpus").join(name))
            .iter()
            .map(|f| std::fs::read(f).unwrap())
            .collect();
        let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0000 + t as u64);
        let start = Instant::now();
        let mut runs = 0usize;
        while start.elapsed().as_secs_f64() < seconds && failures.len() < 10 {
            let input = &corpus[rng.random_range(0..corpus.len())];
            let other = &corpus[rng.random_range(0..corpus.len())];
            let data = mutate(&mut rng, input, other);
            runs += 1;
            if let Err(panic) = catch_unwind(AssertUnwindSafe(|| check(&data))) {
                let msg = panic_message(panic.as_ref());
                std::fs::create_dir_all(&out).unwrap();
                let file = out.join(format!("{name}-{runs}"));
                std::fs::write(&file, &data).unwrap();
                failures.push(format!("{name}: {msg} (input saved to {})", file.display()));
            }
        }
        report.push(format!("{name} {runs}"));
    }
    println!(
        "fuzz smoke: {:.1} s a target, mutated inputs run: {}",
        seconds,
        report.join(", ")
    );
    assert!(
        failures.is_empty(),
        "{} mutated inputs failed their target's check:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
