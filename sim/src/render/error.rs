//! Why a renderer could not start or a frame could not be made.

use thiserror::Error;

use super::gpu::BackendChoice;

/// Why rendering could not start or a frame could not be made.
#[derive(Debug, Error)]
pub enum RenderError {
    /// No adapter offers the asked-for backend.
    #[error(
        "no graphics adapter found for backend {backend:?}: install a Vulkan driver \
         (`apt-get install -y mesa-vulkan-drivers libvulkan1`, lavapipe runs on any CPU) or \
         the GL one (`apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri`), or pick \
         another `--backend`"
    )]
    NoAdapter {
        /// The backend choice that found nothing.
        backend: BackendChoice,
    },
    /// The adapter refused to open a device.
    #[error("adapter {adapter} refused a device: {reason}")]
    Device {
        /// Adapter name.
        adapter: String,
        /// wgpu's message.
        reason: String,
    },
    /// The frame buffer handed in does not fit the batch.
    #[error("frame buffer holds {got} bytes, expected {expected} (arenas x height x width)")]
    FrameBuffer {
        /// Its length.
        got: usize,
        /// Arenas times frame bytes.
        expected: usize,
    },
    /// The batch has another arena count than the renderer was built for.
    #[error("batch has {got} arenas, the renderer was built for {expected}")]
    ArenaCount {
        /// Arenas in the batch.
        got: usize,
        /// Arenas the renderer holds buffers for.
        expected: usize,
    },
    /// `shaders/render.wgsl` or its pipelines failed validation on this adapter.
    #[error("the render shader failed validation: {0}")]
    Shader(String),
    /// Reading the frames back failed.
    #[error("reading frames back failed: {0}")]
    Readback(String),
    /// A render setting is out of range (`RenderConfig::check`).
    #[error("render settings: {0}")]
    Settings(#[from] super::LookFileError),
    /// The renderer's threads could not start.
    #[error("could not start the renderer's threads: {0}")]
    Threads(String),
    /// A second renderer was asked to share a first one of another kind.
    #[error("a {wanted} renderer cannot share the device of a {first} renderer")]
    Mismatch {
        /// The renderer asked for.
        wanted: &'static str,
        /// The one it was to share with.
        first: &'static str,
    },
}
