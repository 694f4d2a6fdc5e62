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
