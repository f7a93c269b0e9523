//! CLIP's byte-level BPE tokenizer with OpenCLIP's text cleaning.
//!
//! OpenCLIP (`open_clip.tokenizer.SimpleTokenizer`, `clean='lower'`, the default for every
//! CLIP model LangSplat-style pipelines use) turns a string into ids like this:
//!
//! 1. `ftfy.fix_text` (see [`fix_text`] for the parts reproduced here),
//! 2. `html.unescape` twice (see [`html_unescape`]), then `strip()`,
//! 3. whitespace collapsed (`" ".join(text.split())`) and lower-cased,
//! 4. split with the CLIP word regex and byte-level BPE (delegated to `instant-clip-tokenizer`,
//!    which bundles the same vocabulary and merges),
//! 5. `[SOT] + ids + [EOT]`, truncated to the 77-token context with the last id set to EOT.
//!
//! [`ClipTokenizer::tokenize`] returns the ids up to and including EOT without padding (what a
//! variable-length text tower wants); [`padded`] pads with zeros for a fixed-77 tower.

use std::collections::HashMap;
use std::sync::OnceLock;

use unicode_normalization::UnicodeNormalization;

use crate::html_entities::{HTML5, INVALID_CHARREFS, INVALID_CODEPOINTS};

/// CLIP's text context length.
pub const CONTEXT_LENGTH: usize = 77;
/// `<start_of_text>`.
pub const SOT: i64 = 49406;
/// `<end_of_text>`; the largest id, which is why CLIP pools the EOT position with `argmax(ids)`.
pub const EOT: i64 = 49407;
/// Vocabulary size of the CLIP BPE (`SOT`, `EOT` included).
pub const VOCAB_SIZE: usize = 49408;

/// CLIP BPE tokenizer with OpenCLIP's cleaning. Building one parses the bundled vocabulary
/// (a few milliseconds): build it once and share it (`&self` methods, `Send + Sync`).
pub struct ClipTokenizer {
    bpe: instant_clip_tokenizer::Tokenizer,
    context_length: usize,
}

impl Default for ClipTokenizer {
    fn default() -> Self {
        Self::new()
    }
}

impl std::fmt::Debug for ClipTokenizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClipTokenizer")
            .field("context_length", &self.context_length)
            .finish_non_exhaustive()
    }
}

impl ClipTokenizer {
    /// The CLIP tokenizer with the standard 77-token context.
    pub fn new() -> Self {
        Self::with_context_length(CONTEXT_LENGTH)
    }

    /// A tokenizer that truncates to `context_length` tokens (SOT and EOT included).
    ///
    /// # Panics
    /// If `context_length < 2` (there would be no room for SOT and EOT).
    pub fn with_context_length(context_length: usize) -> Self {
        assert!(context_length >= 2, "context length must hold SOT and EOT");
        let bpe = instant_clip_tokenizer::Tokenizer::new();
        debug_assert_eq!(i64::from(bpe.start_of_text().to_u16()), SOT);
        debug_assert_eq!(i64::from(bpe.end_of_text().to_u16()), EOT);
        Self {
            bpe,
            context_length,
        }
    }

    /// Maximum number of ids [`tokenize`](Self::tokenize) returns.
    pub fn context_length(&self) -> usize {
        self.context_length
    }

    /// Token ids of `text` as OpenCLIP produces them: SOT, the BPE ids of the cleaned text,
    /// EOT; truncated to the context length with EOT kept last. No padding.
    pub fn tokenize(&self, text: &str) -> Vec<i64> {
        self.tokenize_cleaned(&clean_text(text))
    }

    /// Like [`tokenize`](Self::tokenize) for text that already went through [`clean_text`]
    /// (cleaning is idempotent for all practical input, so this only saves the work).
    pub fn tokenize_cleaned(&self, cleaned: &str) -> Vec<i64> {
        let mut tokens = Vec::with_capacity(cleaned.len() + 2);
        tokens.push(self.bpe.start_of_text());
        self.bpe.encode(cleaned, &mut tokens);
        let mut ids: Vec<i64> = tokens.into_iter().map(|t| i64::from(t.to_u16())).collect();
        ids.push(EOT);
        truncate_keep_eot(&mut ids, self.context_length);
        ids
    }
}

/// OpenCLIP's truncation: keep the first `len` ids and make the last one EOT.
fn truncate_keep_eot(ids: &mut Vec<i64>, len: usize) {
    if ids.len() > len {
        ids.truncate(len);
        if let Some(last) = ids.last_mut() {
            *last = EOT;
        }
    }
}

/// `ids` zero-padded to exactly `len` (OpenCLIP pads with 0). Longer input is truncated the
/// way OpenCLIP truncates: the first `len` ids with the last set to EOT.
pub fn padded(ids: &[i64], len: usize) -> Vec<i64> {
    let mut out = ids.to_vec();
    truncate_keep_eot(&mut out, len);
    out.resize(len, 0);
    out
}

/// OpenCLIP's `clean='lower'`: `whitespace_clean(basic_clean(text)).lower()`, where
/// `basic_clean` is `html.unescape(html.unescape(ftfy.fix_text(text))).strip()`.
pub fn clean_text(text: &str) -> String {
    let fixed = fix_text(text);
    let unescaped = html_unescape(&html_unescape(&fixed));
    let mut out = String::with_capacity(unescaped.len());
    for word in unescaped.split(is_py_space).filter(|w| !w.is_empty()) {
        if !out.is_empty() {
            out.push(' ');
        }
        out.push_str(word);
    }
    out.to_lowercase()
}

/// Python's `str.isspace` (what `str.split()` and `str.strip()` use): Unicode White_Space plus
/// the ASCII information separators U+001C..U+001F.
fn is_py_space(c: char) -> bool {
    c.is_whitespace() || ('\u{1c}'..='\u{1f}').contains(&c)
}

// ---------------------------------------------------------------------------------------------
// ftfy.fix_text
// ---------------------------------------------------------------------------------------------

/// The parts of `ftfy.fix_text` (ftfy 6, default configuration) that change CLIP tokens, in
/// ftfy's order and, like ftfy, repeated per line until nothing changes:
///
/// - `unescape_html` (ftfy's strict form: `&name;` / `&#n;` with the semicolon, upper-cased
///   names too; skipped from the first line that contains `<` on, as ftfy's `auto` does),
/// - `fix_c1_controls` (U+0080..U+009F read as windows-1252), `fix_latin_ligatures`,
///   `fix_character_width` (fullwidth/halfwidth forms, U+3000), `uncurl_quotes`,
///   `fix_line_breaks`, `remove_terminal_escapes`, `remove_control_chars`,
/// - NFC normalisation.
///
/// Not reproduced: `fix_encoding` (mojibake detection such as `cafÃ©` → `café`, a heuristic
/// with large tables). Correctly encoded text, which is what queries are, is unaffected by it.
pub fn fix_text(text: &str) -> String {
    let mut unescape = true;
    let mut out = String::with_capacity(text.len());
    for segment in text.split_inclusive('\n') {
        if unescape && segment.contains('<') {
            unescape = false;
        }
        out.push_str(&fix_segment(segment, unescape));
    }
    out
}

fn fix_segment(segment: &str, unescape: bool) -> String {
    let mut text = segment.to_string();
    // ftfy loops until a pass changes nothing; each pass only shrinks or normalises, so this
    // terminates quickly. The bound is a safety net.
    for _ in 0..16 {
        let orig = text.clone();
        if unescape {
            text = ftfy_unescape_html(&text);
        }
        text = text.chars().map(c1_control).collect();
        text = fix_ligatures_and_width(&text);
        text = text
            .chars()
            .map(|c| match c {
                '\u{2bc}' | '\u{2018}'..='\u{201b}' => '\'',
                '\u{201c}'..='\u{201f}' => '"',
                c => c,
            })
            .collect();
        text = fix_line_breaks(&text);
        text = remove_terminal_escapes(&text);
        text.retain(|c| !is_ftfy_control(c));
        text = text.nfc().collect();
        if text == orig {
            break;
        }
    }
    text
}

/// `fix_c1_controls`: C1 controls decoded as (sloppy) windows-1252; the five bytes that
/// windows-1252 leaves undefined stay as they are. Python's `html` table holds the same map.
fn c1_control(c: char) -> char {
    let cp = c as u32;
    if (0x80..=0x9f).contains(&cp) {
        if let Ok(i) = INVALID_CHARREFS.binary_search_by_key(&cp, |&(k, _)| k) {
            if let Some(r) = INVALID_CHARREFS[i].1.chars().next() {
                return r;
            }
        }
    }
    c
}

fn fix_ligatures_and_width(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            // fix_latin_ligatures: ftfy's list (Dutch IJ, Afrikaans ŉ, Serbo-Croatian digraphs,
            // typographic ligatures). Mostly NFKC, except that ﬅ keeps its long s.
            '\u{fb05}' => out.push_str("\u{17f}t"),
            '\u{132}'
            | '\u{133}'
            | '\u{149}'
            | '\u{1c4}'..='\u{1cc}'
            | '\u{1f1}'..='\u{1f3}'
            | '\u{fb00}'..='\u{fb04}'
            | '\u{fb06}' => out.extend(std::iter::once(c).nfkc()),
            // fix_character_width: U+3000 and the halfwidth/fullwidth block whose NFKC differs.
            '\u{3000}' => out.push(' '),
            '\u{ff01}'..='\u{ffef}' => out.extend(std::iter::once(c).nfkc()),
            c => out.push(c),
        }
    }
    out
}

fn fix_line_breaks(text: &str) -> String {
    if !text.contains(['\r', '\u{2028}', '\u{2029}', '\u{85}']) {
        return text.to_string();
    }
    text.replace("\r\n", "\n")
        .replace(['\r', '\u{2028}', '\u{2029}', '\u{85}'], "\n")
}

/// `remove_terminal_escapes`: ANSI `ESC [ (digits|;)* letter`.
fn remove_terminal_escapes(text: &str) -> String {
    if !text.contains('\u{1b}') {
        return text.to_string();
    }
    let chars: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    while i < chars.len() {
        if chars[i] == '\u{1b}' && chars.get(i + 1) == Some(&'[') {
            let mut j = i + 2;
            while j < chars.len() && (chars[j].is_ascii_digit() || chars[j] == ';') {
                j += 1;
            }
            if j < chars.len() && chars[j].is_ascii_alphabetic() {
                i = j + 1;
                continue;
            }
        }
        out.push(chars[i]);
        i += 1;
    }
    out
}

/// `remove_control_chars`: ftfy's CONTROL_CHARS (tab, newlines, form feed and CR survive).
fn is_ftfy_control(c: char) -> bool {
    matches!(c as u32,
        0x00..=0x08 | 0x0b | 0x0e..=0x1f | 0x7f | 0x206a..=0x206f | 0xfeff | 0xfff9..=0xfffc)
}

/// ftfy's entity table: `&name;` for every HTML5 name that ends in `;`, plus the upper-cased
/// form of each all-lowercase name (`&EACUTE;` → `É`) where that form means nothing to
/// `html.unescape`.
fn ftfy_entities() -> &'static HashMap<String, String> {
    static TABLE: OnceLock<HashMap<String, String>> = OnceLock::new();
    TABLE.get_or_init(|| {
        let mut map = HashMap::with_capacity(HTML5.len() * 2);
        for &(name, value) in HTML5 {
            if !name.ends_with(';') {
                continue;
            }
            map.insert(format!("&{name}"), value.to_string());
        }
        for &(name, value) in HTML5 {
            if name.ends_with(';') && name == name.to_lowercase() {
                let upper = format!("&{}", name.to_uppercase());
                if html_unescape(&upper) == upper {
                    map.entry(upper).or_insert_with(|| value.to_uppercase());
                }
            }
        }
        map
    })
}

/// ftfy's `unescape_html`: replaces matches of `&#?[0-9A-Za-z]{1,24};`.
fn ftfy_unescape_html(text: &str) -> String {
    if !text.contains('&') {
        return text.to_string();
    }
    let bytes = text.as_bytes();
    let mut out = String::with_capacity(text.len());
    let mut last = 0;
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] != b'&' {
            i += 1;
            continue;
        }
        let mut j = i + 1;
        if bytes.get(j) == Some(&b'#') {
            j += 1;
        }
        let start = j;
        while j < bytes.len() && j - start < 24 && bytes[j].is_ascii_alphanumeric() {
            j += 1;
        }
        if j == start || bytes.get(j) != Some(&b';') {
            i += 1;
            continue;
        }
        let entity = &text[i..=j];
        let replacement = if let Some(r) = ftfy_entities().get(entity) {
            Some(r.clone())
        } else if entity.starts_with("&#") {
            let u = html_unescape(entity);
            (!u.contains(';')).then_some(u)
        } else {
            None
        };
        if let Some(r) = replacement {
            out.push_str(&text[last..i]);
            out.push_str(&r);
            last = j + 1;
        }
        i = j + 1;
    }
    out.push_str(&text[last..]);
    out
}

// ---------------------------------------------------------------------------------------------
// html.unescape
// ---------------------------------------------------------------------------------------------

fn html5_lookup(name: &str) -> Option<&'static str> {
    HTML5
        .binary_search_by(|&(k, _)| k.as_bytes().cmp(name.as_bytes()))
        .ok()
        .map(|i| HTML5[i].1)
}

/// Python's `html.unescape`: numeric references (decimal or hex, `;` optional, windows-1252
/// fix-ups, invalid code points dropped or replaced by U+FFFD) and the HTML5 named references,
/// including the legacy names without `;` and the longest-prefix rule (`&notit;` → `¬it;`).
pub fn html_unescape(s: &str) -> String {
    if !s.contains('&') {
        return s.to_string();
    }
    let mut out = String::with_capacity(s.len());
    let mut rest = s;
    while let Some(amp) = rest.find('&') {
        out.push_str(&rest[..amp]);
        let after = &rest[amp + 1..];
        match unescape_one(after) {
            Some((replacement, consumed)) => {
                out.push_str(&replacement);
                rest = &after[consumed..];
            }
            None => {
                out.push('&');
                rest = after;
            }
        }
    }
    out.push_str(rest);
    out
}

/// Matches Python's `&(#[0-9]+;?|#[xX][0-9a-fA-F]+;?|[^\t\n\f <&#;]{1,32};?)` at the start of
/// `after` (the text after `&`); returns the replacement and the bytes consumed.
fn unescape_one(after: &str) -> Option<(String, usize)> {
    let b = after.as_bytes();
    if b.first() == Some(&b'#') {
        let (digits_start, radix) = match b.get(1) {
            Some(b'x' | b'X') if b.get(2).is_some_and(u8::is_ascii_hexdigit) => (2, 16),
            Some(c) if c.is_ascii_digit() => (1, 10),
            _ => return None,
        };
        let mut j = digits_start;
        while j < b.len()
            && (if radix == 16 {
                b[j].is_ascii_hexdigit()
            } else {
                b[j].is_ascii_digit()
            })
        {
            j += 1;
        }
        let digits = &after[digits_start..j];
        let consumed = if b.get(j) == Some(&b';') { j + 1 } else { j };
        // Too many digits for u32 means far beyond U+10FFFF.
        let num = u32::from_str_radix(digits, radix).unwrap_or(u32::MAX);
        let replacement = if let Ok(i) = INVALID_CHARREFS.binary_search_by_key(&num, |&(k, _)| k) {
            INVALID_CHARREFS[i].1.to_string()
        } else if (0xd800..=0xdfff).contains(&num) || num > 0x10ffff {
            "\u{fffd}".to_string()
        } else if INVALID_CODEPOINTS.binary_search(&num).is_ok() {
            String::new()
        } else {
            char::from_u32(num).map(String::from).unwrap_or_default()
        };
        return Some((replacement, consumed));
    }
    // Named reference: up to 32 characters outside `\t \n \f space < & # ;`, then `;`?
    let mut end = 0;
    for (count, (idx, c)) in after.char_indices().enumerate() {
        if count == 32 || matches!(c, '\t' | '\n' | '\u{c}' | ' ' | '<' | '&' | '#' | ';') {
            end = idx;
            break;
        }
        end = idx + c.len_utf8();
    }
    if end == 0 {
        return None;
    }
    let consumed = if after[end..].starts_with(';') {
        end + 1
    } else {
        end
    };
    let name = &after[..consumed];
    if let Some(v) = html5_lookup(name) {
        return Some((v.to_string(), consumed));
    }
    // Longest prefix of at least two characters that is a known name.
    let boundaries: Vec<usize> = name.char_indices().map(|(i, _)| i).skip(2).collect();
    for &cut in boundaries.iter().rev() {
        if let Some(v) = html5_lookup(&name[..cut]) {
            return Some((format!("{v}{}", &name[cut..]), consumed));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_every_openclip_reference_case() {
        let Some(dir) = lightsplat_testkit::shared_testdata("OpenCLIP tokenizer reference") else {
            return;
        };
        let path = dir.join("clip_tokens_openclip.json");
        let data =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let json: serde_json::Value = serde_json::from_str(&data).expect("reference json");
        let cases = json["cases"].as_array().expect("cases");
        assert!(!cases.is_empty());
        let tok = ClipTokenizer::new();
        let mut failures = Vec::new();
        for case in cases {
            let (text, want) = reference_case(case);
            let got = tok.tokenize(text);
            if got != want {
                failures.push(format!("{text:?}: got {got:?}, want {want:?}"));
            }
            // The padded form is what a fixed-77 tower sees.
            let p = padded(&got, CONTEXT_LENGTH);
            assert_eq!(p.len(), CONTEXT_LENGTH);
            assert_eq!(&p[..got.len()], &got[..]);
            assert!(p[got.len()..].iter().all(|&x| x == 0));
        }
        assert!(
            failures.is_empty(),
            "{} of {} cases differ:\n{}",
            failures.len(),
            cases.len(),
            failures.join("\n")
        );
        println!("{} OpenCLIP reference cases reproduced", cases.len());
    }

    /// A reference case: its text and OpenCLIP's ids (trailing padding omitted).
    fn reference_case(case: &serde_json::Value) -> (&str, Vec<i64>) {
        let text = case["text"].as_str().expect("case text");
        let ids = case["ids"].as_array().expect("case ids");
        (
            text,
            ids.iter()
                .map(|v| v.as_i64().expect("integer id"))
                .collect(),
        )
    }

    /// Cases generated with open_clip 4.3.0's own SimpleTokenizer (ftfy 6.3.1, CPython 3.11)
    /// for the cleaning paths the shared reference does not reach.
    #[test]
    fn matches_openclip_on_cleaning_edge_cases() {
        let data = include_str!("testdata/clip_tokens_cleaning.json");
        let json: serde_json::Value = serde_json::from_str(data).unwrap();
        let tok = ClipTokenizer::new();
        let mut failures = Vec::new();
        let cases = json["cases"].as_array().unwrap();
        for case in cases {
            let (text, want) = reference_case(case);
            let got = tok.tokenize(text);
            if got != want {
                failures.push(format!(
                    "{text:?} (cleaned {:?}): got {got:?}, want {want:?}",
                    clean_text(text)
                ));
            }
        }
        assert!(failures.is_empty(), "{}", failures.join("\n"));
    }

    #[test]
    fn truncates_to_context_with_eot_last() {
        let tok = ClipTokenizer::new();
        let long = "cat ".repeat(200);
        let ids = tok.tokenize(&long);
        assert_eq!(ids.len(), CONTEXT_LENGTH);
        assert_eq!(ids[0], SOT);
        assert_eq!(*ids.last().unwrap(), EOT);
        assert!(ids[1..76].iter().all(|&t| t == 2368));
        // Exactly 75 words fit without truncation: SOT + 75 + EOT = 77.
        let exact = tok.tokenize(&"cat ".repeat(75));
        assert_eq!(exact.len(), 77);
        assert_eq!(exact, ids);
        let short = ClipTokenizer::with_context_length(5).tokenize("a photo of a cat");
        assert_eq!(short, vec![SOT, 320, 1125, 539, EOT]);
    }

    #[test]
    fn padded_pads_and_truncates() {
        assert_eq!(padded(&[SOT, 320, EOT], 5), vec![SOT, 320, EOT, 0, 0]);
        assert_eq!(padded(&[SOT, 1, 2, 3, EOT], 4), vec![SOT, 1, 2, EOT]);
        assert_eq!(padded(&[SOT, EOT], 2), vec![SOT, EOT]);
    }

    #[test]
    fn empty_text_is_sot_eot() {
        let tok = ClipTokenizer::new();
        assert_eq!(tok.tokenize(""), vec![SOT, EOT]);
        assert_eq!(tok.tokenize("   \t\n "), vec![SOT, EOT]);
    }

    #[test]
    fn cleaning_matches_python() {
        // Values from CPython 3.11 html.unescape / ftfy 6.3.1 + OpenCLIP's clean='lower'.
        assert_eq!(html_unescape("Tom &amp; Jerry"), "Tom & Jerry");
        assert_eq!(html_unescape("&amp;amp;"), "&amp;");
        assert_eq!(
            html_unescape("&ampx &notit; &#65&#x42;&#0;"),
            "&x ¬it; AB\u{fffd}"
        );
        assert_eq!(
            html_unescape("&#128; &#1; &#xD800; &#99999999999;"),
            "€  \u{fffd} \u{fffd}"
        );
        assert_eq!(html_unescape("&unknown; & ;"), "&unknown; & ;");
        assert_eq!(
            clean_text("  “Hello”  ‘world’\u{3000}ＡＢＣ ﬁsh  "),
            "\"hello\" 'world' abc fish"
        );
        assert_eq!(clean_text("caf\u{65}\u{301}"), "caf\u{e9}");
        assert_eq!(clean_text("a&amp;amp;amp;b"), "a&b");
        assert_eq!(clean_text("\u{1b}[31mred\u{1b}[0m text\u{7f}"), "red text");
        assert_eq!(clean_text("x\u{200b}y"), "x\u{200b}y");
    }
}
