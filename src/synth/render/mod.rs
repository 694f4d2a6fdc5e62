//! The cube-map renderer: a wgpu render pipeline with four render targets
//! (`shaders/render_room.wgsl`) and its CPU twin, a ray caster over the same boxes.

mod cpu;

pub use crate::scan::view::View;
pub use cpu::*;

use glam::{Mat3, Vec3};

use super::material::material_color;
use super::room::Room;
use crate::error::{Error, Result};
use crate::geom::Pose;
use crate::geom::cube::pixel_ray;
use crate::gpu::{Gpu, GpuBuffer, Uniform};

const NEAR: f32 = 0.02;
const FAR: f32 = 100.0;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Vertex {
    pos: [f32; 3],
    part: u32,
    normal: [f32; 3],
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct PartInfo {
    instance: u32,
    material: u32,
    _pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuMaterial {
    pattern: u32,
    scale: f32,
    angle: f32,
    _pad: f32,
    color_a: [f32; 4],
    color_b: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct CameraUniform {
    // Rows of the room-to-camera rotation, as the kernel's r0, r1, r2.
    r0: [f32; 4],
    r1: [f32; 4],
    r2: [f32; 4],
    t: [f32; 4],
    near: f32,
    far: f32,
    seed: u32,
    _pad: u32,
}

/// The vertex, part, material and camera layouts, which `render_room.wgsl` mirrors.
pub(crate) fn layouts() -> Vec<crate::gpu::layout::HostLayout> {
    vec![
        crate::gpu::layout::host_layout!(
            "Vertex",
            Vertex {
                pos,
                part,
                normal,
                _pad
            }
        ),
        crate::gpu::layout::host_layout!(
            "PartInfo",
            PartInfo {
                instance,
                material,
                _pad
            }
        ),
        crate::gpu::layout::host_layout!(
            "Material",
            GpuMaterial {
                pattern,
                scale,
                angle,
                _pad,
                color_a,
                color_b
            }
        ),
        crate::gpu::layout::host_layout!(
            "Camera",
            CameraUniform {
                r0,
                r1,
                r2,
                t,
                near,
                far,
                seed,
                _pad
            }
        ),
    ]
}

/// Room-to-camera rotation and translation in f32 (`p_cam = r p_room + t`).
fn room_to_camera(camera_to_room: &Pose) -> (Mat3, Vec3) {
    let inv = camera_to_room.inverse();
    let r = Mat3::from_cols_array(&std::array::from_fn(|k| inv.r[(k % 3, k / 3)] as f32));
    (r, Vec3::new(inv.t.x as f32, inv.t.y as f32, inv.t.z as f32))
}

/// A seed for the material noise that depends on the room only.
fn room_seed(room: &Room) -> u32 {
    (room.seed ^ (room.seed >> 32)) as u32
}

/// The 6 faces of a box: (axis, sign).
const BOX_FACES: [(usize, f32); 6] = [
    (0, -1.0),
    (0, 1.0),
    (1, -1.0),
    (1, 1.0),
    (2, -1.0),
    (2, 1.0),
];

fn triangles(room: &Room) -> Vec<Vertex> {
    let mut out = Vec::with_capacity(room.parts.len() * 36);
    for (pi, p) in room.parts.iter().enumerate() {
        let (lo, hi) = (Vec3::from(p.min), Vec3::from(p.max));
        for (axis, sign) in BOX_FACES {
            let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
            let corner = |ua: bool, ub: bool| {
                let mut v = if sign > 0.0 { hi } else { lo };
                v[a] = if ua { hi[a] } else { lo[a] };
                v[b] = if ub { hi[b] } else { lo[b] };
                v
            };
            let mut normal = [0.0; 3];
            normal[axis] = sign;
            for (ua, ub) in [
                (false, false),
                (true, false),
                (true, true),
                (false, false),
                (true, true),
                (false, true),
            ] {
                out.push(Vertex {
                    pos: corner(ua, ub).to_array(),
                    part: pi as u32,
                    normal,
                    _pad: 0,
                });
            }
        }
    }
    out
}

/// A room's geometry and materials uploaded to the GPU once, rendered from many cameras.
pub struct RoomMesh {
    vertices: GpuBuffer<Vertex>,
    parts: GpuBuffer<PartInfo>,
    materials: GpuBuffer<GpuMaterial>,
    count: u32,
    seed: u32,
    classes: Vec<u8>,
}

impl RoomMesh {
    /// The room's boxes as one vertex buffer on `gpu`.
    pub fn new(gpu: &Gpu, room: &Room) -> Result<RoomMesh> {
        let tris = triangles(room);
        let parts: Vec<PartInfo> = room
            .parts
            .iter()
            .map(|p| PartInfo {
                instance: p.instance,
                material: p.material,
                _pad: [0; 2],
            })
            .collect();
        let materials: Vec<GpuMaterial> = room
            .materials
            .iter()
            .map(|m| GpuMaterial {
                pattern: m.pattern.code(),
                scale: m.scale,
                angle: m.angle,
                _pad: 0.0,
                color_a: [m.color_a[0], m.color_a[1], m.color_a[2], 1.0],
                color_b: [m.color_b[0], m.color_b[1], m.color_b[2], 1.0],
            })
            .collect();
        Ok(RoomMesh {
            count: tris.len() as u32,
            vertices: GpuBuffer::from_slice(gpu, &tris)?,
            parts: GpuBuffer::from_slice(gpu, &parts)?,
            materials: GpuBuffer::from_slice(gpu, &materials)?,
            seed: room_seed(room),
            classes: room.instances.iter().map(|i| i.class).collect(),
        })
    }
}

const FORMATS: [wgpu::TextureFormat; 4] = [
    wgpu::TextureFormat::Rgba8Unorm,
    wgpu::TextureFormat::R32Float,
    wgpu::TextureFormat::Rgba16Float,
    wgpu::TextureFormat::Rgba32Float,
];

/// A render failure on wgpu's GL backend (what wgpu falls back to when a machine has no
/// Vulkan driver) says so and names the fix: GL cannot render into the renderer's 32-bit float
/// targets, and wgpu's raw message ("Format R32Float is not renderable") does not say why.
fn with_backend_hint(backend: wgpu::Backend, adapter: &str, message: &str) -> String {
    if backend == wgpu::Backend::Gl {
        format!(
            "{message} (the adapter is {adapter} on OpenGL, which cannot render relpose's float \
             targets; relpose needs Vulkan, Metal or DX12: on Debian/Ubuntu \
             `apt-get install mesa-vulkan-drivers` gives a CPU Vulkan adapter, lavapipe)"
        )
    } else {
        message.to_string()
    }
}

/// The render pipeline and its targets for one face size.
pub struct Renderer {
    size: u32,
    pipeline: wgpu::RenderPipeline,
    targets: Vec<wgpu::Texture>,
    depth_buffer: wgpu::Texture,
}

impl Renderer {
    /// A renderer of `size`-pixel faces.
    pub fn new(gpu: &Gpu, size: u32) -> Result<Renderer> {
        crate::scan::check_face_size(size)?;
        let source = crate::gpu::shaders::source("render_room")?;
        let device = &gpu.device;
        let extent = wgpu::Extent3d {
            width: 4 * size,
            height: size,
            depth_or_array_layers: 1,
        };
        let texture = |format, usage| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some("render target"),
                size: extent,
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        gpu.scoped(|| {
            let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some("render_room"),
                source: wgpu::ShaderSource::Wgsl(source.into()),
            });
            let targets: Vec<Option<wgpu::ColorTargetState>> = FORMATS
                .iter()
                .map(|&format| {
                    Some(wgpu::ColorTargetState {
                        format,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    })
                })
                .collect();
            let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some("render_room"),
                layout: None,
                vertex: wgpu::VertexState {
                    module: &module,
                    entry_point: Some("vs_main"),
                    compilation_options: Default::default(),
                    buffers: &[],
                },
                primitive: wgpu::PrimitiveState {
                    cull_mode: None,
                    ..Default::default()
                },
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: wgpu::TextureFormat::Depth32Float,
                    depth_write_enabled: Some(true),
                    depth_compare: Some(wgpu::CompareFunction::Less),
                    stencil: Default::default(),
                    bias: Default::default(),
                }),
                multisample: Default::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &module,
                    entry_point: Some("fs_main"),
                    compilation_options: Default::default(),
                    targets: &targets,
                }),
                multiview_mask: None,
                cache: None,
            });
            let usage = wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC;
            Renderer {
                size,
                pipeline,
                targets: FORMATS.iter().map(|&f| texture(f, usage)).collect(),
                depth_buffer: texture(
                    wgpu::TextureFormat::Depth32Float,
                    wgpu::TextureUsages::RENDER_ATTACHMENT,
                ),
            }
        })
        .map_err(|e| Error::Shader {
            name: "render_room".into(),
            message: with_backend_hint(gpu.info().backend, &gpu.info().name, &e.to_string()),
        })
    }

    /// Its face size.
    pub fn size(&self) -> u32 {
        self.size
    }

    /// Renders the 4 faces seen by a camera at `camera_to_room`.
    pub fn render(&self, gpu: &Gpu, mesh: &RoomMesh, camera_to_room: &Pose) -> Result<View> {
        let (r, t) = room_to_camera(camera_to_room);
        let camera = Uniform::new(
            gpu,
            &CameraUniform {
                r0: r.row(0).extend(0.0).to_array(),
                r1: r.row(1).extend(0.0).to_array(),
                r2: r.row(2).extend(0.0).to_array(),
                t: [t.x, t.y, t.z, 0.0],
                near: NEAR,
                far: FAR,
                seed: mesh.seed,
                _pad: 0,
            },
        )?;
        let s = self.size;
        let bytes_per_px = [4u32, 4, 8, 16];
        let row_bytes: Vec<u32> = bytes_per_px
            .iter()
            .map(|b| (4 * s * b).div_ceil(256) * 256)
            .collect();
        let readback: Vec<wgpu::Buffer> = row_bytes
            .iter()
            .map(|rb| {
                gpu.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("render readback"),
                    size: (*rb * s) as u64,
                    usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                })
            })
            .collect();
        gpu.scoped(|| {
            let views: Vec<wgpu::TextureView> = self
                .targets
                .iter()
                .map(|t| t.create_view(&Default::default()))
                .collect();
            let depth_view = self.depth_buffer.create_view(&Default::default());
            let layout = self.pipeline.get_bind_group_layout(0);
            let group = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("render_room"),
                layout: &layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: mesh.vertices.buffer.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: mesh.parts.buffer.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 2,
                        resource: mesh.materials.buffer.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 3,
                        resource: camera.buffer.as_entire_binding(),
                    },
                ],
            });
            let mut encoder = gpu.device.create_command_encoder(&Default::default());
            {
                let attachments: Vec<Option<wgpu::RenderPassColorAttachment>> = views
                    .iter()
                    .map(|view| {
                        Some(wgpu::RenderPassColorAttachment {
                            view,
                            depth_slice: None,
                            resolve_target: None,
                            ops: wgpu::Operations {
                                load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                                store: wgpu::StoreOp::Store,
                            },
                        })
                    })
                    .collect();
                let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                    label: Some("render_room"),
                    color_attachments: &attachments,
                    depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                        view: &depth_view,
                        depth_ops: Some(wgpu::Operations {
                            load: wgpu::LoadOp::Clear(1.0),
                            store: wgpu::StoreOp::Discard,
                        }),
                        stencil_ops: None,
                    }),
                    timestamp_writes: None,
                    occlusion_query_set: None,
                    multiview_mask: None,
                });
                pass.set_pipeline(&self.pipeline);
                pass.set_bind_group(0, &group, &[]);
                for face in 0..4 {
                    pass.set_viewport((face * s) as f32, 0.0, s as f32, s as f32, 0.0, 1.0);
                    pass.draw(0..mesh.count, face..face + 1);
                }
            }
            for ((texture, buffer), rb) in self.targets.iter().zip(&readback).zip(&row_bytes) {
                encoder.copy_texture_to_buffer(
                    wgpu::TexelCopyTextureInfo {
                        texture,
                        mip_level: 0,
                        origin: wgpu::Origin3d::ZERO,
                        aspect: wgpu::TextureAspect::All,
                    },
                    wgpu::TexelCopyBufferInfo {
                        buffer,
                        layout: wgpu::TexelCopyBufferLayout {
                            offset: 0,
                            bytes_per_row: Some(*rb),
                            rows_per_image: Some(s),
                        },
                    },
                    wgpu::Extent3d {
                        width: 4 * s,
                        height: s,
                        depth_or_array_layers: 1,
                    },
                );
            }
            gpu.queue.submit([encoder.finish()]);
        })?;
        let mut planes: Vec<Vec<u8>> = Vec::with_capacity(4);
        for ((buffer, rb), bpp) in readback.iter().zip(&row_bytes).zip(bytes_per_px) {
            planes.push(read_rows(
                gpu,
                buffer,
                *rb as usize,
                (4 * s * bpp) as usize,
                s as usize,
            )?);
        }
        let n = (4 * s * s) as usize;
        let f32s = |bytes: &[u8]| -> Vec<f32> { bytemuck::pod_collect_to_vec(bytes) };
        let depth = f32s(&planes[1]);
        let normal_h: Vec<u16> = bytemuck::pod_collect_to_vec(&planes[2]);
        let oracle = f32s(&planes[3]);
        let instance: Vec<u32> = (0..n).map(|i| oracle[4 * i + 3].round() as u32).collect();
        Ok(View {
            size: s,
            color: (0..n)
                .map(|i| [planes[0][4 * i], planes[0][4 * i + 1], planes[0][4 * i + 2]])
                .collect(),
            normal: (0..n)
                .map(|i| {
                    std::array::from_fn(|c| half::f16::from_bits(normal_h[4 * i + c]).to_f32())
                })
                .collect(),
            surface: (0..n)
                .map(|i| [oracle[4 * i], oracle[4 * i + 1], oracle[4 * i + 2]])
                .collect(),
            semantic: instance
                .iter()
                .map(|&k| class_of(&mesh.classes, k))
                .collect(),
            instance,
            depth,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::with_backend_hint;

    #[test]
    fn a_gl_failure_names_the_vulkan_package() {
        let raw = "Color state [1] is invalid: Format R32Float is not renderable";
        let gl = with_backend_hint(wgpu::Backend::Gl, "llvmpipe", raw);
        assert!(gl.starts_with(raw), "{gl}");
        assert!(gl.contains("llvmpipe on OpenGL"), "{gl}");
        assert!(gl.contains("apt-get install mesa-vulkan-drivers"), "{gl}");
        // Other backends keep wgpu's message as it is.
        assert_eq!(
            with_backend_hint(wgpu::Backend::Vulkan, "llvmpipe", raw),
            raw
        );
    }
}
