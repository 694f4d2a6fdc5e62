//! The README's library example is the crate's doc test (which `cargo test` runs), so the
//! two cannot drift apart.

/// The visible lines of the crate doc's example, without rustdoc's hidden `# ` lines.
fn doc_example() -> Vec<String> {
    let lib = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/src/lib.rs")).unwrap();
    let lines: Vec<&str> = lib
        .lines()
        .take_while(|l| l.starts_with("//!"))
        .map(|l| {
            l.strip_prefix("//! ")
                .unwrap_or(l.strip_prefix("//!").unwrap())
        })
        .collect();
    let start = lines
        .iter()
        .position(|l| *l == "```")
        .expect("a doc example")
        + 1;
    let end = start + lines[start..].iter().position(|l| *l == "```").unwrap();
    lines[start..end]
        .iter()
        .filter(|l| !(l.starts_with("# ") || **l == "#"))
        .map(|l| l.to_string())
        .collect()
}

#[test]
fn readme_example_is_the_crate_doc_test() {
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).unwrap();
    let start = readme.find("```rust\n").expect("README has a rust example") + 8;
    let end = start + readme[start..].find("```").unwrap();
    let example: Vec<String> = readme[start..end].lines().map(String::from).collect();
    assert_eq!(example, doc_example());
}

/// Every relative link in the README, the changelog, docs/ and the assets' notes resolves to a
/// file or folder of the repository (the pages were split; nothing may point into the void).
#[test]
fn every_relative_link_in_the_docs_resolves() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut pages = vec![root.join("README.md"), root.join("CHANGELOG.md")];
    let mut dirs = vec![root.join("docs"), root.join("assets"), root.join("benches")];
    while let Some(dir) = dirs.pop() {
        for e in std::fs::read_dir(&dir).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                dirs.push(p);
            } else if p.extension().is_some_and(|x| x == "md") {
                pages.push(p);
            }
        }
    }
    let mut broken = Vec::new();
    for page in &pages {
        let text = std::fs::read_to_string(page).unwrap();
        for part in text.split("](").skip(1) {
            let Some(target) = part.split(')').next() else {
                continue;
            };
            let path = target.split('#').next().unwrap_or_default();
            if path.is_empty()
                || path.contains("://")
                || path.starts_with("mailto:")
                || path.contains(' ')
            {
                continue;
            }
            if !page.parent().unwrap().join(path).exists() {
                broken.push(format!(
                    "{}: {target}",
                    page.strip_prefix(root).unwrap().display()
                ));
            }
        }
    }
    assert!(
        broken.is_empty(),
        "links that resolve to nothing:\n{}",
        broken.join("\n")
    );
}

/// The README stays a five-minute read: the rest lives in docs/.
#[test]
fn the_readme_is_at_most_250_lines() {
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).unwrap();
    let lines = readme.lines().count();
    assert!(
        lines <= 250,
        "README.md has {lines} lines; move detail to docs/"
    );
}

/// README's quick start, followed literally: its `cargo run --release -- align ...` line runs
/// (with the binary this test builds) and prints what README shows, line for line up to the
/// numbers that vary (the time).
#[test]
fn the_readme_quick_start_runs_and_prints_what_it_shows() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let start = readme
        .find("## Install and first run")
        .expect("README has its first run");
    let section = &readme[start..];
    let command = section
        .lines()
        .find(|l| l.starts_with("cargo run --release -- "))
        .expect("a cargo run line");
    let args: Vec<&str> = command["cargo run --release -- ".len()..]
        .split('#')
        .next()
        .unwrap()
        .split_whitespace()
        .collect();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_relpose"))
        .args(&args)
        .current_dir(root)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got = String::from_utf8_lossy(&out.stdout);
    // The output block right after the commands.
    let block = section.split("```\n").nth(2).expect("the shown output");
    let shown: Vec<&str> = block.lines().collect();
    let printed: Vec<&str> = got.lines().collect();
    assert_eq!(printed.len(), shown.len(), "{got}");
    for (p, s) in printed.iter().zip(&shown) {
        if s.starts_with("time ") {
            assert!(p.starts_with("time "), "{p}");
        } else {
            assert_eq!(p, s);
        }
    }
}
