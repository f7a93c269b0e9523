//! One command-line grammar (issue 29 item 7), checked on the built binary: every command that
//! reads a field takes it as its first positional FIELD and a scene as SCENE after it; no
//! `--help` names a flag its command does not take (a flag of another command is named as
//! `lightsplat OTHER --flag`, and is checked against OTHER); the text tower is `--encoder`,
//! never `--model`; the older spellings still work where they can mean one thing
//! (`--scene DIR`, `--model`, `--embeddings`, `--as colours`) and `eval SCENE --field F`
//! fails naming the new form; `serve` listens on a host name and on `--host`/`--port`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

use lightsplat_bench::toy::{write_toy_scene, ToySpec};

use crate::server::Server;

fn lightsplat(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lightsplat"))
        .args(args)
        .output()
        .expect("run lightsplat")
}

fn stdout_of(args: &[&str]) -> String {
    let o = lightsplat(args);
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout).unwrap()
}

/// The commands with their one-line abouts, from the top-level help's `Commands:` section.
fn commands() -> Vec<(String, String)> {
    let top = stdout_of(&["--help"]);
    top.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| !l.trim().is_empty())
        .filter_map(|l| {
            let l = l.trim();
            let (name, about) = l.split_once(' ')?;
            (name != "help").then(|| (name.to_string(), about.trim().to_string()))
        })
        .collect()
}

/// One command's `--help`: the text, the usage line, its positional arguments in order, and
/// the long flags it lists (globals included).
struct Help {
    text: String,
    usage: String,
    positionals: Vec<String>,
    flags: BTreeSet<String>,
}

fn help(command: &str) -> Help {
    let text = stdout_of(&[command, "--help"]);
    let usage = text
        .lines()
        .find(|l| l.starts_with("Usage: "))
        .unwrap_or_else(|| panic!("{command}: no usage line"))
        .to_string();
    let positionals = text
        .lines()
        .skip_while(|l| !l.starts_with("Arguments:"))
        .skip(1)
        // The long layout puts a blank line between arguments: up to the next section.
        .take_while(|l| !l.starts_with("Options:"))
        .filter(|l| l.starts_with("  <") || l.starts_with("  ["))
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .collect();
    // Option lines: "  -q, --quiet ..." or "      --out <FILE> ..." (help paragraphs are
    // indented further).
    let flags = text
        .lines()
        .filter_map(|l| {
            let decl = l.strip_prefix("      --").or_else(|| {
                l.strip_prefix("  -")
                    .and_then(|r| r.split_once(", --"))
                    .map(|(_, r)| r)
            })?;
            let name: String = decl
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '-')
                .collect();
            (!name.is_empty()).then(|| format!("--{name}"))
        })
        .collect();
    Help {
        text,
        usage,
        positionals,
        flags,
    }
}

/// Every `--flag` written in `text` (a word starting with two dashes and a letter).
fn flags_in(text: &str) -> Vec<String> {
    let chars: Vec<char> = text.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i + 2 < chars.len() {
        let starts_word = i == 0 || !(chars[i - 1].is_alphanumeric() || chars[i - 1] == '-');
        if starts_word
            && chars[i] == '-'
            && chars[i + 1] == '-'
            && chars[i + 2].is_ascii_lowercase()
        {
            let mut j = i + 2;
            while j < chars.len() && (chars[j].is_ascii_alphanumeric() || chars[j] == '-') {
                j += 1;
            }
            let flag: String = chars[i..j].iter().collect();
            out.push(flag.trim_end_matches('-').to_string());
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

/// The flags `text` names, each with the command it must belong to: `own`, or OTHER inside a
/// code span `` `lightsplat OTHER ...` ``.
fn named_flags<'a>(
    text: &str,
    own: &'a str,
    commands: &'a BTreeSet<String>,
) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for (k, part) in text.split('`').enumerate() {
        let mut owner = own.to_string();
        if k % 2 == 1 {
            let mut words = part.split_whitespace();
            if words.next() == Some("lightsplat") {
                if let Some(other) = words.next().filter(|w| commands.contains(*w)) {
                    owner = other.to_string();
                }
            }
        }
        out.extend(flags_in(part).into_iter().map(|f| (owner.clone(), f)));
    }
    out
}

/// Commands that read a field (its first positional) and those that read a scene.
const READS_FIELD: [&str; 6] = ["select", "segment", "render", "edit", "export", "eval"];
const READS_SCENE: [&str; 7] = [
    "distill", "bench", "ablate", "eval", "render", "edit", "export",
];

#[test]
fn every_help_follows_the_grammar_and_names_only_flags_that_exist() {
    let commands = commands();
    let names: BTreeSet<String> = commands.iter().map(|(n, _)| n.clone()).collect();
    for c in READS_FIELD.iter().chain(&READS_SCENE) {
        assert!(names.contains(*c), "no command {c} in {names:?}");
    }
    let helps: BTreeMap<String, Help> = names.iter().map(|n| (n.clone(), help(n))).collect();
    let mut wrong = Vec::new();
    for (name, h) in &helps {
        // Positions: FIELD first, SCENE after it.
        let field = READS_FIELD.contains(&name.as_str());
        let scene = READS_SCENE.contains(&name.as_str());
        let expected: Vec<&str> = match (field, scene) {
            (true, true) => vec!["<FIELD>", "[SCENE]"],
            (true, false) => vec!["<FIELD>"],
            (false, true) => vec!["[SCENE]"],
            (false, false) => vec![],
        };
        if !expected.is_empty() && h.positionals != expected {
            wrong.push(format!(
                "{name}: positionals {:?}, expected {expected:?}",
                h.positionals
            ));
        }
        if field && scene {
            let (f, s) = (h.usage.find("<FIELD>"), h.usage.find("[SCENE]"));
            if !matches!((f, s), (Some(f), Some(s)) if f < s) {
                wrong.push(format!(
                    "{name}: usage {:?} has not FIELD before SCENE",
                    h.usage
                ));
            }
        }
        // Every flag the help names is one it takes (or, in `lightsplat OTHER ...`, OTHER's).
        for (owner, flag) in named_flags(&h.text, name, &names) {
            if flag == "--model" {
                wrong.push(format!("{name}: its help says --model"));
            }
            if !helps[&owner].flags.contains(&flag) {
                wrong.push(format!(
                    "{name}: its help names {flag}, which {owner} does not take"
                ));
            }
        }
    }
    // The top-level list: each about names only its own command's flags.
    for (name, about) in &commands {
        for (owner, flag) in named_flags(about, name, &names) {
            if !helps[&owner].flags.contains(&flag) {
                wrong.push(format!(
                    "top-level about of {name}: {flag} is not {owner}'s"
                ));
            }
        }
    }
    // The text tower is --encoder wherever a text is encoded.
    for name in [
        "select", "segment", "render", "edit", "export", "eval", "ablate", "bench", "demo",
        "synth", "embed", "serve",
    ] {
        if !helps[name].flags.contains("--encoder") {
            wrong.push(format!("{name}: no --encoder"));
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    // What the help must say (items 5 and 8 of the issue).
    let select = &helps["select"].text;
    assert!(
        select.contains("[possible values: json, indices, u32, bitmask]"),
        "{select}"
    );
    assert!(helps["segment"].text.contains("uint16"));
    assert!(commands
        .iter()
        .any(|(n, a)| n == "segment" && a.contains("uint16") && !a.contains("int32")));
    assert!(
        helps["export"].text.contains("colors"),
        "{}",
        helps["export"].text
    );
}

/// A small toy scene (64-dimensional features) and its field, distilled by the CLI.
fn scene_and_field(dir: &Path) -> (PathBuf, PathBuf) {
    let scene = dir.join("scene");
    let spec = ToySpec {
        gaussians_per_object: 400,
        views: 8,
        ..ToySpec::default()
    };
    write_toy_scene(&scene, &spec).unwrap();
    let field = dir.join("field");
    let o = lightsplat(&[
        "-q",
        "distill",
        scene.to_str().unwrap(),
        "--out",
        field.to_str().unwrap(),
        "--noise",
        "20",
        "--backend",
        "cpu",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    (scene, field)
}

/// Runs `args` with `--out OUT` and returns what it wrote.
fn written(args: &[&str], out: &Path) -> Vec<u8> {
    let mut all: Vec<&str> = vec!["-q"];
    all.extend_from_slice(args);
    all.extend(["--out", out.to_str().unwrap()]);
    let o = lightsplat(&all);
    assert!(
        o.status.success(),
        "{all:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    std::fs::read(out).unwrap()
}

#[test]
fn the_older_spellings_do_what_they_did_or_name_the_new_form() {
    let dir = tempfile::tempdir().unwrap();
    let (scene, field) = scene_and_field(dir.path());
    let (s, f) = (scene.to_str().unwrap(), field.to_str().unwrap());
    let out = |name: &str| dir.path().join(name);
    let query = out("q.json");
    let mut e = vec![0.0f32; 64];
    e[0] = 1.0;
    std::fs::write(&query, serde_json::to_string(&e).unwrap()).unwrap();
    let q = query.to_str().unwrap();
    let ply = scene.join("point_cloud.ply");

    // render: FIELD SCENE, the hidden --scene, and with --ply (an edit's way) alike.
    let mask = [
        "--embedding",
        q,
        "--camera",
        "frame_00003",
        "--mode",
        "multi",
    ];
    let new = written(&[&["render", f, s][..], &mask].concat(), &out("a.png"));
    let old = written(
        &[&["render", f, "--scene", s][..], &mask].concat(),
        &out("b.png"),
    );
    assert_eq!(new, old, "render FIELD SCENE vs render FIELD --scene SCENE");
    let with_ply = written(
        &[&["render", f, s, "--ply", ply.to_str().unwrap()][..], &mask].concat(),
        &out("c.png"),
    );
    assert_eq!(new, with_ply, "render FIELD SCENE --ply SCENE's PLY");
    let ls = ["-s", s, "-m", s];
    let split = written(&[&["render", f][..], &ls, &mask].concat(), &out("d.png"));
    assert_eq!(new, split, "render FIELD -s DATA -m MODEL");
    // Without a scene, render says what it needs (as it refused before).
    let o = lightsplat(
        &[
            &["render", f, "--ply", ply.to_str().unwrap()][..],
            &mask,
            &["--out", "/dev/null"],
        ]
        .concat(),
    );
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("render needs the scene") && err.contains("SCENE"),
        "{err}"
    );
    // Both spellings at once are one given twice.
    let o = lightsplat(
        &[
            &["render", f, s, "--scene", s][..],
            &mask,
            &["--out", "/dev/null"],
        ]
        .concat(),
    );
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );

    // edit and export: FIELD SCENE and the hidden --scene.
    let remove = ["--clusters", "0", "--op", "remove"];
    let new = written(&[&["edit", f, s][..], &remove].concat(), &out("a.ply"));
    let old = written(
        &[&["edit", f, "--scene", s][..], &remove].concat(),
        &out("b.ply"),
    );
    assert_eq!(new, old, "edit");
    // recolor and its British spelling on the command line.
    let us = written(
        &["edit", f, s, "--clusters", "0", "--op", "recolor=#102030"],
        &out("c.ply"),
    );
    let gb = written(
        &["edit", f, s, "--clusters", "0", "--op", "recolour=#102030"],
        &out("d.ply"),
    );
    assert_eq!(us, gb, "recolor vs recolour");
    // export --as colors, and colours as it was.
    let us = written(&["export", f, s, "--as", "colors"], &out("e.ply"));
    let gb = written(
        &["export", f, "--scene", s, "--as", "colours"],
        &out("f.ply"),
    );
    assert_eq!(us, gb, "--as colors vs --as colours");

    // segment: --class-embeddings and the older --embeddings.
    let classes = out("classes.json");
    let mut rows = vec![vec![0.0f32; 64]; 2];
    rows[0][0] = 1.0;
    rows[1][1] = 1.0;
    std::fs::write(&classes, serde_json::to_string(&rows).unwrap()).unwrap();
    let c = classes.to_str().unwrap();
    let new = written(&["segment", f, "--class-embeddings", c], &out("a.npy"));
    let old = written(&["segment", f, "--embeddings", c], &out("b.npy"));
    assert_eq!(new, old, "segment");

    // --encoder and the older --model open the same file (a missing one: the same error, not
    // a usage error).
    let missing = out("no-such-encoder.onnx");
    let m = missing.to_str().unwrap();
    let a = lightsplat(&["embed", "a chair", "--encoder", m]);
    let b = lightsplat(&["embed", "a chair", "--model", m]);
    assert_eq!(
        a.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&a.stderr)
    );
    assert_eq!(a.status.code(), b.status.code());
    assert_eq!(a.stderr, b.stderr);

    // eval: the scene-first order is refused with the new form named.
    for args in [
        vec!["eval", s, "--field", f],
        vec!["eval", "-s", s, "-m", s, "--field", f],
    ] {
        let o = lightsplat(&args);
        assert!(!o.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("eval takes the field first: lightsplat eval FIELD SCENE"),
            "{args:?}: {err}"
        );
    }
    // select writes only what it can: png and ply are render's and export's.
    let o = lightsplat(&["select", f, "--embedding", q, "--format", "png"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("json, indices, u32, bitmask"));
}

/// `serve` with `args` (and a temporary data directory), once it has printed its address.
fn serve(data: &Path, args: &[&str]) -> Server {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_lightsplat"));
    cmd.arg("serve")
        .args(args)
        .arg("--data")
        .arg(data)
        .env_remove("LIGHTSPLAT_ADDR");
    Server::spawn(cmd)
}

#[test]
fn serve_listens_on_a_host_name_and_on_host_and_port() {
    let client = reqwest::blocking::Client::builder()
        .timeout(Duration::from_secs(60))
        .build()
        .unwrap();
    for args in [
        vec!["--addr", "localhost:0"],
        vec!["--host", "127.0.0.1", "--port", "0"],
        vec!["--port", "0"],
    ] {
        let data = tempfile::tempdir().unwrap();
        let server = serve(data.path(), &args);
        let base = server.base.clone();
        let r = client.get(server.url("/readyz")).send();
        server.kill();
        let r = r.unwrap_or_else(|e| panic!("{args:?}: /readyz at {base}: {e}"));
        assert_eq!(r.status().as_u16(), 200, "{args:?}");
        if args.contains(&"--host") || args == ["--port", "0"] {
            assert!(base.starts_with("http://127.0.0.1:"), "{args:?}: {base}");
        }
    }
    // --addr and --host/--port are one address given twice; a bad one is named before
    // anything is opened.
    let data = tempfile::tempdir().unwrap();
    let d = data.path().to_str().unwrap();
    let o = lightsplat(&["serve", "--data", d, "--addr", "127.0.0.1:0", "--port", "1"]);
    assert_eq!(o.status.code(), Some(2));
    let o = lightsplat(&["serve", "--data", d, "--addr", "localhost:http"]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--addr localhost:http") && err.contains("port"),
        "{err}"
    );
}
