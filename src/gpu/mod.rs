//! The GPU: a wgpu device and queue, owned or borrowed from the host application, with a cache
//! of compute kernels, typed buffers, one dispatch helper and readback. wgpu validation and
//! out-of-memory errors come back as [`Error::Gpu`] through error scopes, never as panics.

mod buffer;
pub mod layout;
pub mod matmul;
pub mod reduce;
pub mod shaders;

pub use buffer::{GpuBuffer, Uniform};

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use crate::error::{Error, Result};

/// GPU work recorded for one submission ([`Gpu::submit`]): dispatches and buffer copies, in
/// order. It holds its own handles to the buffers, so temporaries may be dropped after
/// recording; a whole network's forward pass is one submission instead of one per operation.
#[derive(Default)]
pub struct Recording {
    steps: Vec<Step>,
}

enum Step {
    Dispatch {
        kernel: shaders::Kernel,
        buffers: Vec<wgpu::Buffer>,
        workgroups: [u32; 3],
    },
    Copy {
        src: wgpu::Buffer,
        dst: wgpu::Buffer,
        dst_offset: u64,
        size: u64,
    },
}

impl Recording {
    pub(crate) fn dispatch(&mut self, d: Dispatch) {
        self.steps.push(Step::Dispatch {
            kernel: d.kernel,
            buffers: d.buffers.iter().map(|b| (*b).clone()).collect(),
            workgroups: d.workgroups,
        });
    }

    /// Copies all of `src` into `dst` at element `offset` (channel concatenation).
    pub fn copy_into<T: bytemuck::Pod>(
        &mut self,
        src: &GpuBuffer<T>,
        dst: &GpuBuffer<T>,
        offset: usize,
    ) -> Result<()> {
        if offset + src.len() > dst.len() {
            return Err(Error::BadInput(format!(
                "copying {} elements at {offset} into a buffer of {}",
                src.len(),
                dst.len()
            )));
        }
        let size = std::mem::size_of::<T>() as u64;
        self.steps.push(Step::Copy {
            src: src.buffer.clone(),
            dst: dst.buffer.clone(),
            dst_offset: offset as u64 * size,
            size: src.len() as u64 * size,
        });
        Ok(())
    }

    /// True when nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }
}

/// One kernel launch: the kernel's buffers are bound in order to `@group(0) @binding(0..)`.
#[derive(Clone, Copy)]
pub struct Dispatch<'a> {
    /// The kernel ([`shaders::kernel`]).
    pub kernel: shaders::Kernel,
    /// Its buffers, bound in order.
    pub buffers: &'a [&'a wgpu::Buffer],
    /// Workgroups along x, y and z.
    pub workgroups: [u32; 3],
}

/// Where a computation runs: on a [`Gpu`] (WGSL kernels) or on the CPU (their Rust twins).
#[derive(Clone, Copy, Debug)]
pub enum Compute<'a> {
    /// The WGSL kernels on this device.
    Gpu(&'a Gpu),
    /// The Rust twins.
    Cpu,
}

impl<'a> Compute<'a> {
    /// The GPU when one is given, else the CPU.
    pub fn of(gpu: Option<&'a Gpu>) -> Compute<'a> {
        gpu.map_or(Compute::Cpu, Compute::Gpu)
    }

    /// The GPU unless there is none or it is a CPU adapter (lavapipe), where the kernels' Rust
    /// twins are faster: matching the sample pair took 10.5 s on lavapipe, 1.5 s on the twins.
    pub fn preferred(gpu: Option<&'a Gpu>) -> Compute<'a> {
        match gpu {
            Some(g) if g.info().device_type != wgpu::DeviceType::Cpu => Compute::Gpu(g),
            _ => Compute::Cpu,
        }
    }
}

/// A wgpu device and queue with relpose's compiled kernels: one opened by relpose, or the caller's own.
/// Cloning is cheap and shares the device, the queue and the compiled kernels (an owned
/// [`crate::Aligner`] keeps a clone).
#[derive(Clone)]
pub struct Gpu {
    /// The device the kernels run on.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    kernels: Arc<Mutex<HashMap<&'static str, Arc<wgpu::ComputePipeline>>>>,
}

impl std::fmt::Debug for Gpu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Gpu({} on {:?})", self.info.name, self.info.backend)
    }
}

/// Adapters best first: discrete, integrated, virtual, then CPU ones (lavapipe); within a kind
/// native backends before GL.
fn adapter_rank(info: &wgpu::AdapterInfo) -> (u8, u8) {
    let kind = match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    };
    (kind, (info.backend == wgpu::Backend::Gl) as u8)
}

impl Gpu {
    /// Opens the best adapter this machine has. `WGPU_BACKEND` (e.g. `vulkan`, `gl`) limits the
    /// backends; `RELPOSE_ADAPTER` picks an adapter by a piece of its name (case-insensitive) or
    /// by its index in [`Gpu::adapters`].
    pub fn new() -> Result<Gpu> {
        let adapters = Self::enumerate();
        let wanted = std::env::var("RELPOSE_ADAPTER")
            .ok()
            .filter(|s| !s.is_empty());
        let mut chosen: Vec<wgpu::Adapter> = match &wanted {
            None => adapters,
            Some(w) => {
                let names: Vec<String> = adapters.iter().map(|a| a.get_info().name).collect();
                let picked: Vec<wgpu::Adapter> = match w.parse::<usize>() {
                    Ok(i) => adapters.into_iter().nth(i).into_iter().collect(),
                    Err(_) => adapters
                        .into_iter()
                        .filter(|a| a.get_info().name.to_lowercase().contains(&w.to_lowercase()))
                        .collect(),
                };
                if picked.is_empty() {
                    return Err(Error::Gpu(format!(
                        "RELPOSE_ADAPTER={w} matches none of the adapters {names:?}"
                    )));
                }
                picked
            }
        };
        chosen.sort_by_key(|a| adapter_rank(&a.get_info()));
        let adapter = chosen.into_iter().next().ok_or_else(|| {
            Error::Gpu(
                "no GPU adapter found; on Debian/Ubuntu `apt-get install mesa-vulkan-drivers` \
                 gives a CPU one (lavapipe)"
                    .into(),
            )
        })?;
        let info = adapter.get_info();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("relpose"),
            required_features: wgpu::Features::empty(),
            // Compute wants the adapter's real buffer limits, not WebGPU's defaults.
            required_limits: adapter.limits(),
            ..Default::default()
        }))
        .map_err(|e| Error::Gpu(format!("requesting a device on {}: {e}", info.name)))?;
        // Errors outside an error scope would otherwise panic in wgpu's default handler.
        device.on_uncaptured_error(Arc::new(|e| {
            eprintln!("relpose: uncaptured wgpu error: {e}")
        }));
        Ok(Gpu {
            device,
            queue,
            info,
            kernels: Arc::new(Mutex::new(HashMap::new())),
        })
    }

    /// Uses the host application's device and queue (cheap handles; nothing new is created).
    /// The host keeps its own uncaptured-error handler; relpose's errors are caught in scopes.
    pub fn from_device(device: wgpu::Device, queue: wgpu::Queue) -> Gpu {
        let info = device.adapter_info();
        Gpu {
            device,
            queue,
            info,
            kernels: Arc::new(Mutex::new(HashMap::new())),
        }
    }

    fn enumerate() -> Vec<wgpu::Adapter> {
        let desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        let backends = desc.backends;
        let instance = wgpu::Instance::new(desc);
        pollster::block_on(instance.enumerate_adapters(backends))
    }

    /// Every adapter this machine offers, in enumeration order (what `RELPOSE_ADAPTER=N` indexes).
    pub fn adapters() -> Vec<wgpu::AdapterInfo> {
        Self::enumerate().iter().map(|a| a.get_info()).collect()
    }

    /// The adapter's name, type and driver.
    pub fn info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }

    /// The device's limits.
    pub fn limits(&self) -> wgpu::Limits {
        self.device.limits()
    }

    /// The compiled pipeline of `shaders/NAME.wgsl`, created once per `Gpu`.
    pub fn kernel(&self, kernel: shaders::Kernel) -> Result<Arc<wgpu::ComputePipeline>> {
        let name = kernel.name();
        if let Some(k) = self.kernels.lock().unwrap().get(name) {
            return Ok(k.clone());
        }
        let source = shaders::source(name)?;
        let pipeline = self
            .scoped(|| {
                let module = self
                    .device
                    .create_shader_module(wgpu::ShaderModuleDescriptor {
                        label: Some(name),
                        source: wgpu::ShaderSource::Wgsl(source.into()),
                    });
                self.device
                    .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                        label: Some(name),
                        layout: None,
                        module: &module,
                        entry_point: Some("main"),
                        compilation_options: Default::default(),
                        cache: None,
                    })
            })
            .map_err(|e| Error::Shader {
                name: name.into(),
                message: e.to_string(),
            })?;
        let pipeline = Arc::new(pipeline);
        self.kernels.lock().unwrap().insert(name, pipeline.clone());
        Ok(pipeline)
    }

    /// Records the dispatches in order into one submission and waits for it. Data stays on the
    /// GPU between dispatches, so iterative kernels need no readback per step.
    pub fn run(&self, dispatches: &[Dispatch]) -> Result<()> {
        let mut recording = Recording::default();
        for d in dispatches {
            recording.dispatch(*d);
        }
        self.submit(recording)
    }

    /// Submits recorded work as one command buffer and waits for it.
    pub fn submit(&self, recording: Recording) -> Result<()> {
        let mut pipelines = Vec::new();
        let limit = self.device.limits().max_compute_workgroups_per_dimension;
        for step in &recording.steps {
            if let Step::Dispatch {
                kernel, workgroups, ..
            } = step
            {
                if workgroups.iter().any(|&n| n > limit) {
                    return Err(Error::Gpu(format!(
                        "kernel {}: {workgroups:?} workgroups exceed the adapter's {limit} per dimension",
                        kernel.name()
                    )));
                }
                pipelines.push(self.kernel(*kernel)?);
            }
        }
        self.scoped(|| {
            let mut encoder = self.device.create_command_encoder(&Default::default());
            let mut pipelines = pipelines.iter();
            for step in &recording.steps {
                match step {
                    Step::Copy {
                        src,
                        dst,
                        dst_offset,
                        size,
                    } => encoder.copy_buffer_to_buffer(src, 0, dst, *dst_offset, *size),
                    Step::Dispatch {
                        kernel,
                        buffers,
                        workgroups,
                    } => {
                        let pipeline = pipelines.next().expect("one pipeline per dispatch");
                        let layout = pipeline.get_bind_group_layout(0);
                        let entries: Vec<wgpu::BindGroupEntry> = buffers
                            .iter()
                            .enumerate()
                            .map(|(i, b)| wgpu::BindGroupEntry {
                                binding: i as u32,
                                resource: b.as_entire_binding(),
                            })
                            .collect();
                        let group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                            label: Some(kernel.name()),
                            layout: &layout,
                            entries: &entries,
                        });
                        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                            label: Some(kernel.name()),
                            timestamp_writes: None,
                        });
                        pass.set_pipeline(pipeline);
                        pass.set_bind_group(0, &group, &[]);
                        let [x, y, z] = *workgroups;
                        pass.dispatch_workgroups(x, y, z);
                    }
                }
            }
            self.queue.submit([encoder.finish()]);
        })?;
        self.wait()
    }

    /// Blocks until all submitted work is done.
    pub fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| Error::Gpu(format!("waiting for the device: {e}")))
    }

    /// Runs `f` inside validation and out-of-memory error scopes and turns what they caught into
    /// an error.
    pub(crate) fn scoped<T>(&self, f: impl FnOnce() -> T) -> Result<T> {
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f();
        let v = pollster::block_on(validation.pop());
        let o = pollster::block_on(oom.pop());
        match v.or(o) {
            Some(e) => Err(Error::Gpu(e.to_string())),
            None => Ok(out),
        }
    }
}

/// Maps a `MAP_READ` buffer (after its copies were submitted), copies it out, unmaps it.
pub(crate) fn map_read(gpu: &Gpu, buffer: &wgpu::Buffer) -> Result<Vec<u8>> {
    let slice = buffer.slice(..);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    gpu.wait()?;
    rx.recv()
        .map_err(|_| Error::Gpu("readback callback never ran".into()))?
        .map_err(|e| Error::Gpu(format!("mapping a readback buffer: {e}")))?;
    let view = slice
        .get_mapped_range()
        .map_err(|e| Error::Gpu(format!("reading a mapped buffer: {e:?}")))?;
    let out = view.to_vec();
    drop(view);
    buffer.unmap();
    Ok(out)
}

/// Number of workgroups of `size` threads that cover `n` items.
pub fn groups(n: usize, size: u32) -> u32 {
    n.div_ceil(size as usize).max(1) as u32
}
