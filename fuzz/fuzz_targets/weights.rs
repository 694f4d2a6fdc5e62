//! The weights reader (what `--weights` loads) for the tiny network, on arbitrary bytes (first
//! byte even) or on a valid tiny-net file with bytes of the input written over it (odd): the
//! second reaches the dtype, shape and finiteness checks behind a well-formed header.
#![no_main]

use std::path::Path;
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use relpose::net::candle::CandleNet;
use relpose::net::{ModelSpec, NetConfig};

fn spec() -> &'static ModelSpec {
    static S: OnceLock<ModelSpec> = OnceLock::new();
    S.get_or_init(|| ModelSpec::new(NetConfig::tiny()).unwrap())
}

/// A valid f16 weights file of the tiny network, made once.
fn valid() -> &'static [u8] {
    static V: OnceLock<Vec<u8>> = OnceLock::new();
    V.get_or_init(|| {
        let net = CandleNet::init(spec().clone(), &candle_core::Device::Cpu, 1).unwrap();
        let path = std::env::temp_dir().join(format!("relpose-fuzz-w-{}.st", std::process::id()));
        net.save_f16(&path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let _ = std::fs::remove_file(&path);
        bytes
    })
}

fuzz_target!(|data: &[u8]| {
    let Some((&pick, rest)) = data.split_first() else {
        return;
    };
    let device = candle_core::Device::Cpu;
    let name = Path::new("fuzz-input");
    if pick % 2 == 0 {
        let _ = CandleNet::load_bytes(spec().clone(), rest, name, &device);
        return;
    }
    // (offset: u32, byte) patches onto the valid file; the first ones land in its header.
    let mut bytes = valid().to_vec();
    for patch in rest.chunks_exact(5) {
        let at = u32::from_le_bytes([patch[0], patch[1], patch[2], patch[3]]) as usize;
        let at = if pick & 2 != 0 { at % 4096 } else { at % bytes.len() };
        if at < bytes.len() {
            bytes[at] = patch[4];
        }
    }
    let _ = CandleNet::load_bytes(spec().clone(), &bytes, name, &device);
});
