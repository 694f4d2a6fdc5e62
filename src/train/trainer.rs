//! The trainer: the network, Adam's state, a step, checkpoints.

use super::*;

/// A training run's state.
pub struct Trainer {
    /// The run's options.
    pub opts: TrainOptions,
    /// The network being trained.
    pub net: CandleNet,
    pub(super) adam: Adam,
    /// Steps taken.
    pub step: usize,
    pub(super) rng: Rng,
    pub(super) rooms: Vec<(PathBuf, Manifest)>,
    pub(super) device: Device,
    /// The descriptor-stage network a completion run pulls towards.
    pub(super) teacher: Option<CandleNet>,
}

impl Trainer {
    /// A fresh run on the train split of `data`, from `opts.seed`'s initialisation.
    pub fn new(opts: TrainOptions, data: &Path) -> Result<Trainer> {
        let device = Device::Cpu;
        let spec = ModelSpec::new(opts.config)?;
        let mut net = CandleNet::init(spec, &device, opts.seed)?;
        let rooms = rooms_in_split(data, Split::Train)?;
        for (dir, m) in &rooms {
            let problem = if m.face_size != opts.config.face {
                format!(
                    "has {}-pixel faces; the network's configuration is for {}",
                    m.face_size, opts.config.face
                )
            } else if m.views.len() < 2 {
                format!(
                    "lists {} view; training pairs two views of a room",
                    m.views.len()
                )
            } else {
                continue;
            };
            return Err(Error::bad_file(dir.join("manifest.json"), problem));
        }
        let teacher = match &opts.teacher {
            Some(path) => {
                // The teacher's own optional parts are read from its file.
                let config = NetConfig {
                    confidence: false,
                    descriptor_skips: false,
                    ..opts.config
                };
                Some(CandleNet::load(ModelSpec::new(config)?, path, &device)?)
            }
            None => None,
        };
        // The parameters become Adam's variables.
        let adam = Adam::new(&mut net, opts.beta1, opts.beta2)?;
        Ok(Trainer {
            rng: Rng::new(opts.seed ^ 0x7A11),
            opts,
            adam,
            net,
            step: 0,
            rooms,
            device,
            teacher,
        })
    }

    fn batch(&mut self) -> Result<(Vec<Sample>, Vec<PairCorrespondences>)> {
        let mut samples = Vec::new();
        let mut corr = Vec::new();
        for _ in 0..self.opts.pairs_per_batch {
            let (dir, m) = &self.rooms[self.rng.below(self.rooms.len())];
            let a = self.rng.below(m.views.len());
            let b = (a + 1 + self.rng.below(m.views.len() - 1)) % m.views.len();
            let (va, vb) = (read_view(dir, m, a)?, read_view(dir, m, b)?);
            let (ma, mb) = (m.views[a].camera_to_room, m.views[b].camera_to_room);
            for (own, other, to_own) in [
                (&va, &vb, Pose::between_cameras(&mb, &ma)),
                (&vb, &va, Pose::between_cameras(&ma, &mb)),
            ] {
                let paired = self.rng.f64() < self.opts.pair_fraction;
                let noisy = perturbation(
                    &mut self.rng,
                    self.opts.rotation_noise_deg,
                    self.opts.translation_noise_m,
                )
                .compose(&to_own);
                let mut sample = make_sample(
                    own,
                    paired.then_some((other, &noisy)),
                    self.opts.observation,
                    &mut self.rng,
                )?;
                if self.opts.stage == Stage::Descriptor || self.teacher.is_some() {
                    sample.ground_truth = Some(ground_truth_input(own)?);
                }
                samples.push(sample);
            }
            let n = samples.len();
            let share = self.opts.observed_to_completed;
            let cross = (share > 0.0).then(|| Cross {
                observed_a: &samples[n - 2].observed[..],
                observed_b: &samples[n - 1].observed[..],
                share,
                observed_negatives: self.opts.observed_negatives,
            });
            let (pa, pb, neg) = correspondences(
                &va,
                &vb,
                self.opts.descriptor_samples,
                self.opts.hard_negatives,
                cross,
                &mut self.rng,
            );
            corr.push(PairCorrespondences {
                sample_a: samples.len() - 2,
                sample_b: samples.len() - 1,
                pixels_a: pa,
                pixels_b: pb,
                negatives: neg,
            });
        }
        Ok((samples, corr))
    }

    /// One optimisation step; returns the loss terms ([`LOSS_TERMS`]) and the total.
    pub fn step(&mut self) -> Result<([f64; 7], f64)> {
        let (samples, corr) = self.batch()?;
        let hw = (
            self.opts.config.face as usize,
            4 * self.opts.config.face as usize,
        );
        let stacked = |ground_truth: bool| -> Result<HashMap<String, Tensor>> {
            let mut inputs = HashMap::new();
            for (name, channels) in self.net.spec.inputs.clone() {
                let plane = stack(
                    &samples,
                    |s| s.input(&name, ground_truth),
                    channels,
                    hw,
                    &self.device,
                )?;
                inputs.insert(name.clone(), plane);
            }
            Ok(inputs)
        };
        let pred = self
            .net
            .forward(&stacked(self.opts.stage == Stage::Descriptor)?)?;
        let teacher = match &self.teacher {
            Some(t) => {
                let c = t.spec.config;
                Some(
                    t.forward(&stacked(true)?)?
                        .narrow(1, c.descriptor_channel(), c.descriptor_dim)
                        .map_err(net_err)?
                        .detach(),
                )
            }
            None => None,
        };
        let (total, parts) = losses(
            &pred,
            teacher.as_ref(),
            &samples,
            &corr,
            &self.opts,
            &self.device,
        )?;
        let grads = total.backward().map_err(net_err)?;
        self.step += 1;
        let lr = match self.opts.lr_drop_at {
            Some(at) if self.step > at => self.opts.lr * self.opts.lr_drop_factor,
            _ => self.opts.lr,
        };
        self.adam.step(&grads, self.step, lr)?;
        let total = total.to_scalar::<f32>().map_err(net_err)? as f64;
        Ok((parts, total))
    }

    /// Writes weights, Adam moments, step and generator state into one file, atomically.
    pub fn save_checkpoint(&self, path: &Path) -> Result<()> {
        let mut all: HashMap<String, Tensor> = HashMap::new();
        for AdamVar { name, param, m, v } in &self.adam.vars {
            all.insert(name.clone(), param.as_tensor().clone());
            all.insert(format!("adam.m.{name}"), m.as_tensor().clone());
            all.insert(format!("adam.v.{name}"), v.as_tensor().clone());
        }
        let state = self.rng.state();
        let meta = vec![self.step as u32, state as u32, (state >> 32) as u32];
        all.insert(
            "meta.step_rng".into(),
            Tensor::from_vec(meta, 3, &self.device).map_err(net_err)?,
        );
        crate::files::write_safetensors(path, &all)
    }

    /// Continues from a checkpoint written by [`Trainer::save_checkpoint`].
    pub fn resume(opts: TrainOptions, data: &Path, path: &Path) -> Result<Trainer> {
        let mut t = Trainer::new(opts, data)?;
        let loaded = crate::net::candle::read_tensors(path, &t.device)?;
        let get = |k: &str| {
            loaded
                .get(k)
                .ok_or_else(|| Error::bad_file(path, format!("checkpoint has no tensor {k}")))
        };
        for AdamVar { name, param, m, v } in &t.adam.vars {
            for (var, key) in [
                (param, name.clone()),
                (m, format!("adam.m.{name}")),
                (v, format!("adam.v.{name}")),
            ] {
                let src = get(&key)?;
                if src.dims() != var.as_tensor().dims() {
                    return Err(Error::bad_file(
                        path,
                        format!(
                            "tensor {key} has shape {:?}, expected {:?}",
                            src.dims(),
                            var.as_tensor().dims()
                        ),
                    ));
                }
                let value = crate::net::candle::checked_parameter(path, &key, src)?;
                var.set(&value).map_err(net_err)?;
            }
        }
        let meta = get("meta.step_rng")?;
        let meta: Vec<u32> = match (meta.dtype(), meta.dims()) {
            (DType::U32, [3]) => meta.to_vec1().map_err(net_err)?,
            (dtype, dims) => {
                return Err(Error::bad_file(
                    path,
                    format!("meta.step_rng is {dtype:?} {dims:?}; a checkpoint has 3 u32 values"),
                ));
            }
        };
        t.step = meta[0] as usize;
        t.rng = Rng::from_state(meta[1] as u64 | (meta[2] as u64) << 32);
        Ok(t)
    }

    /// Replaces the parameters by those of a weights file of the same network (f32 or f16),
    /// keeping Adam's moments at zero: the start of a fine-tuning run. Optional parts the file's
    /// network lacks keep their initialisation where this one gains them: a confidence head,
    /// and the descriptor head when it gains skips (its shapes change).
    pub(crate) fn load_weights(&mut self, path: &Path) -> Result<()> {
        let loaded = crate::net::candle::read_tensors(path, &self.device)?;
        // The file's own network: this one with the optional parts the file has (this one
        // itself when no variant fits, so that every parameter is then required); and the
        // network without optional parts, whose parameters the file must always have.
        let in_file =
            crate::net::candle::optional_parts_of(self.net.spec.clone(), &loaded)?.parameters();
        let base = ModelSpec::new(NetConfig {
            confidence: false,
            descriptor_skips: false,
            ..self.opts.config
        })?
        .parameters();
        let has = |params: &[(String, Vec<usize>)], name: &str, shape: &[usize]| {
            params
                .iter()
                .any(|(n, s)| n == name && s.as_slice() == shape)
        };
        for AdamVar { name, param: p, .. } in &self.adam.vars {
            // A parameter of an optional part this network gains over the file's (a
            // confidence head, reshaped descriptor skips) keeps its initialisation.
            let shape = p.as_tensor().dims();
            if !has(&in_file, name, shape) && !has(&base, name, shape) {
                continue;
            }
            let src = loaded
                .get(name)
                .ok_or_else(|| Error::bad_file(path, format!("has no tensor {name}")))?;
            if src.dims() != p.as_tensor().dims() {
                return Err(Error::bad_file(
                    path,
                    format!(
                        "tensor {name} has shape {:?}, expected {:?}",
                        src.dims(),
                        p.as_tensor().dims()
                    ),
                ));
            }
            p.set(&crate::net::candle::checked_parameter(path, name, src)?)
                .map_err(net_err)?;
        }
        Ok(())
    }

    /// The trained weights alone (what ships), as safetensors.
    pub(crate) fn save_weights(&self, path: &Path) -> Result<()> {
        self.net.save(path)
    }
}
