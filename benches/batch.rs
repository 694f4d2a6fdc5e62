//! A batch's memory and resume time at scale (issue 52): a list of 1,000,000 pairs (set
//! `RELPOSE_BENCH_PAIRS` for another count) run through `batch::run` with an aligner that
//! answers at once, so that what is measured is the batch's own reading, matching and writing:
//! the first run (every pair appended), the resume with every pair finished, and the peak
//! resident memory after each, beside the list read whole (`read_pairs`, as batch read it
//! before it streamed) on the same file in the same run. `cargo bench --bench batch`.

use std::io::Write;
use std::time::Instant;

use relpose::pipeline::batch::{self, BatchOptions, Outcome};

/// Peak resident memory of this process so far, MiB.
fn peak_mib() -> f64 {
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) };
    usage.ru_maxrss as f64 / 1024.0
}

fn main() {
    let pairs: usize = std::env::var("RELPOSE_BENCH_PAIRS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_000_000);
    let dir = std::env::temp_dir().join(format!("relpose-bench-batch-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (list, out) = (dir.join("pairs.jsonl"), dir.join("results.jsonl"));
    {
        let mut w = std::io::BufWriter::new(std::fs::File::create(&list).unwrap());
        for k in 0..pairs {
            writeln!(
                w,
                "{{\"a\": \"scans/frame-{k:07}\", \"b\": \"scans/frame-{:07}\", \"id\": {k}, \
                 \"bucket\": \"[0.5,1]\", \"pose\": [[1,0,0,0],[0,1,0,0],[0,0,1,0.1],[0,0,0,1]]}}",
                k + 1
            )
            .unwrap();
        }
    }
    let list_mib = std::fs::metadata(&list).unwrap().len() as f64 / (1 << 20) as f64;
    let start_mib = peak_mib();
    println!("{pairs} pairs, a {list_mib:.0} MiB list; peak memory before: {start_mib:.0} MiB");
    let options = BatchOptions {
        options_hash: "bench".into(),
        shard: None,
    };
    let run = |what: &str| {
        let t = Instant::now();
        let s = batch::run(
            &list,
            &out,
            &options,
            |_, _| Ok(Outcome::identity(nalgebra::Vector3::new(0.0, 0.0, 2.0))),
            |_| {},
            |_, _| {},
        )
        .unwrap();
        println!(
            "{what}: {:.1} s ({} aligned, {} finished before); peak memory {:.0} MiB",
            t.elapsed().as_secs_f64(),
            s.aligned,
            s.skipped,
            peak_mib()
        );
    };
    run("first run, every pair appended");
    let results_mib = std::fs::metadata(&out).unwrap().len() as f64 / (1 << 20) as f64;
    println!("results: {results_mib:.0} MiB");
    run("resume, every pair finished");
    let t = Instant::now();
    let whole = batch::read_pairs(&list).unwrap();
    println!(
        "the list read whole (read_pairs, as batch did before streaming): {:.1} s, {} pairs; \
         peak memory {:.0} MiB",
        t.elapsed().as_secs_f64(),
        whole.len(),
        peak_mib()
    );
    drop(whole);
    let _ = std::fs::remove_dir_all(&dir);
}
