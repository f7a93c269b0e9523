//! Unpacking uploaded scene archives (tar, tar.gz, zip) without trusting them: every entry's
//! path must stay inside the destination (no absolute paths, no `..`), only regular files and
//! directories are accepted (no links, devices or FIFOs), and the entry count and the bytes
//! actually written are bounded (a compression bomb stops at the limit, whatever its headers
//! claim). Each entry costs little disk work: directory entries are only recorded (a directory
//! is made when a file goes in it, so empty ones are not made), and the files are flushed to
//! disk together at the end instead of one fsync each.

use std::io::{Read, Write};
use std::path::{Component, Path, PathBuf};

#[derive(Debug, Clone, Copy)]
pub struct ArchiveLimits {
    pub max_entries: usize,
    pub max_unpacked_bytes: u64,
}

/// Bytes staged by all uploads in flight together (received bodies and what they unpack to),
/// against one limit: per-upload limits alone let concurrent uploads stage many times them.
#[derive(Debug)]
pub struct StagingBudget {
    limit: u64,
    used: std::sync::atomic::AtomicU64,
}

impl StagingBudget {
    pub fn new(limit: u64) -> Self {
        StagingBudget {
            limit,
            used: std::sync::atomic::AtomicU64::new(0),
        }
    }

    pub fn limit(&self) -> u64 {
        self.limit
    }

    /// Bytes reserved now.
    pub fn used(&self) -> u64 {
        self.used.load(std::sync::atomic::Ordering::SeqCst)
    }

    /// Takes `n` bytes, or none and an error when that would pass the limit.
    pub fn reserve(&self, n: u64) -> Result<(), ArchiveError> {
        use std::sync::atomic::Ordering::SeqCst;
        let before = self.used.fetch_add(n, SeqCst);
        if before.saturating_add(n) > self.limit {
            self.used.fetch_sub(n, SeqCst);
            return Err(ArchiveError::StagingFull(self.limit));
        }
        Ok(())
    }

    pub fn release(&self, n: u64) {
        self.used.fetch_sub(n, std::sync::atomic::Ordering::SeqCst);
    }
}

/// Bytes one upload holds of a [`StagingBudget`], given back when it is dropped.
#[derive(Debug)]
pub struct Reservation<'a> {
    budget: &'a StagingBudget,
    held: u64,
}

impl<'a> Reservation<'a> {
    pub fn new(budget: &'a StagingBudget) -> Self {
        Reservation { budget, held: 0 }
    }

    pub fn add(&mut self, n: u64) -> Result<(), ArchiveError> {
        self.budget.reserve(n)?;
        self.held += n;
        Ok(())
    }
}

impl Drop for Reservation<'_> {
    fn drop(&mut self) {
        self.budget.release(self.held);
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArchiveKind {
    Tar,
    TarGz,
    Zip,
}

#[derive(Debug, thiserror::Error)]
pub enum ArchiveError {
    #[error("not a tar, tar.gz or zip archive ({0})")]
    UnknownFormat(String),
    #[error("archive entry {entry:?} refused: {reason}")]
    UnsafeEntry { entry: String, reason: String },
    #[error("archive has more than {0} entries")]
    TooManyEntries(usize),
    #[error("the uploads being staged now would pass the server's staging budget of {0} bytes (--max-staging); retry when they are done")]
    StagingFull(u64),
    #[error("archive unpacks to more than {0} bytes")]
    TooLarge(u64),
    #[error("archive is corrupt or truncated: {0}")]
    Corrupt(String),
    #[error("unpacking: {0}")]
    Io(String),
}

/// What the first bytes say the archive is.
pub fn sniff(head: &[u8]) -> Option<ArchiveKind> {
    if head.starts_with(&[0x1f, 0x8b]) {
        Some(ArchiveKind::TarGz)
    } else if head.starts_with(b"PK\x03\x04") || head.starts_with(b"PK\x05\x06") {
        Some(ArchiveKind::Zip)
    } else if head.len() >= 262 && &head[257..262] == b"ustar" {
        Some(ArchiveKind::Tar)
    } else {
        None
    }
}

/// A relative path with only normal components, or why not.
pub fn safe_relative(raw: &str) -> Result<Option<PathBuf>, String> {
    if raw.contains('\0') {
        return Err("NUL in the name".into());
    }
    if raw.contains('\\') {
        return Err("backslash in the name (not a portable path separator)".into());
    }
    let path = Path::new(raw);
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::Normal(p) => out.push(p),
            Component::CurDir => {}
            Component::ParentDir => return Err("`..` would leave the scene directory".into()),
            Component::RootDir | Component::Prefix(_) => {
                return Err("absolute path".into());
            }
        }
    }
    Ok(if out.as_os_str().is_empty() {
        None
    } else {
        Some(out)
    })
}

struct Budget<'a> {
    limits: ArchiveLimits,
    /// This upload's share of the server-wide staging budget, when there is one.
    staging: Option<Reservation<'a>>,
    entries: usize,
    bytes: u64,
    /// Every path unpacked so far and whether it is a directory: a file and a directory of the
    /// same name, or the same file twice, is the client's mistake (400), not an I/O error.
    kinds: std::collections::HashMap<PathBuf, bool>,
    /// Directories created on disk so far. Directory entries are only recorded in `kinds`; a
    /// directory is made when a file goes in it, once: a mkdir per entry made an archive of
    /// 200 000 empty directories cost minutes of metadata writes (and as many to remove).
    made: std::collections::HashSet<PathBuf>,
}

/// Longest relative path accepted (Linux PATH_MAX, less room for the staging directory).
pub const MAX_PATH_BYTES: usize = 3072;
/// Longest file or directory name accepted (NAME_MAX).
pub const MAX_NAME_BYTES: usize = 255;

impl Budget<'_> {
    /// Records `rel` as a file or directory; refuses names the file system would refuse and
    /// clashes with what is already there.
    fn claim(&mut self, rel: &Path, is_dir: bool, entry: &str) -> Result<(), ArchiveError> {
        if rel.as_os_str().len() > MAX_PATH_BYTES {
            return Err(unsafe_entry(
                entry,
                format!("the path is longer than {MAX_PATH_BYTES} bytes"),
            ));
        }
        if rel
            .components()
            .any(|c| c.as_os_str().len() > MAX_NAME_BYTES)
        {
            return Err(unsafe_entry(
                entry,
                format!("a name in the path is longer than {MAX_NAME_BYTES} bytes"),
            ));
        }
        for ancestor in rel
            .ancestors()
            .skip(1)
            .filter(|a| !a.as_os_str().is_empty())
        {
            match self.kinds.get(ancestor) {
                Some(false) => {
                    return Err(unsafe_entry(
                        entry,
                        format!(
                            "{} is a file in this archive, not a directory",
                            ancestor.display()
                        ),
                    ))
                }
                Some(true) => break,
                None => {
                    self.kinds.insert(ancestor.to_path_buf(), true);
                }
            }
        }
        match (self.kinds.get(rel), is_dir) {
            (Some(true), true) => Ok(()),
            (Some(true), false) => Err(unsafe_entry(
                entry,
                "a directory of this name is in the archive too",
            )),
            (Some(false), true) => Err(unsafe_entry(
                entry,
                "a file of this name is in the archive too",
            )),
            (Some(false), false) => Err(unsafe_entry(entry, "duplicate entry")),
            (None, _) => {
                self.kinds.insert(rel.to_path_buf(), is_dir);
                Ok(())
            }
        }
    }

    fn entry(&mut self) -> Result<(), ArchiveError> {
        self.entries += 1;
        if self.entries > self.limits.max_entries {
            return Err(ArchiveError::TooManyEntries(self.limits.max_entries));
        }
        Ok(())
    }

    /// Copies `reader` to a new file at `path`, counting what is really written.
    fn write_file(
        &mut self,
        reader: &mut dyn Read,
        path: &Path,
        entry: &str,
    ) -> Result<(), ArchiveError> {
        if let Some(parent) = path.parent() {
            if !self.made.contains(parent) {
                std::fs::create_dir_all(parent).map_err(|e| io(entry, e))?;
                self.made.insert(parent.to_path_buf());
            }
        }
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|e| {
                if e.kind() == std::io::ErrorKind::AlreadyExists {
                    ArchiveError::UnsafeEntry {
                        entry: entry.to_string(),
                        reason: "duplicate entry".into(),
                    }
                } else {
                    io(entry, e)
                }
            })?;
        let mut buf = vec![0u8; 1 << 16];
        loop {
            let n = reader
                .read(&mut buf)
                .map_err(|e| ArchiveError::Corrupt(format!("{entry}: {e}")))?;
            if n == 0 {
                break;
            }
            self.bytes += n as u64;
            if self.bytes > self.limits.max_unpacked_bytes {
                return Err(ArchiveError::TooLarge(self.limits.max_unpacked_bytes));
            }
            if let Some(r) = &mut self.staging {
                r.add(n as u64)?;
            }
            file.write_all(&buf[..n]).map_err(|e| io(entry, e))?;
        }
        // Made durable all at once when the archive is done (see `unpack_within`).
        Ok(())
    }
}

fn io(entry: &str, e: std::io::Error) -> ArchiveError {
    ArchiveError::Io(format!("{entry}: {e}"))
}

fn unsafe_entry(entry: &str, reason: impl Into<String>) -> ArchiveError {
    ArchiveError::UnsafeEntry {
        entry: entry.to_string(),
        reason: reason.into(),
    }
}

/// Unpacks `archive` into the (existing, empty) directory `dest`. Returns (entries, bytes).
pub fn unpack(
    archive: &Path,
    dest: &Path,
    limits: ArchiveLimits,
) -> Result<(usize, u64), ArchiveError> {
    unpack_within(archive, dest, limits, None)
}

/// [`unpack`], its written bytes also counted against `staging` while it runs.
pub fn unpack_within(
    archive: &Path,
    dest: &Path,
    limits: ArchiveLimits,
    staging: Option<&StagingBudget>,
) -> Result<(usize, u64), ArchiveError> {
    let mut head = [0u8; 512];
    let n = {
        let mut f = std::fs::File::open(archive).map_err(|e| io("archive", e))?;
        let mut read = 0;
        while read < head.len() {
            let k = f.read(&mut head[read..]).map_err(|e| io("archive", e))?;
            if k == 0 {
                break;
            }
            read += k;
        }
        read
    };
    let kind = sniff(&head[..n]).ok_or_else(|| {
        ArchiveError::UnknownFormat(if n == 0 {
            "the body is empty".into()
        } else {
            format!("{n} bytes starting {:02x?}", &head[..n.min(8)])
        })
    })?;
    let mut budget = Budget {
        limits,
        staging: staging.map(Reservation::new),
        entries: 0,
        bytes: 0,
        kinds: Default::default(),
        made: Default::default(),
    };
    let file = std::fs::File::open(archive).map_err(|e| io("archive", e))?;
    match kind {
        ArchiveKind::Tar => unpack_tar(std::io::BufReader::new(file), dest, &mut budget)?,
        ArchiveKind::TarGz => unpack_tar(
            flate2::read::GzDecoder::new(std::io::BufReader::new(file)),
            dest,
            &mut budget,
        )?,
        ArchiveKind::Zip => unpack_zip(file, dest, &mut budget)?,
    }
    if budget.entries == 0 {
        return Err(ArchiveError::Corrupt("the archive holds no entries".into()));
    }
    // One flush for every file and directory written, before the caller acknowledges the
    // upload (an fsync per file cost ~1 ms each on a virtual disk).
    lightsplat_core::fs::sync_tree(dest).map_err(|e| io("archive", e))?;
    Ok((budget.entries, budget.bytes))
}

/// Longest GNU long name accepted (PATH_MAX): the tar crate would read any declared size into
/// memory, so a 1 MB archive declaring a 1 GiB name could take the server down.
pub const MAX_LONG_NAME: u64 = 4096;
/// Largest pax extended header accepted (its records are a few hundred bytes in practice).
pub const MAX_PAX_HEADER: u64 = 64 << 10;

/// Reads an extension entry's data after checking its declared size against `cap`.
fn read_extension<R: Read>(
    entry: &mut tar::Entry<'_, R>,
    what: &str,
    cap: u64,
) -> Result<Vec<u8>, ArchiveError> {
    let size = entry
        .header()
        .entry_size()
        .map_err(|e| ArchiveError::Corrupt(format!("{what}: {e}")))?;
    if size > cap {
        return Err(unsafe_entry(
            what,
            format!("declares {size} bytes; at most {cap} are accepted"),
        ));
    }
    let mut data = Vec::with_capacity(size as usize);
    entry
        .take(cap)
        .read_to_end(&mut data)
        .map_err(|e| ArchiveError::Corrupt(format!("{what}: {e}")))?;
    Ok(data)
}

/// Unpacks a tar. Entries are read raw, so extension headers (GNU long names, pax) are applied
/// here, each after a size check: the crate's own handling reads them whole, unbounded.
fn unpack_tar<R: Read>(reader: R, dest: &Path, budget: &mut Budget) -> Result<(), ArchiveError> {
    use tar::EntryType;
    let mut archive = tar::Archive::new(reader);
    let entries = archive
        .entries()
        .map_err(|e| ArchiveError::Corrupt(e.to_string()))?
        .raw(true);
    // The long name or pax path that applies to the next entry.
    let mut next_name: Option<Vec<u8>> = None;
    for entry in entries {
        let mut entry = entry.map_err(|e| ArchiveError::Corrupt(e.to_string()))?;
        let kind = entry.header().entry_type();
        match kind {
            EntryType::GNULongName => {
                budget.entry()?;
                let mut name = read_extension(&mut entry, "GNU long name", MAX_LONG_NAME)?;
                while name.last() == Some(&0) {
                    name.pop();
                }
                next_name = Some(name);
                continue;
            }
            EntryType::XHeader | EntryType::XGlobalHeader => {
                budget.entry()?;
                let data = read_extension(&mut entry, "pax header", MAX_PAX_HEADER)?;
                if kind == EntryType::XGlobalHeader {
                    continue;
                }
                for ext in tar::PaxExtensions::new(&data) {
                    let ext = ext.map_err(|e| ArchiveError::Corrupt(format!("pax header: {e}")))?;
                    match ext.key() {
                        Ok("path") => next_name = Some(ext.value_bytes().to_vec()),
                        Ok("size") => {
                            return Err(unsafe_entry(
                                "pax header",
                                "pax size records (files over 8 GiB) are not supported",
                            ))
                        }
                        _ => {}
                    }
                }
                continue;
            }
            _ => {}
        }
        let raw = match next_name.take() {
            Some(name) => String::from_utf8_lossy(&name).into_owned(),
            None => String::from_utf8_lossy(&entry.path_bytes()).into_owned(),
        };
        match kind {
            EntryType::Regular | EntryType::Continuous | EntryType::Directory => {}
            EntryType::Symlink | EntryType::Link | EntryType::GNULongLink => {
                return Err(unsafe_entry(&raw, "links are not accepted"));
            }
            EntryType::Char | EntryType::Block | EntryType::Fifo => {
                return Err(unsafe_entry(&raw, "devices and FIFOs are not accepted"));
            }
            other => {
                return Err(unsafe_entry(
                    &raw,
                    format!("unsupported entry type {other:?}"),
                ));
            }
        }
        budget.entry()?;
        let Some(rel) = safe_relative(&raw).map_err(|r| unsafe_entry(&raw, r))? else {
            continue;
        };
        budget.claim(&rel, kind == EntryType::Directory, &raw)?;
        if kind != EntryType::Directory {
            budget.write_file(&mut entry, &dest.join(&rel), &raw)?;
        }
    }
    if next_name.is_some() {
        return Err(ArchiveError::Corrupt(
            "a long name or pax header describes no entry (truncated?)".into(),
        ));
    }
    Ok(())
}

/// The entry count a zip's end-of-central-directory record declares (zip64's when the classic
/// field is saturated), read from the file's tail without parsing the directory: the zip crate
/// reads the whole central directory into memory first (570 MB for 1M entries).
fn zip_declared_entries(file: &mut std::fs::File) -> Result<u64, ArchiveError> {
    use std::io::{Seek, SeekFrom};
    let len = file.metadata().map_err(|e| io("archive", e))?.len();
    // The record is 22 bytes plus a comment of at most 65 535.
    let tail = len.min(22 + 65_535);
    file.seek(SeekFrom::Start(len - tail))
        .map_err(|e| io("archive", e))?;
    let mut buf = vec![0u8; tail as usize];
    file.read_exact(&mut buf).map_err(|e| io("archive", e))?;
    let at = (0..buf.len().saturating_sub(21))
        .rev()
        .find(|&i| buf[i..i + 4] == [0x50, 0x4b, 0x05, 0x06])
        .ok_or_else(|| {
            ArchiveError::Corrupt("zip without an end-of-central-directory record".into())
        })?;
    let classic = u16::from_le_bytes([buf[at + 10], buf[at + 11]]) as u64;
    if classic != 0xffff {
        return Ok(classic);
    }
    // Zip64: the locator (20 bytes) just before the record points at the zip64 record, whose
    // total entry count is at offset 32.
    let locator = at
        .checked_sub(20)
        .filter(|&l| buf[l..l + 4] == [0x50, 0x4b, 0x06, 0x07]);
    let Some(l) = locator else {
        return Ok(classic);
    };
    let mut off = [0u8; 8];
    off.copy_from_slice(&buf[l + 8..l + 16]);
    let record = u64::from_le_bytes(off);
    let at = record.checked_add(32).filter(|&a| a < len).ok_or_else(|| {
        ArchiveError::Corrupt(format!(
            "zip64 locator points at offset {record}, past the end of the {len}-byte file"
        ))
    })?;
    file.seek(SeekFrom::Start(at))
        .map_err(|e| io("archive", e))?;
    let mut count = [0u8; 8];
    file.read_exact(&mut count)
        .map_err(|e| ArchiveError::Corrupt(format!("zip64 record: {e}")))?;
    Ok(u64::from_le_bytes(count))
}

fn unpack_zip(
    mut file: std::fs::File,
    dest: &Path,
    budget: &mut Budget,
) -> Result<(), ArchiveError> {
    let declared = zip_declared_entries(&mut file)?;
    if declared > budget.limits.max_entries as u64 {
        return Err(ArchiveError::TooManyEntries(budget.limits.max_entries));
    }
    let mut archive = zip::ZipArchive::new(std::io::BufReader::new(file))
        .map_err(|e| ArchiveError::Corrupt(e.to_string()))?;
    // The zip crate keeps one entry per name: fewer entries than declared means duplicates,
    // which tar refuses too.
    if (archive.len() as u64) < declared {
        return Err(unsafe_entry(
            "zip directory",
            format!(
                "{} entries declared but only {} distinct names: duplicate entries are not accepted",
                declared,
                archive.len()
            ),
        ));
    }
    for i in 0..archive.len() {
        let mut entry = archive
            .by_index(i)
            .map_err(|e| ArchiveError::Corrupt(e.to_string()))?;
        let raw = entry.name().to_string();
        budget.entry()?;
        // Unix mode bits, when the archiver recorded them: only files and directories.
        if let Some(mode) = entry.unix_mode() {
            let kind = mode & 0o170000;
            if kind != 0 && kind != 0o100000 && kind != 0o040000 {
                return Err(unsafe_entry(
                    &raw,
                    if kind == 0o120000 {
                        "links are not accepted".to_string()
                    } else {
                        format!("special file (mode {mode:o}) not accepted")
                    },
                ));
            }
        }
        let Some(rel) = safe_relative(&raw).map_err(|r| unsafe_entry(&raw, r))? else {
            continue;
        };
        budget.claim(&rel, entry.is_dir(), &raw)?;
        if !entry.is_dir() {
            budget.write_file(&mut entry, &dest.join(&rel), &raw)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: ArchiveLimits = ArchiveLimits {
        max_entries: 100,
        max_unpacked_bytes: 1 << 20,
    };

    fn tar_with(entries: &[(&str, &[u8], tar::EntryType)]) -> Vec<u8> {
        let mut b = tar::Builder::new(Vec::new());
        for (name, data, kind) in entries {
            let mut h = tar::Header::new_gnu();
            // Raw name bytes: the builder's own set_path refuses `..`, an attacker's does not.
            let bytes = name.as_bytes();
            h.as_old_mut().name[..bytes.len()].copy_from_slice(bytes);
            h.set_entry_type(*kind);
            h.set_size(data.len() as u64);
            h.set_mode(0o644);
            h.set_cksum();
            b.append(&h, *data).unwrap();
        }
        b.into_inner().unwrap()
    }

    fn unpack_bytes(bytes: &[u8], limits: ArchiveLimits) -> Result<(usize, u64), ArchiveError> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a");
        std::fs::write(&path, bytes).unwrap();
        let dest = dir.path().join("out");
        std::fs::create_dir(&dest).unwrap();
        unpack(&path, &dest, limits)
    }

    /// A raw 512-byte header block: `name`, type flag, declared `size` (octal), checksum.
    fn raw_header(name: &str, flag: u8, size: u64) -> [u8; 512] {
        let mut h = tar::Header::new_gnu();
        let bytes = name.as_bytes();
        h.as_old_mut().name[..bytes.len()].copy_from_slice(bytes);
        h.set_entry_type(tar::EntryType::new(flag));
        h.set_size(size);
        h.set_mode(0o644);
        h.set_cksum();
        *h.as_bytes()
    }

    fn gz(bytes: &[u8]) -> Vec<u8> {
        use std::io::Write;
        let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        e.write_all(bytes).unwrap();
        e.finish().unwrap()
    }

    #[test]
    fn an_extension_header_declaring_a_gigabyte_is_refused_before_it_is_read() {
        for (flag, what) in [
            (b'L', "GNU long name"),
            (b'x', "pax header"),
            (b'g', "pax header"),
        ] {
            // 1 GiB declared, 1 KiB present: the crate's own handling would allocate the gigabyte.
            let mut t = raw_header("././@LongLink", flag, 1 << 30).to_vec();
            t.extend_from_slice(&[b'a'; 1024]);
            let started = std::time::Instant::now();
            let e = unpack_bytes(&gz(&t), LIMITS).unwrap_err();
            let text = e.to_string();
            assert!(matches!(e, ArchiveError::UnsafeEntry { .. }), "{text}");
            assert!(
                text.contains(what) && text.contains("declares 1073741824 bytes"),
                "{text}"
            );
            assert!(started.elapsed() < std::time::Duration::from_secs(5));
        }
    }

    #[test]
    fn long_names_and_pax_paths_still_unpack() {
        let long = format!("scene/{}/a.txt", "d".repeat(150));
        let mut b = tar::Builder::new(Vec::new());
        let mut h = tar::Header::new_gnu();
        h.set_size(5);
        h.set_mode(0o644);
        // The builder writes a GNU long-name entry for a path over 100 bytes.
        b.append_data(&mut h, &long, &b"hello"[..]).unwrap();
        let mut t = b.into_inner().unwrap();
        t.truncate(t.len() - 1024); // drop the end-of-archive blocks, then append a pax entry
        let record = {
            let body = " path=scene/pax-named.txt\n";
            let n = body.len() + 2; // a two-digit length, counting itself
            format!("{n}{body}")
        };
        let mut pax = raw_header("PaxHeader/x", b'x', record.len() as u64).to_vec();
        pax.extend_from_slice(record.as_bytes());
        pax.resize(pax.len().div_ceil(512) * 512, 0);
        t.extend_from_slice(&pax);
        let mut file = raw_header("short-name.txt", b'0', 3).to_vec();
        file.extend_from_slice(b"abc");
        file.resize(1024, 0);
        t.extend_from_slice(&file);
        t.extend_from_slice(&[0u8; 1024]);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.tar");
        std::fs::write(&path, &t).unwrap();
        let dest = dir.path().join("out");
        std::fs::create_dir(&dest).unwrap();
        unpack(&path, &dest, LIMITS).unwrap();
        assert_eq!(std::fs::read(dest.join(&long)).unwrap(), b"hello");
        assert_eq!(
            std::fs::read(dest.join("scene/pax-named.txt")).unwrap(),
            b"abc"
        );
        assert!(!dest.join("short-name.txt").exists());
    }

    #[test]
    fn a_zip_declaring_too_many_entries_is_refused_before_its_directory_is_read() {
        use std::io::Write;
        let mut w = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
        w.start_file("scene/a.txt", zip::write::SimpleFileOptions::default())
            .unwrap();
        w.write_all(b"hello").unwrap();
        let mut z = w.finish().unwrap().into_inner();
        assert_eq!(unpack_bytes(&z, LIMITS).unwrap(), (1, 5));
        // The end-of-central-directory record now claims 60 000 entries (the directory holds
        // one): the claim alone is refused, before any parsing.
        let at = z.len() - 22;
        assert_eq!(&z[at..at + 4], &[0x50, 0x4b, 0x05, 0x06]);
        z[at + 8..at + 10].copy_from_slice(&60000u16.to_le_bytes());
        z[at + 10..at + 12].copy_from_slice(&60000u16.to_le_bytes());
        let e = unpack_bytes(&z, LIMITS).unwrap_err();
        assert!(matches!(e, ArchiveError::TooManyEntries(100)), "{e}");
    }

    fn zip_of(entries: &[(&str, &[u8])]) -> Vec<u8> {
        use std::io::Write;
        let mut w = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
        for (name, data) in entries {
            if name.ends_with('/') {
                w.add_directory(*name, zip::write::SimpleFileOptions::default())
                    .unwrap();
            } else {
                w.start_file(*name, zip::write::SimpleFileOptions::default())
                    .unwrap();
                w.write_all(data).unwrap();
            }
        }
        w.finish().unwrap().into_inner()
    }

    fn refused_with(result: Result<(usize, u64), ArchiveError>, words: &str) {
        match result {
            Err(e @ ArchiveError::UnsafeEntry { .. }) => {
                assert!(e.to_string().contains(words), "{e}")
            }
            other => panic!("expected a refusal naming {words:?}, got {other:?}"),
        }
    }

    #[test]
    fn name_clashes_and_overlong_names_are_the_clients_error() {
        use tar::EntryType::{Directory, Regular};
        // A file, then a file "inside" it; a directory over a file; a file over a directory.
        let t = tar_with(&[("scene/a", b"x", Regular), ("scene/a/b", b"y", Regular)]);
        refused_with(
            unpack_bytes(&t, LIMITS),
            "scene/a is a file in this archive",
        );
        let t = tar_with(&[("scene/a", b"x", Regular), ("scene/a/", b"", Directory)]);
        refused_with(unpack_bytes(&t, LIMITS), "a file of this name");
        let t = tar_with(&[("scene/a/b", b"x", Regular), ("scene/a", b"y", Regular)]);
        refused_with(unpack_bytes(&t, LIMITS), "a directory of this name");
        let z = zip_of(&[("scene/a", b"x"), ("scene/a/b", b"y")]);
        refused_with(
            unpack_bytes(&z, LIMITS),
            "scene/a is a file in this archive",
        );
        // Names longer than NAME_MAX and paths longer than the limit.
        let long_name = format!("scene/{}", "n".repeat(300));
        let z = zip_of(&[(&long_name, b"x")]);
        refused_with(unpack_bytes(&z, LIMITS), "longer than 255 bytes");
        let long_path = format!("scene/{}a", "d/".repeat(1600));
        let z = zip_of(&[(&long_path, b"x")]);
        refused_with(unpack_bytes(&z, LIMITS), "longer than 3072 bytes");
        // The same directory twice is fine.
        let t = tar_with(&[
            ("scene/", b"", Directory),
            ("scene/", b"", Directory),
            ("scene/f", b"z", Regular),
        ]);
        assert_eq!(unpack_bytes(&t, LIMITS).unwrap(), (3, 1));
    }

    #[test]
    fn zip_duplicate_names_are_refused_as_tar_refuses_them() {
        let t = tar_with(&[
            ("scene/a.txt", b"one", tar::EntryType::Regular),
            ("scene/a.txt", b"two", tar::EntryType::Regular),
        ]);
        refused_with(unpack_bytes(&t, LIMITS), "duplicate entry");
        // The zip writer refuses duplicates, so rename the second entry to the first's name in
        // its local header and in the central directory.
        let mut z = zip_of(&[("scene/a.txt", b"one"), ("scene/b.txt", b"two")]);
        let (from, to) = (b"scene/b.txt", b"scene/a.txt");
        let mut i = 0;
        while i + from.len() <= z.len() {
            if &z[i..i + from.len()] == from {
                z[i..i + from.len()].copy_from_slice(to);
            }
            i += 1;
        }
        refused_with(unpack_bytes(&z, LIMITS), "duplicate entries");
    }

    #[test]
    fn plain_files_and_directories_unpack() {
        let t = tar_with(&[
            ("scene/", b"", tar::EntryType::Directory),
            ("scene/a.txt", b"hello", tar::EntryType::Regular),
        ]);
        assert_eq!(unpack_bytes(&t, LIMITS).unwrap(), (2, 5));
    }

    /// The 200 001-directory upload that kept the server busy for minutes: directory entries
    /// cost no disk work now (only the directories files go into are made), so an archive of
    /// empty directories leaves nothing on disk, and clashes with them are still found.
    #[test]
    fn directory_entries_make_no_directories_until_a_file_goes_in() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.tar");
        let mut b = tar::Builder::new(Vec::new());
        for i in 0..20_000 {
            let mut h = tar::Header::new_gnu();
            h.set_entry_type(tar::EntryType::Directory);
            h.set_size(0);
            h.set_mode(0o755);
            b.append_data(&mut h, format!("d{i}/"), &[][..]).unwrap();
        }
        let mut h = tar::Header::new_gnu();
        h.set_size(2);
        h.set_mode(0o644);
        b.append_data(&mut h, "d7/deep/f.txt", &b"hi"[..]).unwrap();
        std::fs::write(&path, b.into_inner().unwrap()).unwrap();
        let dest = dir.path().join("out");
        std::fs::create_dir(&dest).unwrap();
        let limits = ArchiveLimits {
            max_entries: 30_000,
            max_unpacked_bytes: 1 << 20,
        };
        assert_eq!(unpack(&path, &dest, limits).unwrap(), (20_001, 2));
        let made: Vec<_> = std::fs::read_dir(&dest)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(made, vec![std::ffi::OsString::from("d7")]);
        assert_eq!(std::fs::read(dest.join("d7/deep/f.txt")).unwrap(), b"hi");

        // A file under a name an earlier directory entry took is still refused.
        let t = tar_with(&[
            ("x/", b"", tar::EntryType::Directory),
            ("x", b"1", tar::EntryType::Regular),
        ]);
        refused_with(unpack_bytes(&t, LIMITS), "directory of this name");
    }

    #[test]
    fn traversal_absolute_links_and_devices_are_refused() {
        for (name, kind, want) in [
            ("../evil", tar::EntryType::Regular, ".."),
            ("a/../../evil", tar::EntryType::Regular, ".."),
            ("/etc/evil", tar::EntryType::Regular, "absolute"),
            ("link", tar::EntryType::Symlink, "links"),
            ("hard", tar::EntryType::Link, "links"),
            ("dev", tar::EntryType::Char, "devices"),
            ("fifo", tar::EntryType::Fifo, "FIFO"),
        ] {
            let t = tar_with(&[(name, b"x", kind)]);
            let e = unpack_bytes(&t, LIMITS).unwrap_err().to_string();
            assert!(e.contains(want) && e.contains(name), "{name}: {e}");
        }
    }

    #[test]
    fn bombs_stop_at_the_limits() {
        // 8 MiB of zeros gzip to ~8 KiB; the limit is 1 MiB of output.
        let t = tar_with(&[("big", &vec![0u8; 8 << 20], tar::EntryType::Regular)]);
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
        gz.write_all(&t).unwrap();
        let gz = gz.finish().unwrap();
        assert!(gz.len() < 100_000);
        let e = unpack_bytes(&gz, LIMITS).unwrap_err();
        assert!(matches!(e, ArchiveError::TooLarge(_)), "{e}");
        let many: Vec<(String, Vec<u8>)> = (0..101).map(|i| (format!("f{i}"), vec![])).collect();
        let refs: Vec<(&str, &[u8], tar::EntryType)> = many
            .iter()
            .map(|(n, d)| (n.as_str(), d.as_slice(), tar::EntryType::Regular))
            .collect();
        let e = unpack_bytes(&tar_with(&refs), LIMITS).unwrap_err();
        assert!(matches!(e, ArchiveError::TooManyEntries(100)), "{e}");
    }

    #[test]
    fn garbage_and_truncation_are_errors() {
        let e = unpack_bytes(b"definitely not an archive", LIMITS).unwrap_err();
        assert!(matches!(e, ArchiveError::UnknownFormat(_)), "{e}");
        assert!(matches!(
            unpack_bytes(b"", LIMITS).unwrap_err(),
            ArchiveError::UnknownFormat(_)
        ));
        let t = tar_with(&[("a", &[7u8; 5000], tar::EntryType::Regular)]);
        let e = unpack_bytes(&t[..3000], LIMITS).unwrap_err();
        assert!(matches!(e, ArchiveError::Corrupt(_)), "{e}");
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        gz.write_all(&t).unwrap();
        let gz = gz.finish().unwrap();
        assert!(unpack_bytes(&gz[..gz.len() / 2], LIMITS).is_err());
    }

    #[test]
    fn zip_traversal_and_symlinks_are_refused_and_files_unpack() {
        use zip::write::SimpleFileOptions;
        let build = |name: &str, symlink: bool| {
            let mut w = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
            if symlink {
                w.add_symlink(name, "/etc/passwd", SimpleFileOptions::default())
                    .unwrap();
            } else {
                w.start_file(name, SimpleFileOptions::default()).unwrap();
                w.write_all(b"data").unwrap();
            }
            w.finish().unwrap().into_inner()
        };
        assert_eq!(
            unpack_bytes(&build("scene/x.txt", false), LIMITS).unwrap(),
            (1, 4)
        );
        let e = unpack_bytes(&build("../../x", false), LIMITS)
            .unwrap_err()
            .to_string();
        assert!(e.contains(".."), "{e}");
        let e = unpack_bytes(&build("l", true), LIMITS)
            .unwrap_err()
            .to_string();
        assert!(e.contains("links"), "{e}");
    }

    #[test]
    fn safe_relative_normalises() {
        assert_eq!(
            safe_relative("./a/./b").unwrap(),
            Some(PathBuf::from("a/b"))
        );
        assert_eq!(safe_relative("./").unwrap(), None);
        assert!(safe_relative("a\\..\\b").is_err());
    }

    /// Found reading the code for the archive fuzz target and reproduced with it (kept as
    /// fuzz/corpus/archive/crash-zip64-locator-offset-overflow): a zip64 locator pointing at
    /// offset u64::MAX overflowed `offset + 32`, a panic wherever overflow checks are on.
    #[test]
    fn zip64_locator_past_the_end_is_corrupt_not_an_overflow() {
        let mut zip = b"PK\x03\x04".to_vec();
        zip.extend(b"PK\x06\x07");
        zip.extend(0u32.to_le_bytes());
        zip.extend(u64::MAX.to_le_bytes());
        zip.extend(1u32.to_le_bytes());
        zip.extend(b"PK\x05\x06");
        zip.extend([0u8; 4]);
        zip.extend([0xff; 4]); // entries on this disk, and in all: 0xffff, so zip64
        zip.extend([0u8; 10]);
        let err = unpack_bytes(&zip, LIMITS).unwrap_err();
        assert!(
            matches!(&err, ArchiveError::Corrupt(m) if m.contains("zip64 locator")),
            "{err}"
        );
    }
}
