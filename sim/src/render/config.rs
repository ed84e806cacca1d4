//! What a renderer is asked to draw, and on what: the settings both backends read.

use glam::Vec3;
use serde::{Deserialize, Serialize};

use super::gpu::BackendChoice;

/// Which renderer draws the frames.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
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

/// Which look the four perturbations have: a named set of [`PerturbationLook`]s, so that
/// results under either can be reproduced.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum PerturbationProfile {
    /// Calibrated to what is known of the competition's build (see [`PerturbationLook`]).
    #[default]
    Calibrated,
    /// forage's first look, kept for reproducing earlier results: fog scatters towards white,
    /// contrast's modulation is the grass noise over [0, 1] (which inverts the image where it
    /// is under 0.5 and all but erases it near 0.5), redrawn 5 times a second in 6-pixel
    /// cells, with a flat grey ground plane left in view.
    Harsh,
}

impl PerturbationProfile {
    /// The name the command line takes.
    pub fn name(self) -> &'static str {
        match self {
            PerturbationProfile::Calibrated => "calibrated",
            PerturbationProfile::Harsh => "harsh",
        }
    }
}

/// The look of every perturbation: what each one's statistics are. `Default` is
/// [`PerturbationProfile::Calibrated`]; each field's doc gives its calibrated default, the
/// evidence for it (the competition's Unity project, `Assets/Scenes/main.unity`,
/// `task_control.cs`, `contrastmod.shader`; the organisers' summaries; the mice's success
/// rates) and the harsh profile's value where it differs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PerturbationLook {
    /// Fog (condition 1). Default [`FogConfig::default`].
    pub fog: FogConfig,
    /// Contrast reduction (condition 4). Default [`ContrastConfig::default`].
    pub contrast: ContrastConfig,
    /// Random-dot kinematogram (condition 5). Default [`RdkConfig::default`].
    pub rdk: RdkConfig,
}

impl PerturbationLook {
    /// The look a profile names.
    pub fn of(profile: PerturbationProfile) -> PerturbationLook {
        match profile {
            PerturbationProfile::Calibrated => PerturbationLook {
                fog: FogConfig::default(),
                contrast: ContrastConfig::default(),
                rdk: RdkConfig::default(),
            },
            PerturbationProfile::Harsh => PerturbationLook {
                fog: FogConfig {
                    grey: 0.96,
                    ..FogConfig::default()
                },
                contrast: ContrastConfig {
                    mod_low: 0.0,
                    mod_high: 1.0,
                    cell_px: [6.0, 6.0],
                    frames_per_second: 5.0,
                    keep_ground: true,
                },
                rdk: RdkConfig::default(),
            },
        }
    }
}

impl Default for PerturbationLook {
    fn default() -> Self {
        PerturbationLook::of(PerturbationProfile::Calibrated)
    }
}

/// The fog perturbation (condition 1): a box of drifting puffs that scatter the light of
/// whatever lies behind them towards one grey. The build's `fog` particle system emits
/// billboards 2-3 units across from a 15 x 4 x 30 box at (4.07, 1.5, 0.05), 100 a second
/// living 10 s, drifting at 0.1-0.2 units/s, each at most ~0.33 opaque (alpha 0.588 at
/// mid-life times the texture's), in the legacy alpha-blended particle shader, whose
/// colour is the texture's grey, 128/255; the organisers sum it up as "global luminance
/// reduction".
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FogConfig {
    /// Centre of the fog box. Default (4, 1.5, 0).
    pub centre: Vec3,
    /// Half extents of the box. Default (7.5, 2, 15): 15 x 4 x 30 units.
    pub half_extents: Vec3,
    /// Extinction per unit of path at strength 1. Default 0.35.
    pub density: f32,
    /// The grey the fog scatters towards. Default 0.5, the particles' own grey (128/255),
    /// so fog darkens the bright sky and walls behind it, as "luminance reduction" says
    /// (harsh: 0.96, near white).
    pub grey: f32,
    /// Spatial frequency of the puffs, per unit (the noise texture's texels a unit).
    /// Default 1.6: puffs 2-3 units across, the particles' size.
    pub puff_frequency: f32,
    /// How fast the puffs drift along +z, in units a second. Default 0.5.
    pub drift: f32,
}

impl Default for FogConfig {
    fn default() -> Self {
        Self {
            centre: Vec3::new(4.0, 1.5, 0.0),
            half_extents: Vec3::new(7.5, 2.0, 15.0),
            density: 0.35,
            grey: 0.5,
            puff_frequency: 1.6,
            drift: 0.5,
        }
    }
}

/// The contrast perturbation (condition 4): the build's post-process
/// `out = (mod - 0.5) * image + 0.5` (`contrastmod.shader`), `mod` a 90-slice texture array
/// played at 30 slices a second of game time and tiled 15 x 15 over the screen. The texture
/// is not in the public files; the organisers call the condition "contrast reduction", mice
/// succeed in 76-100% of its trials (their best held-out condition) and the winner's agent,
/// trained without it, in at least 94%. `mod` in [0.5, 1] keeps 0-50% of the image's
/// contrast and never inverts it: the only reading that agrees with all of that. Here `mod`
/// is `mod_low + (mod_high - mod_low) * n`, `n` the smooth grass noise in [0, 1] (mostly
/// 0.3-0.7) looked up one texel a cell, at a fresh offset each slice.
///
/// The build also disables its Terrain components one frame after the post-process is
/// enabled (`task_control.cs`, case 4: the height map and the trees painted on it), so what
/// remains is the target and the four far walls (3200 x 2000 boxes that reach 1,300 units
/// below the ground and 700 above it, all in the distance fog's grey): with `keep_ground`
/// false the ground and trees are not drawn, and the target stands before a uniform grey.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContrastConfig {
    /// `mod` where the noise is 0. Default 0.5 (harsh: 0).
    pub mod_low: f32,
    /// `mod` where the noise is 1. Default 1.
    pub mod_high: f32,
    /// One noise texel's width and height in pixels. Default 155/15 x 86/15: the build's
    /// 15 x 15 tiling at 155 x 86 (harsh: 6 x 6).
    pub cell_px: [f32; 2],
    /// Noise slices a second of the arena's clock. Default 30, the build's `_FPS` (harsh: 5).
    pub frames_per_second: f32,
    /// Whether a flat ground plane (grey 0.5) stays in view. Default false, as the build
    /// disables its terrain (harsh: true).
    pub keep_ground: bool,
}

impl Default for ContrastConfig {
    fn default() -> Self {
        Self {
            mod_low: 0.5,
            mod_high: 1.0,
            cell_px: [155.0 / 15.0, 86.0 / 15.0],
            frames_per_second: 30.0,
            keep_ground: false,
        }
    }
}

/// The random-dot kinematogram (condition 5): black and white dots on a 3-pixel lattice
/// over the frame. The build's `RDKmask` particles (mid-grey, screen-locked, ~1,100 alive)
/// are only partly readable from the scene file; mice find the condition their hardest
/// (41-64% success), and this look keeps it hard. Both profiles share it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RdkConfig {
    /// Share of the lattice's cells whose dots drift right one cell a decision; the rest
    /// jump at random every decision. Default 0.5.
    pub coherence: f32,
    /// Share of cells holding a dot at strength 1. Default 0.15.
    pub density: f32,
}

impl Default for RdkConfig {
    fn default() -> Self {
        Self {
            coherence: 0.5,
            density: 0.15,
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

/// The scene's distance fog, in every condition: the build's `RenderSettings` (`main.unity`:
/// `m_Fog: 1`, linear, `m_LinearFogStart: 200`, `m_LinearFogEnd: 800`, colour (0.59, 0.93, 1);
/// no script changes it). A point at view depth z keeps `(end - z) / (end - start)` of its
/// own grey (clamped to [0, 1]) and takes the rest from `grey`; the sky is not fogged. The
/// far walls (1,460 units out, 700 high) are beyond `end`, so they are this grey, and they
/// hide the sky: the build's frames are a landscape fading into a uniform light grey.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DistanceFog {
    /// View depth where the fog begins. Default 200.
    pub start: f32,
    /// View depth where it hides everything. Default 800.
    pub end: f32,
    /// Its grey. Default 0.86: the fog colour's luminance (Rec. 709 weights), since the
    /// camera's colour grading (`Camera Profile.asset`: saturation -100) turns the frame grey.
    pub grey: f32,
}

impl Default for DistanceFog {
    fn default() -> Self {
        Self {
            start: 200.0,
            end: 800.0,
            grey: 0.86,
        }
    }
}

/// The target's material: the build's `targetnew.mat`, Unity's Standard shader with
/// `_Metallic: 1`, `_Color` grey 0.5, `_Glossiness: 0.388` and glossy reflections off. A
/// metal has no diffuse light: the target is the sky's constant reflection
/// (`unity_IndirectSpecColor`) through a Fresnel term, plus the sun's GGX highlight, both in
/// gamma space as the project renders. It is darker than the light grey behind it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TargetMaterial {
    /// Its colour, the reflectance facing the eye. Default 0.5.
    pub grey: f32,
    /// Its smoothness. Default 0.388.
    pub smoothness: f32,
    /// The grey of the reflected environment. Default 0.72: the luminance of the scene's
    /// `m_IndirectSpecularColor` (0.80, 0.71, 0.62).
    pub reflected: f32,
}

impl Default for TargetMaterial {
    fn default() -> Self {
        Self {
            grey: 0.5,
            smoothness: 0.388,
            reflected: 0.72,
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
    /// The scene's distance fog. Default [`DistanceFog::default`], the build's.
    pub distance_fog: DistanceFog,
    /// The target's material. Default [`TargetMaterial::default`], the build's.
    pub target: TargetMaterial,
    /// The perturbations' look. Default [`PerturbationProfile::Calibrated`]'s.
    pub perturbations: PerturbationLook,
    /// Perturbation strengths. Default all 1.
    pub strength: PerturbationStrength,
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
            distance_fog: DistanceFog::default(),
            target: TargetMaterial::default(),
            perturbations: PerturbationLook::default(),
            strength: PerturbationStrength::default(),
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        }
    }
}
