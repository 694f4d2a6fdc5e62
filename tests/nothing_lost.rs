//! Nothing written is ever lost (issue 52): one writer per results file, resume that keeps
//! every result, outputs that never land on inputs, temp files that follow no planted link, and
//! the process's limits (file size, address space, threads, arguments) met with a message.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use common::{json_lines, relpose, scratch};
use relpose::pipeline::batch::{self, BatchOptions, Outcome, PairLine, Shard};

const IDENTITY: &str = "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]";

/// A fake answer: the identity with `line` as its confidence's seed.
fn fake(line: usize) -> Outcome {
    let mut o = Outcome::identity(nalgebra::Vector3::new(0.0, 0.0, 2.0));
    o.confidence = 0.01 * line as f64;
    o
}

/// `n` pairs of the sample frames (absolute paths), each with its own id.
fn sample_list(dir: &Path, n: usize) -> PathBuf {
    let sample = std::fs::canonicalize("assets/sample").unwrap();
    let list = dir.join("pairs.jsonl");
    let lines: String = (0..n)
        .map(|k| {
            format!(
                "{}\n",
                serde_json::json!({"a": sample.join("frame-000010"), "b": sample.join("frame-000050"),
                    "id": format!("pair-{k}"), "pose": serde_json::from_str::<serde_json::Value>(IDENTITY).unwrap()})
            )
        })
        .collect();
    std::fs::write(&list, lines).unwrap();
    list
}

/// Every file under `dir` with its bytes, to show that nothing changed.
fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out: Vec<(PathBuf, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .map(|p| {
            let bytes = std::fs::read(&p).unwrap();
            (p, bytes)
        })
        .collect();
    out.sort();
    out
}

fn stderr_of(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A second run on a results file that a first one holds is refused, naming the holder; two
/// started together leave every pair exactly once.
#[test]
fn two_batches_on_one_results_file_refuse_the_second_and_lose_nothing() {
    let dir = scratch("two_batches");
    let list = sample_list(&dir, 6);
    let out = dir.join("results.jsonl");
    let bin = env!("CARGO_BIN_EXE_relpose");
    // The lock held by this process: the run is refused before any work, naming it.
    {
        use std::os::fd::AsRawFd;
        let held = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&out)
            .unwrap();
        assert_eq!(
            unsafe { libc::flock(held.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) },
            0
        );
        let refused = relpose(&[
            "batch",
            list.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        let err = stderr_of(&refused);
        assert_eq!(refused.status.code(), Some(1), "{err}");
        assert!(
            err.contains("being written by another run")
                && err.contains(&format!("process {}", std::process::id())),
            "{err}"
        );
        assert_eq!(std::fs::read(&out).unwrap(), b"", "nothing written");
    }
    // Two runs started together: one is refused, the other writes every pair once.
    let spawn = || {
        Command::new(bin)
            .args([
                "batch",
                list.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (a, b) = (spawn(), spawn());
    let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    let codes = [a.status.code(), b.status.code()];
    assert!(
        codes.contains(&Some(0)) && codes.contains(&Some(1)),
        "{codes:?}: {} / {}",
        stderr_of(&a),
        stderr_of(&b)
    );
    let refused = if a.status.code() == Some(1) { &a } else { &b };
    assert!(stderr_of(refused).contains("being written by another run"));
    let got = json_lines(&out);
    let mut ids: Vec<&str> = got.iter().map(|v| v["id"].as_str().unwrap()).collect();
    ids.sort();
    assert_eq!(ids, (0..6).map(|k| format!("pair-{k}")).collect::<Vec<_>>());
    assert!(got.iter().all(|v| v["estimate"].is_object()));
}

/// Runs a batch of `list` into `out` with a fake aligner, recording the lines it aligns.
fn fake_run(list: &Path, out: &Path, options: &BatchOptions) -> (batch::Summary, Vec<usize>) {
    let mut calls = Vec::new();
    let s = batch::run(
        list,
        out,
        options,
        |p: &PairLine, _: &Path| {
            calls.push(p.line);
            Ok(fake(p.line))
        },
        |_| {},
        |_, _| {},
    )
    .unwrap();
    (s, calls)
}

fn with_hash(hash: &str) -> BatchOptions {
    BatchOptions {
        options_hash: hash.into(),
        shard: None,
    }
}

fn pair(k: usize, truth: &str) -> String {
    format!("{{\"a\": \"x{k}\", \"b\": \"y{k}\", \"id\": \"p{k}\", \"pose\": {truth}}}\n")
}

/// Resume keeps every result it does not redo: an edit to the list redoes only the changed
/// lines, a changed option or ground truth redoes (said once), results of another list stay,
/// and the file is only ever appended to.
#[test]
fn resume_after_edits_and_option_changes_keeps_every_result() {
    let dir = scratch("resume_edits");
    let (list, out) = (dir.join("pairs.jsonl"), dir.join("r.jsonl"));
    let four: String = (1..=4).map(|k| pair(k, IDENTITY)).collect();
    std::fs::write(&list, &four).unwrap();
    let opts = with_hash("a");
    let (s, calls) = fake_run(&list, &out, &opts);
    assert_eq!((s.aligned, calls.len()), (4, 4));
    let first = std::fs::read(&out).unwrap();
    // A comment and a new pair at the top: the four are still finished.
    std::fs::write(&list, format!("# edited\n{}{four}", pair(9, IDENTITY))).unwrap();
    let (s, calls) = fake_run(&list, &out, &opts);
    assert_eq!((s.skipped, s.aligned), (4, 1), "{:?}", s.notes);
    assert_eq!(calls, vec![2], "only the new pair, on line 2");
    let second = std::fs::read(&out).unwrap();
    assert_eq!(
        &second[..first.len()],
        &first[..],
        "appended, never rewritten"
    );
    // Other options: every pair again, said once; the table counts each pair once.
    let (s, calls) = fake_run(&list, &out, &with_hash("b"));
    assert_eq!((s.skipped, calls.len()), (0, 5));
    assert!(
        s.notes
            .iter()
            .any(|n| n.contains("5 pairs were finished with other options")),
        "{:?}",
        s.notes
    );
    let r = batch::read_results(&out).unwrap();
    assert_eq!((r.pairs.len(), r.superseded), (5, 5));
    // A changed ground truth redoes that pair only.
    let moved = "[[1,0,0,0.5],[0,1,0,0],[0,0,1,0],[0,0,0,1]]";
    std::fs::write(
        &list,
        format!(
            "# edited\n{}{}{}",
            pair(9, IDENTITY),
            pair(1, moved),
            &four[four.find("\n").unwrap() + 1..]
        ),
    )
    .unwrap();
    let (s, calls) = fake_run(&list, &out, &with_hash("b"));
    assert_eq!((s.skipped, calls), (4, vec![3]));
    let last = json_lines(&out).pop().unwrap();
    assert!(
        (last["trans_err"].as_f64().unwrap() - 0.5).abs() < 1e-9,
        "{last}"
    );
    // Another list's results file: its results are kept and reported, not deleted.
    let before = std::fs::read(&out).unwrap();
    let other = dir.join("other.jsonl");
    std::fs::write(&other, pair(7, IDENTITY)).unwrap();
    let (s, _) = fake_run(&other, &out, &with_hash("b"));
    assert!(
        s.notes
            .iter()
            .any(|n| n.contains("belong to no pair of this list")),
        "{:?}",
        s.notes
    );
    assert_eq!(&std::fs::read(&out).unwrap()[..before.len()], &before[..]);
}

/// A list line that fails to parse keeps its id in its error line; a quaternion that disagrees
/// with its matrix is that pair's error, one that agrees is taken.
#[test]
fn bad_list_lines_keep_their_id_and_quaternions_are_checked() {
    let dir = scratch("bad_lines");
    let (list, out) = (dir.join("pairs.jsonl"), dir.join("r.jsonl"));
    let agreeing = format!("{{\"matrix\": {IDENTITY}, \"quaternion_wxyz\": [1, 0, 0, 0]}}");
    let wrong = format!("{{\"matrix\": {IDENTITY}, \"quaternion_wxyz\": [0, 1, 0, 0]}}");
    std::fs::write(
        &list,
        format!(
            "{{\"a\": \"x\", \"b\": \"y\", \"id\": \"bad-bucket\", \"bucket\": \"[7,8]\"}}\n{}{}",
            pair(2, &wrong),
            pair(3, &agreeing)
        ),
    )
    .unwrap();
    let (s, calls) = fake_run(&list, &out, &with_hash("a"));
    assert_eq!((s.failed, calls), (2, vec![3]));
    let got = json_lines(&out);
    assert_eq!(got[0]["id"], "bad-bucket");
    assert!(got[0]["error"].as_str().unwrap().contains("bucket"));
    assert_eq!(got[1]["id"], "p2");
    assert!(
        got[1]["error"]
            .as_str()
            .unwrap()
            .contains("quaternion_wxyz"),
        "{}",
        got[1]
    );
    assert!(got[2]["estimate"].is_object());
}

/// Shards take every N-th pair each, into their own files, which the table reads as one.
#[test]
fn shards_split_a_list_into_files_of_their_own() {
    let dir = scratch("shards");
    let list = dir.join("pairs.jsonl");
    let lines: String = (1..=7).map(|k| pair(k, IDENTITY)).collect();
    std::fs::write(&list, format!("# seven pairs\n{lines}")).unwrap();
    let out = dir.join("r.jsonl");
    let mut all = Vec::new();
    for index in 0..3 {
        let shard = Shard { index, count: 3 };
        let path = shard.out_path(&out);
        assert_eq!(
            path.file_name().unwrap().to_str().unwrap(),
            format!("r.shard-{index}-of-3.jsonl")
        );
        let options = BatchOptions {
            options_hash: "a".into(),
            shard: Some(shard),
        };
        let (s, calls) = fake_run(&list, &path, &options);
        assert_eq!(s.pairs, calls.len());
        all.extend(calls);
        // Stable under resume: a rerun of the shard has nothing to do.
        let (s, calls) = fake_run(&list, &path, &options);
        assert_eq!((s.aligned, calls.len()), (0, 0));
    }
    all.sort();
    assert_eq!(
        all,
        (2..=8).collect::<Vec<_>>(),
        "every pair in exactly one shard"
    );
    let paths: Vec<PathBuf> = (0..3)
        .map(|i| Shard { index: i, count: 3 }.out_path(&out))
        .collect();
    let r =
        batch::read_results_files(&paths.iter().map(PathBuf::as_path).collect::<Vec<_>>()).unwrap();
    assert_eq!(r.pairs.len(), 7);
    // The table reads the shards' files as one.
    let table = relpose(
        &["eval", "table"]
            .into_iter()
            .chain(paths.iter().map(|p| p.to_str().unwrap()))
            .collect::<Vec<_>>(),
    );
    assert!(table.status.success(), "{}", stderr_of(&table));
    assert!(
        String::from_utf8_lossy(&table.stdout).contains(" 7 "),
        "{}",
        String::from_utf8_lossy(&table.stdout)
    );
    // The command line: each shard into its own file beside --out.
    let list = sample_list(&dir, 2);
    let cli_out = dir.join("cli.jsonl");
    for k in 0..2 {
        let shard = format!("{k}/2");
        let run = relpose(&[
            "batch",
            list.to_str().unwrap(),
            "--out",
            cli_out.to_str().unwrap(),
            "--shard",
            &shard,
        ]);
        assert!(run.status.success(), "{}", stderr_of(&run));
        let got = json_lines(&dir.join(format!("cli.shard-{k}-of-2.jsonl")));
        assert_eq!(got.len(), 1);
        assert_eq!(got[0]["id"], format!("pair-{k}"));
    }
    assert!(!cli_out.exists());
    for bad in ["3/3", "1", "a/2", "0/0", "-1/2"] {
        assert!(Shard::parse(bad).is_err(), "{bad}");
    }
    assert_eq!(Shard::parse("2/5"), Ok(Shard { index: 2, count: 5 }));
}

/// Every output that lands on an input of the same command, or on another output, is refused
/// before any work, naming both; no file changes.
#[test]
fn outputs_that_would_overwrite_inputs_are_refused_before_any_work() {
    let dir = scratch("clobber");
    for f in std::fs::read_dir("assets/sample").unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, dir.join(f.file_name().unwrap())).unwrap();
    }
    let results = dir.join("r.jsonl");
    std::fs::write(
        &results,
        "{\"line\": 1, \"rot_err\": 1.0, \"trans_err\": 0.1}\n",
    )
    .unwrap();
    std::fs::hard_link(dir.join("frame-000050.pose.txt"), dir.join("linked.txt")).unwrap();
    std::os::unix::fs::symlink(dir.join("frame-000010.depth.png"), dir.join("link.png")).unwrap();
    std::fs::write(
        dir.join("pairs.jsonl"),
        "{\"a\": \"frame-000010\", \"b\": \"frame-000050\"}\n",
    )
    .unwrap();
    std::fs::write(dir.join("weights.safetensors"), b"earlier weights").unwrap();
    let d = |name: &str| dir.join(name).to_str().unwrap().to_string();
    let (a, b) = (d("frame-000010"), d("frame-000050"));
    let before = snapshot(&dir);
    // align A B with these outputs, and the other commands whole.
    let align = |outputs: &[(&str, &str)]| -> Vec<String> {
        let mut args = vec!["align".to_string(), a.clone(), b.clone()];
        for (flag, name) in outputs {
            args.push(flag.to_string());
            if !name.is_empty() {
                args.push(d(name));
            }
        }
        args
    };
    let words = |args: &[&str]| args.iter().map(|s| s.to_string()).collect::<Vec<String>>();
    let r = d("r.jsonl");
    let cases: Vec<(Vec<String>, &str)> = vec![
        (align(&[("--png", "frame-000010.depth.png")]), "scan A"),
        (align(&[("--json", "frame-000050.pose.txt")]), "scan B"),
        (align(&[("--json", "camera-intrinsics.txt")]), "scan A"),
        (align(&[("--ply", "frame-000050.color.jpg")]), "scan B"),
        (align(&[("--json", "linked.txt")]), "scan B"),
        (align(&[("--png", "link.png")]), "scan A"),
        (
            align(&[("--json", "o.ply"), ("--ply", "o.ply")]),
            "same file",
        ),
        (
            align(&[("--ply", "o.ply"), ("--ply-png", ""), ("--png", "o.png")]),
            "same file",
        ),
        (words(&["eval", "table", &r, "--json", &r]), "results file"),
        (
            words(&[
                "pairs",
                dir.to_str().unwrap(),
                "--out",
                &d("frame-000010.pose.txt"),
            ]),
            "frames",
        ),
        (
            words(&["scan", "show", &a, "--out", &d("frame-000010.depth.png")]),
            "the frame",
        ),
        // Folders of outputs: export's pairs.jsonl, and a training run's weights.
        (
            words(&[
                "eval",
                "export",
                &d("pairs.jsonl"),
                "--out",
                dir.to_str().unwrap(),
            ]),
            "the pair list",
        ),
        (
            words(&[
                "train",
                "--data",
                dir.to_str().unwrap(),
                "--init",
                &d("weights.safetensors"),
                "--out",
                dir.to_str().unwrap(),
                "--steps",
                "1",
            ]),
            "--init",
        ),
    ];
    for (args, words) in cases {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = relpose(&args);
        let err = stderr_of(&out);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(
            err.contains(words) && (err.contains("overwrite") || err.contains("same file")),
            "{args:?}: {err}"
        );
        assert!(
            !err.contains("relpose: completing"),
            "{args:?}: work started: {err}"
        );
        assert!(snapshot(&dir) == before, "{args:?} changed a file");
    }
}

/// Temp files follow no planted symlink and leave nothing behind; an output that is a symlink
/// is written through (the link stays), by atomic writes and by batch's appends alike.
#[test]
fn planted_symlinks_redirect_nothing_and_a_linked_output_is_written_through() {
    let dir = scratch("symlinks");
    let victim = dir.join("victim.txt");
    std::fs::write(&victim, "precious").unwrap();
    let out = dir.join("a.json");
    // Every name the old writer used, planted.
    for name in [
        ".a.json.perm-probe".to_string(),
        format!(".a.json.tmp{}", std::process::id()),
        "a.perm-probe".into(),
    ] {
        std::os::unix::fs::symlink(&victim, dir.join(name)).unwrap();
    }
    relpose::files::write_json(&out, &serde_json::json!({"k": 1}), "test").unwrap();
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious");
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(names.is_empty(), "left behind: {names:?}");
    // A linked output: written through, the link kept.
    let real = dir.join("real.json");
    let link = dir.join("link.json");
    std::fs::write(&real, "{}").unwrap();
    std::os::unix::fs::symlink(&real, &link).unwrap();
    relpose::files::write_json(&link, &serde_json::json!({"k": 2}), "test").unwrap();
    assert!(
        std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink()
    );
    assert!(std::fs::read_to_string(&real).unwrap().contains('2'));
    // A linked results file: appended through the link on every run, the link kept.
    let list = dir.join("pairs.jsonl");
    std::fs::write(&list, format!("{}{}", pair(1, IDENTITY), pair(2, IDENTITY))).unwrap();
    let (results, results_link) = (dir.join("results.jsonl"), dir.join("r-link.jsonl"));
    std::os::unix::fs::symlink(&results, &results_link).unwrap();
    fake_run(&list, &results_link, &with_hash("a"));
    std::fs::write(
        &list,
        format!(
            "{}{}{}",
            pair(1, IDENTITY),
            pair(2, IDENTITY),
            pair(3, IDENTITY)
        ),
    )
    .unwrap();
    let (s, _) = fake_run(&list, &results_link, &with_hash("a"));
    assert_eq!((s.skipped, s.aligned), (2, 1));
    assert!(
        std::fs::symlink_metadata(&results_link)
            .unwrap()
            .file_type()
            .is_symlink()
    );
    assert_eq!(json_lines(&results).len(), 3);
}

/// Runs `script` in bash with the relpose binary as `$RELPOSE`.
fn bash(script: &str) -> std::process::Output {
    Command::new("bash")
        .args(["-c", script])
        .env("RELPOSE", env!("CARGO_BIN_EXE_relpose"))
        .output()
        .unwrap()
}

/// A file size limit is an error naming the file and the limit, with no torn file left (a
/// results file keeps whole lines only); an address-space limit too small to start under is
/// named before any work.
#[test]
fn resource_limits_are_errors_that_name_them() {
    let dir = scratch("limits");
    let ply = dir.join("o.ply");
    let out = bash(&format!(
        "ulimit -f 64; exec \"$RELPOSE\" align assets/sample/frame-000010 assets/sample/frame-000050 --ply {}",
        ply.display()
    ));
    let err = stderr_of(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("o.ply") && err.contains("file size limit"),
        "{err}"
    );
    let left: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
    assert!(left.is_empty(), "{left:?}");
    // A batch whose results outgrow the limit: whole lines only, the error naming the file.
    let list = sample_list(&dir, 8);
    let results = dir.join("r.jsonl");
    let out = bash(&format!(
        "ulimit -f 8; exec \"$RELPOSE\" batch {} --out {}",
        list.display(),
        results.display()
    ));
    let err = stderr_of(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("r.jsonl") && err.contains("file size limit"),
        "{err}"
    );
    let text = std::fs::read_to_string(&results).unwrap();
    assert!(text.ends_with('\n') && !text.is_empty(), "torn: {text}");
    let got = json_lines(&results);
    assert!(!got.is_empty() && got.len() < 8);
    // Too little address space to start: said, naming the limit.
    let out = bash(
        "ulimit -v 262144; exec \"$RELPOSE\" align assets/sample/frame-000010 assets/sample/frame-000050",
    );
    let err = stderr_of(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("ulimit -v") && err.contains("256 MiB"),
        "{err}"
    );
}

/// Far more worker threads than cores are capped with a warning, and the work is done.
#[test]
fn a_thread_count_past_the_cap_is_capped_with_a_warning() {
    let out = Command::new(env!("CARGO_BIN_EXE_relpose"))
        .args([
            "align",
            "assets/sample/frame-000010",
            "assets/sample/frame-000050",
        ])
        .env("RAYON_NUM_THREADS", "100000")
        .output()
        .unwrap();
    let err = stderr_of(&out);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("RAYON_NUM_THREADS=100000") && err.contains("running"),
        "{err}"
    );
}

/// An argument that is not UTF-8 is named, with the flag it belongs to.
#[test]
fn an_argument_that_is_not_utf8_is_named() {
    use std::os::unix::ffi::OsStrExt;
    let bad = std::ffi::OsStr::from_bytes(b"frame-\xff");
    let out = Command::new(env!("CARGO_BIN_EXE_relpose"))
        .arg("align")
        .arg(bad)
        .arg("assets/sample/frame-000050")
        .output()
        .unwrap();
    let err = stderr_of(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("argument 2") && err.contains("not UTF-8"),
        "{err}"
    );
    let out = Command::new(env!("CARGO_BIN_EXE_relpose"))
        .args([
            "align",
            "assets/sample/frame-000010",
            "assets/sample/frame-000050",
            "--config",
        ])
        .arg(bad)
        .output()
        .unwrap();
    let err = stderr_of(&out);
    assert!(err.contains("argument 5 (the value of --config)"), "{err}");
}

/// What changes answers changes the options' hash; where they run does not.
#[test]
fn the_options_hash_follows_what_changes_answers() {
    use relpose::pipeline::AlignerBuilder;
    let base = AlignerBuilder::default();
    let h = base.options_hash().unwrap();
    let mut steps = base.clone();
    steps.options.steps = Some(1);
    let mut device = base.clone();
    device.device = relpose::pipeline::build::DeviceChoice::Cpu;
    let mut maps = base.clone();
    maps.options.keep_maps = true;
    assert_ne!(steps.options_hash().unwrap(), h);
    assert_eq!(device.options_hash().unwrap(), h);
    assert_eq!(maps.options_hash().unwrap(), h);
}

/// `relpose align ... --json --ply --ply-png | head -n 1`: the reader leaves after the first line, the
/// files are all written, and align ends quietly with exit 0.
#[test]
fn head_n_1_costs_no_file() {
    let dir = scratch("head_n_1");
    let (json, ply) = (dir.join("o.json"), dir.join("o.ply"));
    for _ in 0..3 {
        let out = bash(&format!(
            "\"$RELPOSE\" align assets/sample/frame-000010 assets/sample/frame-000050 --json {} \
             --ply {} --ply-png | head -n 1; echo \"status ${{PIPESTATUS[0]}}\"",
            json.display(),
            ply.display()
        ));
        let text = String::from_utf8_lossy(&out.stdout);
        let err = stderr_of(&out);
        assert!(text.ends_with("status 0\n"), "{text}{err}");
        assert_eq!(text.lines().count(), 2, "{text}");
        assert!(!err.contains("panicked") && !err.contains("error"), "{err}");
        assert!(json.is_file() && ply.is_file() && dir.join("o.png").is_file());
        for f in [&json, &ply] {
            std::fs::remove_file(f).unwrap();
        }
    }
}

/// The results file other writers (the Python package's cluster runs) share with batch: a
/// second open is refused while one is held (a `WouldBlock` I/O error naming the holder),
/// answers count once each and only under their own options, failures count none, a torn
/// line is cut off, and what one writes the other resumes.
#[test]
fn a_results_file_is_shared_with_batch_on_its_terms() {
    use batch::ResultsFile;
    let dir = scratch("results_file");
    let (list, out) = (dir.join("pairs.jsonl"), dir.join("r.jsonl"));
    let (a, b) = (pair(0, IDENTITY), pair(1, IDENTITY));
    std::fs::write(&list, format!("{a}{b}{a}")).unwrap();
    {
        let mut file = ResultsFile::open(&out, "h").unwrap();
        assert!(!file.torn() && !file.take_finished(&a));
        let refused = ResultsFile::open(&out, "h").err().expect("a second writer");
        match &refused {
            relpose::Error::Io { source, .. } => {
                assert_eq!(source.kind(), std::io::ErrorKind::WouldBlock, "{refused}")
            }
            other => panic!("{other}"),
        }
        assert!(refused.to_string().contains("being written by another run"));
        for (k, text) in [(1, &a), (2, &b)] {
            let (value, _) = batch::result_line(text.trim(), k, &list, "h", |p| match p.line {
                1 => Ok(fake(1)),
                _ => Err(relpose::Error::BadInput("no such frame".into())),
            });
            file.append(&value).unwrap();
        }
    }
    // Batch takes the one answer, aligns the failed pair again and the second copy of the first.
    let (s, calls) = fake_run(&list, &out, &with_hash("h"));
    assert_eq!((s.skipped, calls), (1, vec![2, 3]));
    std::fs::write(
        &out,
        std::fs::read_to_string(&out).unwrap() + "{\"line\": 9, \"esti",
    )
    .unwrap();
    let mut file = ResultsFile::open(&out, "h").unwrap();
    assert!(file.torn());
    assert!(file.take_finished(&a) && file.take_finished(&format!("  {}", a.trim())));
    assert!(!file.take_finished(&a) && file.take_finished(&b) && !file.take_finished(&b));
    assert_eq!(file.untaken(), 0);
    drop(file);
    let mut other = ResultsFile::open(&out, "other options").unwrap();
    assert!(!other.torn() && !other.take_finished(&a));
    assert!(other.take_other_options(&a) && other.take_other_options(&a));
    assert_eq!(other.untaken(), 1);
    assert_eq!(json_lines(&out).len(), 4);
}
