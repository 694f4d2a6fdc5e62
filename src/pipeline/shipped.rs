//! What ships in `assets/model/`, built into the library so that the commands need no flag:
//! the whole-face model and the sensor-window model, each with its fitted parameters.

use std::path::Path;

use super::PipelineParams;
use crate::error::Result;
use crate::net::candle::CandleNet;

/// The `small` completion network (f16 safetensors).
#[cfg(feature = "shipped-model")]
const WEIGHTS: &[u8] = include_bytes!("../../assets/model/small64-f16.safetensors");
/// The shipped weights' path in the repository (for messages and results).
pub const WEIGHTS_NAME: &str = "assets/model/small64-f16.safetensors";
/// The fitted pipeline parameters for it.
const PARAMS: &str = include_str!("../../assets/model/pipeline-small64.json");
const PARAMS_NAME: &str = "assets/model/pipeline-small64.json";

/// The `small` network fine-tuned on sensor windows, for scans that see only part of their
/// front face.
#[cfg(feature = "shipped-model")]
const SENSOR_WEIGHTS: &[u8] = include_bytes!("../../assets/model/small64-sensor-f16.safetensors");
/// The sensor model's path in the repository.
pub const SENSOR_WEIGHTS_NAME: &str = "assets/model/small64-sensor-f16.safetensors";
/// The pipeline parameters fitted for the sensor model on sensor windows.
const SENSOR_PARAMS: &str = include_str!("../../assets/model/pipeline-sensor64.json");
const SENSOR_PARAMS_NAME: &str = "assets/model/pipeline-sensor64.json";
/// A pair goes to the sensor model when either scan observes less than this share of its
/// front face. The whole-face model only ever saw the whole face (share 1); a Kinect frame
/// covers about 0.2 of it, a 90° 4:3 sensor 0.75.
pub const SENSOR_BELOW_SHARE: f64 = 0.8;

#[cfg(feature = "shipped-model")]
fn load(weights: &'static [u8], name: &str) -> Result<CandleNet> {
    use crate::net::{ModelSpec, NetConfig};
    let spec = ModelSpec::new(NetConfig::small())?;
    CandleNet::load_bytes(spec, weights, Path::new(name), &candle_core::Device::Cpu)
}

/// Without the embedded weights, a model must be given.
#[cfg(not(feature = "shipped-model"))]
fn load(_: (), name: &str) -> Result<CandleNet> {
    Err(crate::Error::BadInput(format!(
        "relpose was built without the `shipped-model` feature, so {name} is not in it: give weights and parameters (AlignerBuilder::weights and ::params, or --weights and --params)"
    )))
}
#[cfg(not(feature = "shipped-model"))]
const WEIGHTS: () = ();
#[cfg(not(feature = "shipped-model"))]
const SENSOR_WEIGHTS: () = ();

/// The shipped network on the CPU.
pub fn net() -> Result<CandleNet> {
    load(WEIGHTS, WEIGHTS_NAME)
}

/// The shipped pipeline parameters.
pub fn params() -> Result<PipelineParams> {
    PipelineParams::parse(PARAMS, Path::new(PARAMS_NAME))
}

/// The shipped sensor model on the CPU.
pub fn sensor_net() -> Result<CandleNet> {
    load(SENSOR_WEIGHTS, SENSOR_WEIGHTS_NAME)
}

/// The pipeline parameters fitted for the sensor model.
pub fn sensor_params() -> Result<PipelineParams> {
    PipelineParams::parse(SENSOR_PARAMS, Path::new(SENSOR_PARAMS_NAME))
}

#[cfg(all(test, feature = "shipped-model"))]
mod tests {
    /// A scan keeps only [`crate::scan::SENSOR_KEYPOINTS`]: a shipped matcher that took more
    /// would silently get fewer on sensor frames than its parameters say.
    #[test]
    fn shipped_matchers_take_no_more_sensor_keypoints_than_a_scan_keeps() {
        for params in [super::params(), super::sensor_params()] {
            let max = params
                .expect("shipped parameters")
                .matcher
                .keypoints
                .max_keypoints;
            assert!(max <= crate::scan::SENSOR_KEYPOINTS, "max_keypoints {max}");
        }
    }
}
