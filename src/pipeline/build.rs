//! Which models align and where: the policy behind [`super::Aligner::shipped`] and the command
//! line's `--weights`, `--params`, `--sensor-params`, `--one-model`, `--describer`,
//! `--descriptors` and `--device`.

use std::path::PathBuf;

use super::{AlignOptions, Aligner, Descriptors, Model, PipelineParams, shipped};
use crate::error::{Error, Result};
use crate::gpu::{Compute, Gpu};
use crate::net::candle::CandleNet;
use crate::net::complete::Completer;
use crate::net::wgsl::WgslNet;
use crate::net::{ModelSpec, NetConfig};

/// Where the network and the kernels run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum DeviceChoice {
    /// The GPU if one is given, with the network on candle and the matcher's kernels as their
    /// Rust twins where it is a CPU adapter (lavapipe), which they are faster than.
    #[default]
    Auto,
    /// Everything on the GPU given (an error without one).
    Gpu,
    /// Everything on the CPU.
    Cpu,
}

/// `net` on the device `device` asks for (`gpu`: the one opened for it, if any).
pub fn completer(net: &CandleNet, gpu: Option<&Gpu>, device: DeviceChoice) -> Result<Completer> {
    match (device, gpu) {
        (DeviceChoice::Cpu, _) | (DeviceChoice::Auto, None) => Ok(Completer::candle(net)),
        (DeviceChoice::Auto, Some(g)) => Completer::auto(net, Some(g)),
        (DeviceChoice::Gpu, Some(g)) => {
            Ok(Completer::Wgsl(Box::new(WgslNet::from_candle(g, net)?)))
        }
        (DeviceChoice::Gpu, None) => Err(Error::Gpu("no GPU adapter opened".into())),
    }
}

/// Builds an [`Aligner`]: by default exactly what `relpose align` runs ([`Aligner::shipped`]).
#[derive(Clone, Debug)]
pub struct AlignerBuilder {
    /// Whole-face network weights (safetensors from `relpose train`) in place of the shipped
    /// ones; with them, or with `params`, one model aligns every pair.
    pub weights: Option<PathBuf>,
    /// The network configuration of `weights` (`small` when `None`).
    pub config: Option<String>,
    /// Pipeline parameters for the whole-face model in place of the shipped ones.
    pub params: Option<PathBuf>,
    /// The sensor model's parameters in place of its shipped ones.
    pub sensor_params: Option<PathBuf>,
    /// Align every pair with the whole-face model (no sensor model).
    pub one_model: bool,
    /// The descriptors every model matches, in place of their parameters' choice.
    pub descriptors: Option<Descriptors>,
    /// A descriptor-stage network (`train --stage descriptor`, in `config`) that describes
    /// each completed panorama in place of the completion's own descriptor channels.
    pub describer: Option<PathBuf>,
    /// Keep the models' geometric exits (false: every pair goes through the steps).
    pub geometric_exit: bool,
    /// Where the network and the kernels run.
    pub device: DeviceChoice,
    /// Steps, hypotheses and refinement.
    pub options: AlignOptions,
}

impl Default for AlignerBuilder {
    fn default() -> Self {
        AlignerBuilder {
            weights: None,
            config: None,
            params: None,
            sensor_params: None,
            one_model: false,
            descriptors: None,
            describer: None,
            geometric_exit: true,
            device: DeviceChoice::Auto,
            options: AlignOptions::default(),
        }
    }
}

impl AlignerBuilder {
    /// A hash of everything here that changes answers (the model files' bytes, the options;
    /// not the device, nor whether maps are kept): a batch's `"options_hash"`, so that a rerun
    /// with other options or another model aligns its pairs again. The shipped models count by
    /// relpose's version.
    pub fn options_hash(&self) -> Result<String> {
        self.batch_options_hash(false)
    }

    /// [`AlignerBuilder::options_hash`] of a batch that records every pair's refined
    /// candidates too (`relpose batch --candidates`): its lines hold more, so they differ.
    pub fn batch_options_hash(&self, candidates: bool) -> Result<String> {
        let file = |path: &Option<PathBuf>| -> Result<Vec<u8>> {
            match path {
                Some(p) => crate::files::read_bytes_limited(p, crate::limits::MAX_WEIGHTS_BYTES),
                None => Ok(format!("shipped {}", env!("CARGO_PKG_VERSION")).into_bytes()),
            }
        };
        let options = AlignOptions {
            keep_maps: false,
            ..self.options.clone()
        };
        let switches = format!(
            "{:?} {:?} {} {} {:?}",
            self.config, self.descriptors, self.one_model, self.geometric_exit, options
        );
        Ok(crate::pipeline::batch::stable_hash(&[
            b"relpose batch answers 1",
            &file(&self.weights)?,
            &file(&self.params)?,
            &file(&self.sensor_params)?,
            &file(&self.describer)?,
            switches.as_bytes(),
            &[candidates as u8],
        ]))
    }

    /// Whether one model aligns every pair: asked for, or implied by other weights or
    /// parameters (the shipped sensor model was fitted beside the shipped whole-face one).
    pub fn is_one_model(&self) -> bool {
        self.one_model || self.weights.is_some() || self.params.is_some()
    }

    /// What does not go together, before anything loads.
    fn check(&self) -> Result<()> {
        if self.config.is_some() && self.weights.is_none() && self.describer.is_none() {
            return Err(Error::BadInput(
                "--config names the configuration of --weights (or --describer); without them the shipped model's is used"
                    .into(),
            ));
        }
        if self.sensor_params.is_some() && self.is_one_model() {
            return Err(Error::BadInput(format!(
                "--sensor-params: {} aligns every pair with one model, so the sensor model's parameters would not be used",
                if self.one_model {
                    "--one-model"
                } else if self.weights.is_some() {
                    "--weights"
                } else {
                    "--params"
                }
            )));
        }
        Ok(())
    }

    fn load_net(&self, weights: &std::path::Path) -> Result<CandleNet> {
        let config = NetConfig::by_name(self.config.as_deref().unwrap_or("small"))?;
        CandleNet::load(ModelSpec::new(config)?, weights, &candle_core::Device::Cpu)
    }

    fn completer(&self, net: &CandleNet, gpu: Option<&Gpu>) -> Result<Completer> {
        completer(net, gpu, self.device)
    }

    fn model(
        &self,
        net: &CandleNet,
        mut params: PipelineParams,
        gpu: Option<&Gpu>,
    ) -> Result<Model> {
        if let Some(d) = self.descriptors {
            params.descriptors = d;
        }
        if !self.geometric_exit {
            params.geometric_exit = None;
        }
        Ok(Model::new(self.completer(net, gpu)?, params))
    }

    /// The aligner, its network and kernels on `gpu` as [`AlignerBuilder::device`] says.
    pub fn build(&self, gpu: Option<&Gpu>) -> Result<Aligner> {
        self.check()?;
        let net = match &self.weights {
            Some(w) => self.load_net(w)?,
            None => shipped::net()?,
        };
        let params = match &self.params {
            Some(p) => PipelineParams::read(p)?,
            None => shipped::params()?,
        };
        let compute = match self.device {
            DeviceChoice::Auto => Compute::preferred(gpu),
            DeviceChoice::Gpu => Compute::of(gpu),
            DeviceChoice::Cpu => Compute::Cpu,
        };
        let mut aligner = Aligner::new(self.model(&net, params, gpu)?, compute);
        aligner.options = self.options.clone();
        if let Some(d) = &self.describer {
            aligner.model.describer = Some(self.completer(&self.load_net(d)?, gpu)?);
        }
        if !self.is_one_model() {
            let params = match &self.sensor_params {
                Some(p) => PipelineParams::read(p)?,
                None => shipped::sensor_params()?,
            };
            let model = self.model(&shipped::sensor_net()?, params, gpu)?;
            aligner.window = Some(super::Window {
                model,
                below_share: shipped::SENSOR_BELOW_SHARE,
            });
        }
        Ok(aligner)
    }

    /// The whole-face weights' name, for messages and results.
    pub fn weights_name(&self) -> PathBuf {
        self.weights
            .clone()
            .unwrap_or_else(|| PathBuf::from(shipped::WEIGHTS_NAME))
    }
}
