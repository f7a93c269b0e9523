//! Composes every WGSL kernel (the constants of `src/constants.rs` first, then the shader file)
//! into `OUT_DIR`, and validates each with naga: a shader that does not parse or validate fails
//! the build, with naga's message pointing at the line.

use std::path::PathBuf;

include!("src/constants.rs");

fn main() {
    println!("cargo:rerun-if-changed=src/constants.rs");
    println!("cargo:rerun-if-changed=shaders");
    let out = PathBuf::from(std::env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let prelude = wgsl_prelude();
    let mut failures = Vec::new();
    for (file, entries) in SHADERS {
        let path = PathBuf::from("shaders").join(file);
        println!("cargo:rerun-if-changed={}", path.display());
        let body = match std::fs::read_to_string(&path) {
            Ok(b) => b,
            Err(e) => {
                failures.push(format!("{}: {e}", path.display()));
                continue;
            }
        };
        let source = format!("{prelude}{body}");
        match validate(&source, entries) {
            Ok(()) => {}
            Err(e) => failures.push(format!("{file}:\n{e}")),
        }
        if let Err(e) = std::fs::write(out.join(file), &source) {
            failures.push(format!("writing {file} to OUT_DIR: {e}"));
        }
    }
    if !failures.is_empty() {
        panic!(
            "WGSL shaders do not validate (line numbers count the {} lines of generated constants \
             first):\n\n{}",
            prelude.lines().count(),
            failures.join("\n\n")
        );
    }
}

fn validate(source: &str, entries: &[&str]) -> Result<(), String> {
    let module = naga::front::wgsl::parse_str(source).map_err(|e| e.emit_to_string(source))?;
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::empty(),
    )
    .validate(&module)
    .map_err(|e| e.emit_to_string(source))?;
    for entry in entries.iter() {
        if !module.entry_points.iter().any(|e| e.name == *entry) {
            return Err(format!("entry point {entry} is missing"));
        }
    }
    Ok(())
}
