//! Small helpers of the commands: the device, progress bars, networks and matchers from files, number formatting.

use super::*;

pub(crate) fn open_gpu(choice: DeviceChoice) -> Result<Option<Gpu>> {
    match choice {
        DeviceChoice::Cpu => Ok(None),
        DeviceChoice::Gpu => Gpu::new().map(Some),
        DeviceChoice::Auto => match Gpu::new() {
            Ok(g) => Ok(Some(g)),
            Err(e) => {
                eprintln!("relpose: {e}; using the CPU");
                Ok(None)
            }
        },
    }
}

pub(crate) fn progress_bar(total: usize, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(total as u64);
    let style = indicatif::ProgressStyle::with_template(&format!(
        "{{elapsed_precise}} [{{bar:40}}] {{pos}}/{{len}} {what} ({{per_sec}}, ETA {{eta}}) {{msg}}"
    ))
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    bar.set_style(style);
    bar
}

/// Weights and data made at different face sizes cannot meet: say which and where.
pub(crate) fn check_face_sizes(
    face: u32,
    weights: &std::path::Path,
    data_face: Option<u32>,
    data: &std::path::Path,
) -> Result<()> {
    match data_face {
        Some(s) if s != face => Err(Error::BadInput(format!(
            "weights {} complete {face}-pixel faces, but {} has {s}-pixel faces",
            weights.display(),
            data.display()
        ))),
        _ => Ok(()),
    }
}

pub(crate) fn load_net(
    config: &str,
    weights: &std::path::Path,
) -> Result<relpose::net::candle::CandleNet> {
    let spec = relpose::net::ModelSpec::new(relpose::net::NetConfig::by_name(config)?)?;
    relpose::net::candle::CandleNet::load(spec, weights, &candle_core::Device::Cpu)
}

/// `--weights` if given (in configuration `config`), else the shipped model; with its name.
pub(crate) fn load_net_or_shipped(
    config: &str,
    weights: &Option<PathBuf>,
) -> Result<(relpose::net::candle::CandleNet, PathBuf)> {
    use relpose::pipeline::shipped;
    Ok(match weights {
        Some(w) => (load_net(config, w)?, w.clone()),
        None => (shipped::net()?, PathBuf::from(shipped::WEIGHTS_NAME)),
    })
}

/// The completion network on the device asked for (`gpu` is what [`open_gpu`] opened for it).
pub(crate) fn completer(
    net: &relpose::net::candle::CandleNet,
    gpu: Option<&Gpu>,
    device: DeviceChoice,
) -> Result<relpose::net::complete::Completer> {
    relpose::pipeline::build::completer(net, gpu, device)
}

pub(crate) fn fmt_row(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:>10.6}"))
        .collect::<Vec<_>>()
        .join(" ")
}

pub(crate) fn angle_deg(p: &relpose::Pose) -> f64 {
    relpose::geom::rotation_error_deg(p, &relpose::Pose::identity())
}
