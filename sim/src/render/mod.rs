//! The batched observation renderer: every arena's frame, drawn by one of two backends from
//! one scene description.
//!
//! - `cpu/`: a native renderer that fills each frame by columns and rows straight into the
//!   caller's buffer (the loaned shared-memory sample), arenas spread over a thread pool.
//! - `gpu/`: a wgpu compute pass (`shaders/render.wgsl`), for real GPUs, and Mesa's CPU
//!   rasteriser for parity checks.
//!
//! Both start from the same preparation on the CPU (`prepare.rs`): trees culled and cut into
//! per-column spans (`columns.rs`), the relief marched per column (`terrain.rs`), the clutter
//! blobs placed (`clutter.rs`), and the per-arena and per-scene uniforms. The camera never
//! pitches or rolls, which is what makes columns the natural unit of both.
//!
//! [`Renderer`] is the one API; [`RendererChoice::Auto`] picks wgpu on a discrete or
//! integrated GPU and the CPU renderer otherwise ([`resolve`]).

mod clutter;
mod columns;
mod config;
mod cpu;
mod error;
mod gpu;
mod grass;
mod look_file;
mod math;
mod prepare;
mod terrain;

use serde::Serialize;

use crate::ArenaBatch;

pub use config::{
    ContrastConfig, DistanceFog, FogConfig, PerturbationLook, PerturbationProfile,
    PerturbationStrength, RdkConfig, RenderConfig, RendererChoice, TargetMaterial,
};
pub use error::RenderError;
pub use gpu::{list_adapters, quiet_headless_mesa, AdapterSummary, BackendChoice, GpuContext};
pub use look_file::LookFileError;

/// The renderer `auto` resolves to, and why.
#[derive(Clone, Debug, Serialize)]
pub struct Resolved {
    /// `cpu` or `wgpu`.
    pub renderer: RendererChoice,
    /// Why (the adapter found, or that there is none).
    pub reason: String,
}

/// Which renderer `choice` means on this machine: `cpu` and `wgpu` mean themselves; `auto`
/// takes wgpu when the best adapter of `backend` is a discrete or integrated GPU, and the CPU
/// renderer otherwise (no adapter, or only a CPU rasteriser such as lavapipe, which draws the
/// same frames several times slower).
pub fn resolve(choice: RendererChoice, backend: BackendChoice) -> Resolved {
    match choice {
        RendererChoice::Cpu => Resolved {
            renderer: RendererChoice::Cpu,
            reason: "asked for".into(),
        },
        RendererChoice::Wgpu => Resolved {
            renderer: RendererChoice::Wgpu,
            reason: "asked for".into(),
        },
        RendererChoice::Auto => {
            let best = list_adapters(backend).into_iter().next();
            match best {
                Some(info)
                    if matches!(
                        info.device_type,
                        wgpu::DeviceType::DiscreteGpu | wgpu::DeviceType::IntegratedGpu
                    ) =>
                {
                    Resolved {
                        renderer: RendererChoice::Wgpu,
                        reason: format!("{:?} adapter {}", info.device_type, info.name),
                    }
                }
                Some(info) => Resolved {
                    renderer: RendererChoice::Cpu,
                    reason: format!(
                        "no GPU: the best adapter is {} ({:?}), slower than the CPU renderer",
                        info.name, info.device_type
                    ),
                },
                None => Resolved {
                    renderer: RendererChoice::Cpu,
                    reason: "no graphics adapter".into(),
                },
            }
        }
    }
}

/// What a renderer draws on, for logs and benchmark lines.
#[derive(Clone, Debug, Serialize)]
pub struct RendererInfo {
    /// `cpu` or `wgpu`.
    pub renderer: &'static str,
    /// `native` for the CPU renderer; `Vulkan` or `Gl` for wgpu.
    pub backend: String,
    /// The adapter's name, or the CPU renderer's description (threads and SIMD level).
    pub adapter: String,
}

enum Backend {
    Cpu(Box<cpu::CpuRenderer>),
    Wgpu(Box<gpu::WgpuRenderer>),
}

/// Renders the observation of every arena of a batch.
pub struct Renderer {
    backend: Backend,
    info: RendererInfo,
    arena_count: usize,
    frame_bytes: usize,
}

impl Renderer {
    /// Makes the renderer `config.renderer` resolves to ([`resolve`]), for the maps and arena
    /// count of `batch`.
    pub fn new(config: RenderConfig, batch: &ArenaBatch) -> Result<Renderer, RenderError> {
        config.check()?;
        match resolve(config.renderer, config.backend).renderer {
            RendererChoice::Wgpu => Ok(Renderer::wgpu(gpu::WgpuRenderer::new(&config, batch)?)),
            _ => Renderer::cpu(&config, batch),
        }
    }

    /// A second renderer like `self` (the same kind; for wgpu, the same device), for another
    /// batch: split mode renders its parts with one renderer each. `config.renderer` must
    /// resolve to the kind of `self`, or be `auto`.
    pub fn beside(
        &self,
        config: RenderConfig,
        batch: &ArenaBatch,
    ) -> Result<Renderer, RenderError> {
        let wanted = match config.renderer {
            RendererChoice::Auto => self.info.renderer,
            other => other.name(),
        };
        match &self.backend {
            Backend::Wgpu(first) if wanted == "wgpu" => Ok(Renderer::wgpu(
                gpu::WgpuRenderer::with_context(first.context().clone(), &config, batch)?,
            )),
            Backend::Cpu(_) if wanted == "cpu" => Renderer::cpu(&config, batch),
            _ => Err(RenderError::Mismatch {
                wanted,
                first: self.info.renderer,
            }),
        }
    }

    fn cpu(config: &RenderConfig, batch: &ArenaBatch) -> Result<Renderer, RenderError> {
        let r = cpu::CpuRenderer::new(config, batch)?;
        Ok(Renderer {
            info: RendererInfo {
                renderer: "cpu",
                backend: "native".into(),
                adapter: r.describe(),
            },
            arena_count: batch.len(),
            frame_bytes: r.frame_bytes(),
            backend: Backend::Cpu(Box::new(r)),
        })
    }

    fn wgpu(r: gpu::WgpuRenderer) -> Renderer {
        let adapter = r.adapter();
        Renderer {
            info: RendererInfo {
                renderer: "wgpu",
                backend: format!("{:?}", adapter.backend),
                adapter: adapter.name.clone(),
            },
            arena_count: r.arena_count(),
            frame_bytes: r.frame_bytes(),
            backend: Backend::Wgpu(Box::new(r)),
        }
    }

    /// What this renderer draws on.
    pub fn info(&self) -> &RendererInfo {
        &self.info
    }

    /// Bytes of one frame (height x width).
    pub fn frame_bytes(&self) -> usize {
        self.frame_bytes
    }

    /// For the CPU renderer, how many threads drew the frames of the last
    /// [`Renderer::render`]; `None` for wgpu.
    pub fn threads_used(&self) -> Option<usize> {
        match &self.backend {
            Backend::Cpu(r) => Some(r.threads_used()),
            Backend::Wgpu(_) => None,
        }
    }

    /// Renders every arena's current view into `frames` (arena-major, row-major, one byte a
    /// pixel, `arenas x height x width` bytes).
    pub fn render(&mut self, batch: &ArenaBatch, frames: &mut [u8]) -> Result<(), RenderError> {
        self.check(batch.len(), frames.len())?;
        match &mut self.backend {
            Backend::Cpu(r) => {
                r.render(batch, frames);
                Ok(())
            }
            Backend::Wgpu(r) => r.render(batch, frames),
        }
    }

    /// The floor cost of this machine: the same output path, a constant frame (for wgpu the
    /// dispatch and readback; for the CPU renderer a fill of the buffer).
    pub fn render_empty(&mut self, frames: &mut [u8]) -> Result<(), RenderError> {
        self.check(self.arena_count, frames.len())?;
        match &mut self.backend {
            Backend::Cpu(r) => {
                r.render_empty(frames);
                Ok(())
            }
            Backend::Wgpu(r) => r.render_empty(frames),
        }
    }

    fn check(&self, arenas: usize, bytes: usize) -> Result<(), RenderError> {
        if arenas != self.arena_count {
            return Err(RenderError::ArenaCount {
                got: arenas,
                expected: self.arena_count,
            });
        }
        let expected = self.arena_count * self.frame_bytes;
        if bytes != expected {
            return Err(RenderError::FrameBuffer {
                got: bytes,
                expected,
            });
        }
        Ok(())
    }
}
