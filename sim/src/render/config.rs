//! What a renderer is asked to draw, and on what: the settings both backends read.

use glam::Vec3;
use serde::{Deserialize, Serialize};

use super::gpu::BackendChoice;

/// Which renderer draws the frames.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RendererChoice {
    /// `wgpu` on a discrete or integrated GPU, `cpu` otherwise (see [`super::resolve`]).
    #[default]
    Auto,
    /// The native CPU renderer: columns and rows filled by Rust code, arenas over a thread pool.
    Cpu,
    /// The wgpu compute pass, on whatever adapter `--backend` picks (a GPU, or Mesa's CPU
    /// rasteriser for parity checks).
    Wgpu,
}

impl RendererChoice {
    /// The name the command line takes (`auto`, `cpu`, `wgpu`).
    pub fn name(self) -> &'static str {
        match self {
            RendererChoice::Auto => "auto",
            RendererChoice::Cpu => "cpu",
            RendererChoice::Wgpu => "wgpu",
        }
    }
}

/// The fog perturbation (condition 1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FogConfig {
    /// Centre of the fog box. Default (4, 1.5, 0).
    pub centre: Vec3,
    /// Half extents of the box. Default (7.5, 2, 15): 15 x 4 x 30 units.
    pub half_extents: Vec3,
    /// Extinction per unit of path at strength 1. Default 0.35.
    pub density: f32,
}

impl Default for FogConfig {
    fn default() -> Self {
        Self {
            centre: Vec3::new(4.0, 1.5, 0.0),
            half_extents: Vec3::new(7.5, 2.0, 15.0),
            density: 0.35,
        }
    }
}

/// How strong each perturbation is: 1 is the evaluation's look, 0 removes it (training-time
/// domain randomisation varies these).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PerturbationStrength {
    /// Scales the fog's density. Default 1.
    pub fog: f32,
    /// Share of the 10 blobs drawn. Default 1.
    pub clutter: f32,
    /// Blend towards the noise-modulated frame. Default 1.
    pub contrast: f32,
    /// Scales the dot density. Default 1.
    pub rdk: f32,
}

impl Default for PerturbationStrength {
    fn default() -> Self {
        Self {
            fog: 1.0,
            clutter: 1.0,
            contrast: 1.0,
            rdk: 1.0,
        }
    }
}

/// Renderer settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RenderConfig {
    /// Which renderer. Default `Auto`.
    #[serde(skip)]
    pub renderer: RendererChoice,
    /// Adapter choice of the wgpu renderer. Default `Auto`.
    #[serde(skip)]
    pub backend: BackendChoice,
    /// Most trees one arena's rays test, nearest first. Default 48.
    pub max_visible_trees: usize,
    /// Trees farther than this are not drawn. Default 250.
    pub tree_view_distance: f32,
    /// Direction towards the sun. Default (-0.4, 0.8, 0.3), normalised.
    pub sun_direction: Vec3,
    /// Sun intensity. Default 0.8.
    pub sun_intensity: f32,
    /// Ambient light. Default 0.45.
    pub ambient: f32,
    /// The fog box. Default [`FogConfig::default`].
    pub fog: FogConfig,
    /// Perturbation strengths. Default all 1.
    pub strength: PerturbationStrength,
    /// Share of RDK dots that move coherently. Default 0.5.
    pub rdk_coherence: f32,
    /// Share of RDK lattice cells holding a dot at strength 1. Default 0.15.
    pub rdk_density: f32,
    /// The renderer's thread budget: the CPU renderer draws its arenas on this many threads;
    /// the wgpu one builds every arena's columns and ground on them before a pass (the pass
    /// waits on them, so they never compete with the rasteriser's). 0 also means every core.
    /// Default: every core.
    #[serde(alias = "prepare_threads")]
    pub threads: usize,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            renderer: RendererChoice::Auto,
            backend: BackendChoice::Auto,
            max_visible_trees: 48,
            tree_view_distance: 250.0,
            sun_direction: Vec3::new(-0.4, 0.8, 0.3).normalize(),
            sun_intensity: 0.8,
            ambient: 0.45,
            fog: FogConfig::default(),
            strength: PerturbationStrength::default(),
            rdk_coherence: 0.5,
            rdk_density: 0.15,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        }
    }
}
