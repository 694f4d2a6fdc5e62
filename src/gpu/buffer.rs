use std::marker::PhantomData;

use bytemuck::Pod;
use wgpu::util::DeviceExt;

use super::Gpu;
use crate::error::{Error, Result};

/// A storage buffer of `len` elements of `T`.
pub struct GpuBuffer<T: Pod> {
    /// The wgpu buffer, for binding.
    pub buffer: wgpu::Buffer,
    len: usize,
    _t: PhantomData<T>,
}

impl<T: Pod> GpuBuffer<T> {
    fn check_size(gpu: &Gpu, len: usize) -> Result<u64> {
        let bytes = (len.max(1) * std::mem::size_of::<T>()) as u64;
        let limit = gpu.limits().max_storage_buffer_binding_size;
        if bytes > limit {
            return Err(Error::Gpu(format!(
                "a buffer of {bytes} bytes exceeds the adapter's storage binding limit of {limit}"
            )));
        }
        Ok(bytes)
    }

    const USAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE
        .union(wgpu::BufferUsages::COPY_SRC)
        .union(wgpu::BufferUsages::COPY_DST);

    /// A buffer holding `data` (at least one element is allocated; bindings cannot be empty).
    pub fn from_slice(gpu: &Gpu, data: &[T]) -> Result<Self> {
        Self::check_size(gpu, data.len())?;
        let zero = [T::zeroed()];
        let contents: &[T] = if data.is_empty() { &zero } else { data };
        let buffer = gpu.scoped(|| {
            gpu.device
                .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: None,
                    contents: bytemuck::cast_slice(contents),
                    usage: Self::USAGE,
                })
        })?;
        Ok(GpuBuffer {
            buffer,
            len: data.len(),
            _t: PhantomData,
        })
    }

    /// A buffer of `len` copies of `value`: tests fill outputs with a poison value so that
    /// elements a kernel fails to write show up.
    pub fn filled(gpu: &Gpu, len: usize, value: T) -> Result<Self> {
        Self::from_slice(gpu, &vec![value; len])
    }

    /// A buffer of `len` zero elements.
    pub fn zeros(gpu: &Gpu, len: usize) -> Result<Self> {
        Self::filled(gpu, len, T::zeroed())
    }

    /// Elements held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when it holds no element.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Overwrites the buffer with `data` (exactly `len` elements).
    pub fn write(&self, gpu: &Gpu, data: &[T]) -> Result<()> {
        if data.len() != self.len {
            return Err(Error::BadInput(format!(
                "writing {} elements into a buffer of {}",
                data.len(),
                self.len
            )));
        }
        gpu.queue
            .write_buffer(&self.buffer, 0, bytemuck::cast_slice(data));
        Ok(())
    }

    /// Copies the buffer back to the host (waits for all submitted work).
    pub fn read(&self, gpu: &Gpu) -> Result<Vec<T>> {
        if self.len == 0 {
            return Ok(Vec::new());
        }
        let bytes = (self.len * std::mem::size_of::<T>()) as u64;
        let staging = gpu.scoped(|| {
            let staging = gpu.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("readback"),
                size: bytes,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            let mut encoder = gpu.device.create_command_encoder(&Default::default());
            encoder.copy_buffer_to_buffer(&self.buffer, 0, &staging, 0, bytes);
            gpu.queue.submit([encoder.finish()]);
            staging
        })?;
        let out = bytemuck::pod_collect_to_vec(&super::map_read(gpu, &staging)?);
        Ok(out)
    }
}

/// A uniform buffer holding one `T` (kernel parameters).
pub struct Uniform<T: Pod> {
    /// The wgpu buffer, for binding.
    pub buffer: wgpu::Buffer,
    _t: PhantomData<T>,
}

impl<T: Pod> Uniform<T> {
    /// A uniform holding `value`.
    pub fn new(gpu: &Gpu, value: &T) -> Result<Self> {
        let buffer = gpu.scoped(|| {
            gpu.device
                .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("params"),
                    contents: bytemuck::bytes_of(value),
                    usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                })
        })?;
        Ok(Uniform {
            buffer,
            _t: PhantomData,
        })
    }
}
