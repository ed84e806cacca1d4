//! The wgpu device, set up once: adapter choice, device, queue.

use serde::Serialize;
use wgpu::{Adapter, AdapterInfo, Backends, DeviceType};

use crate::render::RenderError;

/// Gives Mesa a private `XDG_RUNTIME_DIR` where none is set: its Vulkan device-select layer
/// (`VK_LAYER_MESA_device_select`) calls `wl_display_connect` on every adapter enumeration,
/// and on a headless box without the variable libwayland prints "error: XDG_RUNTIME_DIR is
/// invalid or not set" each time, which reads as a failure. With an empty directory the
/// connect fails silently.
///
/// It sets an environment variable, so it runs once, before this process's first Vulkan call
/// (every instance is made through [`instance`], which calls it). Binaries also call it first
/// thing in `main`, before any other thread runs; test binaries rely on the call in
/// [`instance`], made before any thread of theirs enters Mesa.
pub fn quiet_headless_mesa() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
            let dir = std::env::temp_dir().join("forage-xdg");
            if std::fs::create_dir_all(&dir).is_ok() {
                std::env::set_var("XDG_RUNTIME_DIR", &dir);
            }
        }
    });
}

/// Which graphics API to render through.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum BackendChoice {
    /// A discrete or integrated GPU if there is one, else the CPU adapter (lavapipe/llvmpipe).
    #[default]
    Auto,
    /// Vulkan only (lavapipe on a machine without a GPU).
    Vulkan,
    /// OpenGL ES through EGL only (llvmpipe on a machine without a GPU).
    Gl,
}

impl BackendChoice {
    fn backends(self) -> Backends {
        match self {
            BackendChoice::Auto => Backends::VULKAN | Backends::GL,
            BackendChoice::Vulkan => Backends::VULKAN,
            BackendChoice::Gl => Backends::GL,
        }
    }
}

/// What `forage-sim info` prints of one adapter.
#[derive(Clone, Debug, Serialize)]
pub struct AdapterSummary {
    /// The adapter's name (`llvmpipe (LLVM 15.0.6, 256 bits)`, `NVIDIA H100`).
    pub name: String,
    /// `Vulkan` or `Gl`.
    pub backend: String,
    /// `DiscreteGpu`, `IntegratedGpu`, `Cpu`…
    pub device_type: String,
    /// Driver name and version.
    pub driver: String,
}

impl From<&AdapterInfo> for AdapterSummary {
    fn from(info: &AdapterInfo) -> Self {
        AdapterSummary {
            name: info.name.clone(),
            backend: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver: format!("{} {}", info.driver, info.driver_info)
                .trim()
                .to_string(),
        }
    }
}

/// Preference of `Auto`: real GPUs first, the CPU rasteriser last; Vulkan before GL.
fn rank(info: &AdapterInfo) -> (u8, u8) {
    let kind = match info.device_type {
        DeviceType::DiscreteGpu => 0,
        DeviceType::IntegratedGpu => 1,
        DeviceType::VirtualGpu => 2,
        DeviceType::Cpu => 3,
        DeviceType::Other => 4,
    };
    let api = u8::from(info.backend != wgpu::Backend::Vulkan);
    (kind, api)
}

fn instance(choice: BackendChoice) -> wgpu::Instance {
    quiet_headless_mesa();
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = choice.backends();
    wgpu::Instance::new(desc)
}

/// Every adapter the backends of `choice` offer, best first.
pub fn list_adapters(choice: BackendChoice) -> Vec<AdapterInfo> {
    let instance = instance(choice);
    let mut infos: Vec<AdapterInfo> =
        pollster::block_on(instance.enumerate_adapters(choice.backends()))
            .iter()
            .map(Adapter::get_info)
            .collect();
    infos.sort_by_key(rank);
    infos
}

/// Instance, adapter, device and queue: made once, used by every pass (and shared, by
/// cloning, between renderers of one process).
#[derive(Clone)]
pub struct GpuContext {
    /// The chosen adapter's description.
    pub info: AdapterInfo,
    /// Whether storage buffers can be mapped for reading directly (CPU adapters), which saves
    /// a copy into a staging buffer.
    pub mappable_storage: bool,
    /// The device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
}

impl GpuContext {
    /// Opens the best adapter of `choice` (see [`BackendChoice`]).
    pub fn new(choice: BackendChoice) -> Result<GpuContext, RenderError> {
        let instance = instance(choice);
        let mut adapters = pollster::block_on(instance.enumerate_adapters(choice.backends()));
        adapters.sort_by_key(|a| rank(&a.get_info()));
        let adapter = adapters
            .into_iter()
            .next()
            .ok_or(RenderError::NoAdapter { backend: choice })?;
        let info = adapter.get_info();
        // Mapping the storage buffer itself only pays where "GPU" memory is host memory.
        let mappable_storage = info.device_type == DeviceType::Cpu
            && adapter
                .features()
                .contains(wgpu::Features::MAPPABLE_PRIMARY_BUFFERS);
        let required_features = if mappable_storage {
            wgpu::Features::MAPPABLE_PRIMARY_BUFFERS
        } else {
            wgpu::Features::empty()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("forage-render"),
            required_features,
            required_limits: adapter.limits(),
            ..Default::default()
        }))
        .map_err(|e| RenderError::Device {
            adapter: info.name.clone(),
            reason: e.to_string(),
        })?;
        Ok(GpuContext {
            info,
            mappable_storage,
            device,
            queue,
        })
    }
}
