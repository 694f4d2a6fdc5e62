//! Running a batch into its results file so that nothing written is lost: one writer per file
//! (an exclusive lock), appends only, a torn last line repaired in place, finished pairs found
//! by the hash of their whole input line and the options that change answers, the pair list
//! streamed twice (memory flat in its length).

use std::collections::HashMap;
use std::io::{BufRead, BufReader, Read, Seek, Write};

use super::*;

/// A stable 64-bit hash (FNV-1a) of `bytes`, as 16 hex digits: a pair line's `"input_hash"`,
/// an aligner's `"options_hash"`. Stable across runs, builds and machines.
pub fn stable_hash(parts: &[&[u8]]) -> String {
    format!("{:016x}", stable_hash_u64(parts))
}

/// [`stable_hash`] as the number its hex digits write (what resume keys finished pairs by).
fn stable_hash_u64(parts: &[&[u8]]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for part in parts {
        for b in part.iter().chain(&[0xffu8]) {
            h ^= *b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}

/// Which share of a list a run takes: every `count`-th pair from the `index`-th (0-based), the
/// pairs counted in the list's order without blank and comment lines. `--shard K/N`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    /// Which share, 0 to `count - 1`.
    pub index: usize,
    /// How many shares.
    pub count: usize,
}

impl Shard {
    /// Parses `K/N` (0 <= K < N <= 100,000).
    pub fn parse(text: &str) -> std::result::Result<Shard, String> {
        let bad = || format!("shard `{text}`: expected K/N with 0 <= K < N, as 0/4 ... 3/4");
        let (k, n) = text.split_once('/').ok_or_else(bad)?;
        let (index, count) = (
            k.trim().parse::<usize>().map_err(|_| bad())?,
            n.trim().parse::<usize>().map_err(|_| bad())?,
        );
        if count == 0 || index >= count || count > 100_000 {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }

    /// Whether the `pair`-th pair of the list (0-based) is this shard's.
    pub fn takes(&self, pair: usize) -> bool {
        pair % self.count == self.index
    }

    /// The shard's own results file beside `out`: `res.jsonl` gives `res.shard-0-of-4.jsonl`,
    /// so that the shards of a job array never share a file.
    pub fn out_path(&self, out: &Path) -> PathBuf {
        let stem = out
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let tag = format!("shard-{}-of-{}", self.index, self.count);
        out.with_file_name(match out.extension() {
            Some(ext) => format!("{stem}.{tag}.{}", ext.to_string_lossy()),
            None => format!("{stem}.{tag}"),
        })
    }
}

/// How a batch runs.
#[derive(Clone, Debug, Default)]
pub struct BatchOptions {
    /// The aligner and options that give the answers, hashed ([`stable_hash`]): results made
    /// with other ones are not taken as finished.
    pub options_hash: String,
    /// Only this share of the list.
    pub shard: Option<Shard>,
}

/// What resuming found in the results file.
#[derive(Default)]
struct Earlier {
    /// Finished pairs with the current options, by input hash (how many of each).
    finished: HashMap<u64, u32>,
    /// Finished with other options (or by a relpose that recorded none), by input hash.
    other_options: HashMap<u64, u32>,
    /// Results lines in the file (failures included).
    lines: usize,
    /// Whether a torn last line was cut off.
    torn: bool,
}

/// The process holding the lock on `file`, as `/proc/locks` gives it, with its command line.
fn lock_holder(file: &std::fs::File) -> Option<String> {
    use std::os::unix::fs::MetadataExt;
    let meta = file.metadata().ok()?;
    let want = (
        libc::major(meta.dev()) as u64,
        libc::minor(meta.dev()) as u64,
        meta.ino(),
    );
    let locks = std::fs::read_to_string("/proc/locks").ok()?;
    let pid = locks.lines().find_map(|l| {
        let words: Vec<&str> = l.split_whitespace().collect();
        if words.get(1) == Some(&"->") || words.len() < 6 {
            return None;
        }
        let mut id = words[5].split(':');
        let (maj, min, ino) = (id.next()?, id.next()?, id.next()?);
        let at = (
            u64::from_str_radix(maj, 16).ok()?,
            u64::from_str_radix(min, 16).ok()?,
            ino.parse::<u64>().ok()?,
        );
        (at == want).then(|| words[4].to_string())
    })?;
    let cmd = std::fs::read(format!("/proc/{pid}/cmdline"))
        .map(|c| {
            let text: Vec<String> = c
                .split(|b| *b == 0)
                .filter(|w| !w.is_empty())
                .map(|w| String::from_utf8_lossy(w).into_owned())
                .collect();
            text.join(" ").chars().take(200).collect::<String>()
        })
        .unwrap_or_default();
    Some(if cmd.is_empty() {
        format!("process {pid}")
    } else {
        format!("process {pid} ({cmd})")
    })
}

/// Opens `out` for appending (through a symlink, as the user named it) and takes its lock; a
/// second run on the same file is refused, naming the one that holds it.
fn open_locked(out: &Path) -> Result<std::fs::File> {
    crate::files::check_out(out)?;
    let file = std::fs::OpenOptions::new()
        .read(true)
        .append(true)
        .create(true)
        .open(out)
        .map_err(|e| Error::io(out, e))?;
    use std::os::fd::AsRawFd;
    // flock: held by the open file, released when the process ends however it ends.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0 {
        return Ok(file);
    }
    let e = std::io::Error::last_os_error();
    match e.raw_os_error() {
        // An I/O condition (the file would block), as Python's BlockingIOError says it.
        Some(libc::EWOULDBLOCK) => Err(Error::io(
            out,
            std::io::Error::new(
                std::io::ErrorKind::WouldBlock,
                format!(
                    "is being written by another run ({}); one run writes a results file at a \
                     time: wait for it, or give this one another --out (or --shard K/N)",
                    lock_holder(&file).unwrap_or_else(|| "a process that holds its lock".into())
                ),
            ),
        )),
        _ => Err(Error::io(out, e)),
    }
}

/// One results line as resuming reads it.
#[derive(serde::Deserialize)]
struct ResumeView {
    /// Every results line has one; a line without is someone else's.
    #[serde(rename = "line")]
    _line: u64,
    #[serde(default)]
    error: Option<serde::de::IgnoredAny>,
    #[serde(default)]
    estimate: Option<serde::de::IgnoredAny>,
    #[serde(default)]
    input_hash: Option<String>,
    #[serde(default)]
    options_hash: Option<String>,
}

/// Reads the results already in `file` (locked, opened for appending): every line must be a
/// results line, or this is someone else's file and nothing is written to it. A torn last line
/// (a run stopped mid-write) is cut off in place.
fn read_earlier(file: &mut std::fs::File, out: &Path, options_hash: &str) -> Result<Earlier> {
    let mut earlier = Earlier::default();
    file.rewind().map_err(|e| Error::io(out, e))?;
    let mut reader = BufReader::new(&mut *file);
    let mut buf = Vec::new();
    let (mut at, mut number) = (0u64, 0usize);
    loop {
        let n = crate::files::read_line_capped(&mut reader, RESULT_LINE_BYTES, &mut buf)
            .map_err(|e| Error::io(out, e))?;
        if n == 0 {
            break;
        }
        number += 1;
        let complete = buf.last() == Some(&b'\n');
        let text = String::from_utf8_lossy(&buf);
        let trimmed = text.trim();
        let not_ours = || {
            Error::bad_file(
                out,
                format!(
                    "line {number} is not a relpose result; --out names an existing file that \
                     is not a results file (delete it or name another)"
                ),
            )
        };
        if trimmed.is_empty() {
            at += n as u64;
            continue;
        }
        match serde_json::from_str::<ResumeView>(trimmed) {
            Ok(v) => {
                earlier.lines += 1;
                if v.error.is_none() && v.estimate.is_some() {
                    // As a number: a few bytes a pair, for millions of them.
                    let key = v
                        .input_hash
                        .as_deref()
                        .and_then(|h| u64::from_str_radix(h, 16).ok());
                    let map = match key {
                        Some(_) if v.options_hash.as_deref() == Some(options_hash) => {
                            &mut earlier.finished
                        }
                        _ => &mut earlier.other_options,
                    };
                    let key = key.unwrap_or(u64::MAX);
                    *map.entry(key).or_default() += 1;
                }
                if !complete {
                    // Whole but for its newline: the newline is appended below.
                    drop(reader);
                    file.write_all(b"\n").map_err(|e| Error::io(out, e))?;
                    return Ok(earlier);
                }
            }
            Err(_) if !complete && trimmed.starts_with('{') => {
                // A torn last line: cut it off where it starts.
                drop(reader);
                file.set_len(at).map_err(|e| Error::io(out, e))?;
                earlier.torn = true;
                return Ok(earlier);
            }
            Err(_) => return Err(not_ours()),
        }
        at += n as u64;
    }
    Ok(earlier)
}

/// A results file as `relpose batch` writes it: opened for appending (created if missing) and
/// locked for this run alone, a second run refused naming the holder; the results already in
/// it read (every line must be one, a torn last line cut off); whole lines appended. Batch
/// runs write through it, and so do the Python package's cluster runs, so that both resume
/// each other's files.
pub struct ResultsFile {
    file: std::fs::File,
    path: PathBuf,
    earlier: Earlier,
}

impl ResultsFile {
    /// Opens and locks `out`, reading the results in it under `options_hash` (the options of
    /// the lines this run will write).
    pub fn open(out: &Path, options_hash: &str) -> Result<ResultsFile> {
        let mut file = open_locked(out)?;
        let earlier = read_earlier(&mut file, out, options_hash)?;
        Ok(ResultsFile {
            file,
            path: out.to_path_buf(),
            earlier,
        })
    }

    /// Whether the pair list's line `text` (trimmed, as [`stable_hash`] of it is recorded as
    /// `"input_hash"`) has an answer in the file under this run's options. Each answer counts
    /// once: a list that names a pair twice has it aligned twice.
    pub fn take_finished(&mut self, text: &str) -> bool {
        take(&mut self.earlier.finished, text)
    }

    /// Whether `text` has an answer under other options (or from a relpose that recorded
    /// none), counted once likewise: such pairs are aligned again.
    pub fn take_other_options(&mut self, text: &str) -> bool {
        take(&mut self.earlier.other_options, text)
    }

    /// Answers in the file not yet taken by [`ResultsFile::take_finished`] or
    /// [`ResultsFile::take_other_options`]: after a whole list, those of no pair of it.
    pub fn untaken(&self) -> u32 {
        let (f, o) = (&self.earlier.finished, &self.earlier.other_options);
        f.values().chain(o.values()).sum()
    }

    /// Whether opening cut off a torn last line (a run stopped while writing it).
    pub fn torn(&self) -> bool {
        self.earlier.torn
    }

    /// Appends one results line in a single write; a failed write is cut back off, so that
    /// the file holds whole lines only.
    pub fn append(&mut self, value: &Value) -> Result<()> {
        append_line(&mut self.file, &self.path, value)
    }
}

/// Takes one count of the line `text`'s hash from `map`, if it has one.
fn take(map: &mut HashMap<u64, u32>, text: &str) -> bool {
    match map.get_mut(&stable_hash_u64(&[text.trim().as_bytes()])) {
        Some(n) if *n > 0 => {
            *n -= 1;
            true
        }
        _ => false,
    }
}

/// The pair lines of a list, streamed: each with its 1-based line number and its trimmed text,
/// blank lines and `#` comments skipped.
fn pair_lines(list: &Path) -> Result<impl Iterator<Item = Result<(usize, String)>>> {
    crate::files::check_regular_file(list, u64::MAX)?;
    let file = std::fs::File::open(list).map_err(|e| Error::io(list, e))?;
    let mut reader = BufReader::new(file);
    let list = list.to_path_buf();
    let mut number = 0usize;
    let mut buf = Vec::new();
    Ok(std::iter::from_fn(move || {
        loop {
            let n = match crate::files::read_line_capped(&mut reader, MAX_LINE, &mut buf) {
                Ok(n) => n,
                Err(e) => return Some(Err(Error::io(&list, e))),
            };
            if n == 0 {
                return None;
            }
            if buf.len() > MAX_LINE {
                // Skip the rest of an overlong line; the pair is reported as such.
                let mut rest = Vec::new();
                while !buf.ends_with(b"\n") {
                    rest.clear();
                    match (&mut reader).take(1 << 20).read_until(b'\n', &mut rest) {
                        Ok(0) | Err(_) => break,
                        Ok(_) => {
                            if rest.ends_with(b"\n") {
                                break;
                            }
                        }
                    }
                }
                number += 1;
                return Some(Ok((number, String::new())));
            }
            number += 1;
            let text = String::from_utf8_lossy(&buf);
            let t = text.trim();
            if t.is_empty() || t.starts_with('#') {
                continue;
            }
            return Some(Ok((number, t.to_string())));
        }
    }))
}

/// How a batch went.
#[derive(Clone, Debug, Default)]
pub struct Summary {
    /// Pairs in the list (in the shard, with one).
    pub pairs: usize,
    /// Finished in an earlier run (with the same options and the same input line).
    pub skipped: usize,
    /// Aligned in this run.
    pub aligned: usize,
    /// Failed (reported in the results file, the batch going on).
    pub failed: usize,
    /// What resuming found, said once at the start (results made with other options, results
    /// of no pair of the list, a torn line repaired).
    pub notes: Vec<String>,
}

/// Aligns every pair of `list` not yet finished in `out` with `align` (given the pair and the
/// list's folder), appending one result line per pair; `start(&summary)` once resuming is done
/// (with its notes), `progress(done, total)` after each pair.
pub fn run(
    list: &Path,
    out: &Path,
    options: &BatchOptions,
    mut align: impl FnMut(&PairLine, &Path) -> Result<Outcome>,
    mut start: impl FnMut(&Summary),
    mut progress: impl FnMut(usize, usize),
) -> Result<Summary> {
    let base: PathBuf = list.parent().map(Path::to_path_buf).unwrap_or_default();
    crate::files::Guard::new()
        .file("the pair list", Some(list))
        .output("--out", Some(out))
        .check()?;
    // First pass over the list: its size, and each of the shard's pairs finished or not.
    let takes = |k: usize| options.shard.is_none_or(|s| s.takes(k));
    let mut count = 0usize;
    for line in pair_lines(list)? {
        line?;
        count += 1;
        if count > MAX_PAIRS {
            return Err(Error::bad_file(
                list,
                format!("more than {MAX_PAIRS} pairs"),
            ));
        }
    }
    if count == 0 {
        return Err(Error::bad_file(list, "lists no pairs"));
    }
    let mut results = ResultsFile::open(out, &options.options_hash)?;
    let mut done = vec![false; count];
    let mut summary = Summary::default();
    let mut redo = 0usize;
    for (k, line) in pair_lines(list)?.enumerate() {
        let (_, text) = line?;
        if !takes(k) || k >= count {
            continue;
        }
        summary.pairs += 1;
        if results.take_finished(&text) {
            done[k] = true;
            summary.skipped += 1;
        } else if results.take_other_options(&text) {
            redo += 1;
        }
    }
    let strangers = results.untaken();
    let name = out.display();
    if results.torn() {
        summary
            .notes
            .push(format!("{name}: cut off a torn last line (a run stopped while writing it); its pair is aligned again"));
    }
    if redo > 0 {
        summary.notes.push(format!(
            "{redo} pairs were finished with other options or model (or by a relpose that did not \
             record them): aligned again; their old lines stay in {name}, and eval table reads \
             the latest line of each pair"
        ));
    }
    if strangers > 0 {
        summary.notes.push(format!(
            "{strangers} results in {name} belong to no pair of this list{}: kept as they are",
            if options.shard.is_some() {
                " (or of this shard)"
            } else {
                ""
            }
        ));
    }
    start(&summary);
    let mut finished = summary.skipped;
    progress(finished, summary.pairs);
    for (k, line) in pair_lines(list)?.enumerate() {
        let (number, text) = line?;
        if k >= count || !takes(k) || done[k] {
            continue;
        }
        let (value, aligned) = result_line(&text, number, list, &options.options_hash, |p| {
            align(p, &base)
        });
        if aligned {
            summary.aligned += 1;
        } else {
            summary.failed += 1;
        }
        results.append(&value)?;
        finished += 1;
        progress(finished, summary.pairs);
    }
    Ok(summary)
}

/// The results line of the list line `text` (its 1-based `number` in `list`, which names it
/// in messages), as `relpose batch` writes it: the line parsed and aligned with `align`, or the
/// problem of a line that does not parse or of a pair that fails, with the line's own fields
/// (its `id` above all), its `"input_hash"` and `options_hash`; and whether it was aligned.
/// An empty `text` stands for a line too long to read.
pub fn result_line(
    text: &str,
    number: usize,
    list: &Path,
    options_hash: &str,
    align: impl FnOnce(&PairLine) -> Result<Outcome>,
) -> (Value, bool) {
    let parsed = if text.is_empty() {
        Err(format!("line longer than {MAX_LINE} bytes"))
    } else {
        parse_line(number, text)
    };
    let (mut value, aligned) = match &parsed {
        Err(problem) => {
            let mut o = match serde_json::from_str::<Value>(text) {
                Ok(Value::Object(o)) => o,
                _ => Map::new(),
            };
            o.insert("line".into(), number.into());
            o.insert(
                "error".into(),
                format!("{}: line {number}: {problem}", list.display()).into(),
            );
            (Value::Object(o), false)
        }
        Ok(p) => {
            let outcome = align(p);
            let line = ResultLine {
                fields: &p.fields,
                line: number,
                outcome: match &outcome {
                    Ok(r) => Ok((r, p.truth.as_ref())),
                    Err(e) => Err(e.to_string()),
                },
            };
            (line.to_value(), outcome.is_ok())
        }
    };
    if let Value::Object(o) = &mut value {
        o.insert("input_hash".into(), stable_hash(&[text.as_bytes()]).into());
        o.insert("options_hash".into(), options_hash.into());
    }
    (value, aligned)
}

/// Appends one results line in a single write; a failed write (a full device, a file size
/// limit) is cut back off, so that the file holds whole lines only, and named.
fn append_line(file: &mut std::fs::File, out: &Path, value: &Value) -> Result<()> {
    let mut text = serde_json::to_string(value).map_err(|e| Error::BadInput(e.to_string()))?;
    text.push('\n');
    let before = file.metadata().map_err(|e| Error::io(out, e))?.len();
    if let Err(e) = file.write_all(text.as_bytes()).and_then(|()| file.flush()) {
        let _ = file.set_len(before);
        return Err(Error::io(out, e));
    }
    Ok(())
}
