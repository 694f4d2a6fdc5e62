//! Image decoders on arbitrary bytes: colour (PNG, JPEG), depth (16-bit PNG, EXR), EXR
//! channels. The first byte picks the reader.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&pick, bytes)) = data.split_first() else {
        return;
    };
    let name = Path::new("fuzz-input");
    match pick % 4 {
        0 => drop(relpose::files::decode_image(bytes, name)),
        1 => drop(relpose::scan::decode_depth(bytes, false, 1000.0, name)),
        2 => drop(relpose::scan::decode_depth(bytes, true, 1.0, name)),
        _ => drop(relpose::files::decode_exr(bytes, name)),
    }
});
