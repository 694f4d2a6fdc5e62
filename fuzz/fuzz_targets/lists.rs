//! The text formats users hand relpose, on arbitrary text: room manifests, pair lists, batch
//! lists (with their scan names), pipeline parameters. The first byte picks the parser.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&pick, bytes)) = data.split_first() else {
        return;
    };
    let Ok(text) = std::str::from_utf8(bytes) else {
        return;
    };
    let name = Path::new("fuzz-input");
    match pick % 4 {
        0 => drop(relpose::synth::dataset::parse_manifest(text, name)),
        1 => drop(relpose::synth::pairs::PairSet::parse(text, name)),
        2 => {
            if let Ok(lines) = relpose::pipeline::batch::parse_pairs(text, name) {
                for (_, line) in lines.iter() {
                    if let Ok(pair) = line {
                        let base = Path::new("/nonexistent-fuzz-base");
                        let _ = relpose::pipeline::spec::ScanSpec::parse(&pair.a, base);
                        let _ = relpose::pipeline::spec::ScanSpec::parse(&pair.b, base);
                    }
                }
            }
        }
        _ => drop(relpose::pipeline::PipelineParams::parse(text, name)),
    }
});
