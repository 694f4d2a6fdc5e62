//! What a new user meets first (issue 51): one scan syntax everywhere, output a person reads,
//! `--json` carrying everything the text shows, and the README's key list being the JSON's.

mod common;

use common::{relpose, scratch};

fn text(out: &std::process::Output) -> (String, String) {
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

const A: &str = "assets/sample/frame-000010";
const B: &str = "assets/sample/frame-000050";

/// By default: the frames as named, the pose, confidence and probability, the ground-truth
/// error and the time, and nothing of the steps; `--verbose` adds them. `--json` has the
/// ground-truth errors too, and exactly the keys docs/aligning.md lists.
#[test]
fn align_prints_the_answer_and_its_json_holds_everything() {
    let dir = scratch("front_align");
    let json = dir.join("a.json");
    let out = relpose(&["align", A, B, "--json", json.to_str().unwrap()]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines[0], format!("A = {A}"));
    assert_eq!(lines[1], format!("B = {B}"));
    for words in [
        "pose A -> B",
        "confidence 0.",
        "probability",
        "rotation error",
        "time ",
    ] {
        assert!(stdout.contains(words), "`{words}` missing:\n{stdout}");
    }
    assert!(
        !stdout.contains("step 0") && !stdout.contains("hypotheses"),
        "{stdout}"
    );
    assert!(lines.len() <= 12, "{} lines:\n{stdout}", lines.len());
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let sorted = |keys: &[&str]| {
        let mut k: Vec<String> = keys.iter().map(|s| s.to_string()).collect();
        k.sort();
        k
    };
    let keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
    assert_eq!(sorted(&keys), sorted(relpose::pipeline::report::JSON_KEYS));
    assert_eq!(v["a"], A);
    let printed: f64 = stdout
        .split("rotation error ")
        .nth(1)
        .and_then(|s| s.split('°').next())
        .unwrap()
        .parse()
        .unwrap();
    assert!((v["ground_truth"]["rot_err"].as_f64().unwrap() - printed).abs() < 0.01);
    assert_eq!(readme_json_keys(), relpose::pipeline::report::JSON_KEYS);
    let verbose = relpose(&["align", A, B, "--verbose"]);
    let (stdout, _) = text(&verbose);
    for words in ["quaternion", "hypotheses", "up check", "time by stage"] {
        assert!(
            stdout.contains(words),
            "`{words}` missing from --verbose:\n{stdout}"
        );
    }
}

/// The top-level keys docs/aligning.md's "`--json` keys:" sentence names (backticked, outside
/// parentheses), in its order.
fn readme_json_keys() -> Vec<String> {
    let readme = std::fs::read_to_string("docs/aligning.md").unwrap();
    let start = readme
        .find("`--json` keys:")
        .expect("docs/aligning.md lists --json's keys")
        + 14;
    let end = start + readme[start..].find(".\n").unwrap();
    let mut keys = Vec::new();
    let (mut depth, mut inside, mut word) = (0, false, String::new());
    for c in readme[start..end].chars() {
        match c {
            '(' if !inside => depth += 1,
            ')' if !inside => depth -= 1,
            '`' => {
                if inside && depth == 0 {
                    keys.push(std::mem::take(&mut word));
                }
                word.clear();
                inside = !inside;
            }
            c if inside => word.push(c),
            _ => {}
        }
    }
    keys
}

/// `--ply` writes the PLY only; `--ply-png` adds the picture beside it.
#[test]
fn ply_writes_only_the_ply_unless_the_picture_is_asked_for() {
    let dir = scratch("front_ply");
    let ply = dir.join("o.ply");
    let out = relpose(&[
        "align",
        A,
        B,
        "--ply",
        ply.to_str().unwrap(),
        "--png",
        dir.join("o.png").to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out).1);
    assert!(
        ply.is_file() && dir.join("o.png").is_file(),
        "--png o.png beside --ply o.ply is the steps"
    );
    std::fs::remove_file(dir.join("o.png")).unwrap();
    let out = relpose(&["align", A, B, "--ply", ply.to_str().unwrap(), "--ply-png"]);
    assert!(out.status.success(), "{}", text(&out).1);
    assert!(dir.join("o.png").is_file());
}

/// One scan syntax: `scan show` takes the forms `align` takes; a bare image is answered with
/// the forms that would work; a depth scale ten times too small is warned about with the
/// factor.
#[test]
fn every_command_takes_one_scan_syntax_and_says_what_would_work() {
    let dir = scratch("front_syntax");
    let generic =
        format!("color={A}.color.jpg,depth={A}.depth.png,intrinsics=585:585:320:240,scale=1000");
    let out = relpose(&[
        "scan",
        "show",
        &generic,
        "--out",
        dir.join("s.png").to_str().unwrap(),
        "--device",
        "cpu",
    ]);
    assert!(out.status.success(), "{}", text(&out).1);
    let out = relpose(&["align", &format!("{A}.jpg"), B]);
    let (_, err) = text(&out);
    assert!(!out.status.success() && err.contains("not a scan"), "{err}");
    let out = relpose(&["align", "rgb/X.png", "depth/Y.png"]);
    let (_, err) = text(&out);
    assert!(
        err.contains("is an image, not a scan") && err.contains("color=rgb/X.png"),
        "{err}"
    );
    // Millimetres read at 100 units a metre: ten times too far.
    let far = generic.replace("scale=1000", "scale=100");
    let out = relpose(&["align", &far, B]);
    let (_, err) = text(&out);
    assert!(
        err.contains("median depth") && err.contains("times as large"),
        "{err}"
    );
}

/// `eval table` puts "the scans did not move" beside the method, on the same pairs, so a user
/// sees on their own frames whether it beats doing nothing.
#[test]
fn the_table_shows_the_identity_on_the_same_pairs() {
    let dir = scratch("front_identity");
    let sample = std::fs::canonicalize("assets/sample").unwrap();
    let a = relpose::scan::load_7scenes(&sample.join("frame-000010")).unwrap();
    let b = relpose::scan::load_7scenes(&sample.join("frame-000050")).unwrap();
    let truth =
        relpose::Pose::between_cameras(&a.camera_to_world.unwrap(), &b.camera_to_world.unwrap());
    let list = dir.join("pairs.jsonl");
    std::fs::write(
        &list,
        format!(
            "{}\n",
            serde_json::json!({"a": sample.join("frame-000010"), "b": sample.join("frame-000050"),
                "pose": truth, "bucket": "[0.5,1]"})
        ),
    )
    .unwrap();
    let results = dir.join("r.jsonl");
    let out = relpose(&[
        "batch",
        list.to_str().unwrap(),
        "--out",
        results.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out).1);
    let table = relpose(&["eval", "table", results.to_str().unwrap()]);
    let (stdout, stderr) = text(&table);
    assert!(table.status.success(), "{stderr}");
    let identity: Vec<&str> = stdout
        .lines()
        .filter(|l| l.starts_with("identity"))
        .collect();
    assert_eq!(identity.len(), 4, "{stdout}");
    // The identity is as far off as the pair's own rotation (4.3°): under 10°, not under 3°.
    let all = identity.iter().find(|l| l.contains(" all ")).unwrap();
    assert!(all.contains("  0.0  100.0"), "{all}");
}

/// A batch with nothing left to do loads no model and says nothing of one; the old comma
/// separator of --intrinsics still works, with a note.
#[test]
fn a_finished_batch_prints_no_banner_and_old_intrinsics_get_a_note() {
    let dir = scratch("front_banner");
    let sample = std::fs::canonicalize("assets/sample").unwrap();
    let list = dir.join("pairs.jsonl");
    std::fs::write(
        &list,
        format!(
            "{}\n",
            serde_json::json!({"a": sample.join("frame-000010"), "b": sample.join("frame-000050")})
        ),
    )
    .unwrap();
    let results = dir.join("r.jsonl");
    let args = [
        "batch",
        list.to_str().unwrap(),
        "--out",
        results.to_str().unwrap(),
    ];
    let first = relpose(&args);
    assert!(first.status.success(), "{}", text(&first).1);
    assert!(
        text(&first).1.contains("relpose: completing"),
        "{}",
        text(&first).1
    );
    let again = relpose(&args);
    let (stdout, stderr) = text(&again);
    assert!(again.status.success(), "{stderr}");
    assert!(!stderr.contains("completing"), "{stderr}");
    assert!(stdout.contains("1 done before"), "{stdout}");
    let tum = dir.join("tum");
    let out = relpose(&[
        "pairs",
        tum.to_str().unwrap(),
        "--intrinsics",
        "525,525,319.5,239.5",
        "--out",
        dir.join("p.jsonl").to_str().unwrap(),
    ]);
    assert!(
        text(&out).1.contains("write fx:fy:cx:cy"),
        "{}",
        text(&out).1
    );
}
