//! The arena's map as plain data: ground relief, trees, far walls.
//!
//! The physics builds its colliders from a [`SceneLayout`] and the renderer draws the same
//! layout, so what the agent sees is what it bumps into.

use glam::{Vec2, Vec3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

/// Parameters of the generated map.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneConfig {
    /// Seed of the map itself (not of the trials), so every run has the same map unless asked.
    /// Default 0.
    pub seed: u64,
    /// Number of trees. Default 160.
    pub tree_count: usize,
    /// Trees stand within this distance of the origin. Default 80.
    pub tree_radius: f32,
    /// Minimum distance between two trunks. Default 2.5.
    pub tree_spacing: f32,
    /// No tree stands in this rectangle (min x, min z): the start and every target lie inside.
    /// Default (-3, -5).
    pub clearing_min: Vec2,
    /// Upper corner (max x, max z) of the clearing. Default (9, 5).
    pub clearing_max: Vec2,
    /// Peak height of the hills. Default 1.5.
    pub relief_amplitude: f32,
    /// The ground is flat within this distance of the origin. Default 15.
    pub relief_flat_radius: f32,
    /// The hills reach full height beyond this distance. Default 45.
    pub relief_full_radius: f32,
    /// West and east walls (x). Default (-1465, 1459), the build's (`main.unity`: the
    /// `walls` object's four cubes, 3200 x 2000 x 1, world x and z from their transforms).
    pub wall_x: Vec2,
    /// South and north walls (z). Default (-1469, 1473), the build's.
    pub wall_z: Vec2,
    /// Thickness of each wall. Default 10.
    pub wall_thickness: f32,
    /// Height of each wall above the ground. Default 699.2, the build's (its walls span
    /// y = -1300.8 to 699.2): at 1,460 units they reach above the top of the view.
    pub wall_height: f32,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            tree_count: 160,
            tree_radius: 80.0,
            tree_spacing: 2.5,
            clearing_min: Vec2::new(-3.0, -5.0),
            clearing_max: Vec2::new(9.0, 5.0),
            relief_amplitude: 1.5,
            relief_flat_radius: 15.0,
            relief_full_radius: 45.0,
            wall_x: Vec2::new(-1465.0, 1459.0),
            wall_z: Vec2::new(-1469.0, 1473.0),
            wall_thickness: 10.0,
            wall_height: 699.2,
        }
    }
}

/// Number of sine waves summed into the relief.
pub const RELIEF_WAVES: usize = 6;

/// Gentle hills: a sum of plane waves, faded to flat ground around the origin.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Relief {
    /// Per wave: direction times angular frequency (x, z).
    pub wave_vectors: [Vec2; RELIEF_WAVES],
    /// Per wave: phase in radians.
    pub phases: [f32; RELIEF_WAVES],
    /// Per wave: amplitude (they sum to the configured peak height).
    pub amplitudes: [f32; RELIEF_WAVES],
    /// Flat within this radius.
    pub flat_radius: f32,
    /// Full height beyond this radius.
    pub full_radius: f32,
}

impl Relief {
    /// Ground height at (x, z).
    pub fn height_at(&self, x: f32, z: f32) -> f32 {
        let p = Vec2::new(x, z);
        let fade = self.fade_at(p);
        if fade == 0.0 {
            return 0.0;
        }
        let mut h = 0.0;
        for i in 0..RELIEF_WAVES {
            // (sin + 1) / 2 keeps hills above the clearing's level: no pits at the edge.
            h += self.amplitudes[i]
                * 0.5
                * ((self.wave_vectors[i].dot(p) + self.phases[i]).sin() + 1.0);
        }
        h * fade
    }

    /// Share of the waves' height at `p`: 0 within the flat radius, 1 beyond the full one.
    pub fn fade_at(&self, p: Vec2) -> f32 {
        smoothstep(self.flat_radius, self.full_radius, p.length())
    }
}

fn smoothstep(edge0: f32, edge1: f32, x: f32) -> f32 {
    let t = ((x - edge0) / (edge1 - edge0).max(f32::EPSILON)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// One tree: a trunk that blocks the agent and a conical crown above it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tree {
    /// Centre of the trunk's base, on the ground.
    pub base: Vec3,
    /// Trunk radius.
    pub trunk_radius: f32,
    /// Trunk height (the crown starts at 60% of it).
    pub trunk_height: f32,
    /// Radius of the crown's base.
    pub crown_radius: f32,
    /// Height of the crown cone.
    pub crown_height: f32,
}

/// One far wall, an axis-aligned box.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Wall {
    /// Centre of the box.
    pub centre: Vec3,
    /// Half extents of the box.
    pub half_extents: Vec3,
}

/// The whole map, plain data for physics and renderer alike.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneLayout {
    /// The ground's height field.
    pub relief: Relief,
    /// Every tree.
    pub trees: Vec<Tree>,
    /// West, east, south, north.
    pub walls: [Wall; 4],
}

impl SceneLayout {
    /// Generates the map of `config` with its seed offset by `seed_offset` (0 for the shared map).
    pub fn generate(config: &SceneConfig, seed_offset: u64) -> SceneLayout {
        let mut rng = Pcg64Mcg::seed_from_u64(config.seed.wrapping_add(seed_offset));
        let mut wave_vectors = [Vec2::ZERO; RELIEF_WAVES];
        let mut phases = [0.0; RELIEF_WAVES];
        let mut amplitudes = [0.0; RELIEF_WAVES];
        let mut total = 0.0;
        for i in 0..RELIEF_WAVES {
            let angle = rng.random_range(0.0..std::f32::consts::TAU);
            // Wavelengths of 30 to 120 units: rolling hills, never bumps.
            let wavelength = rng.random_range(30.0..120.0f32);
            wave_vectors[i] = Vec2::from_angle(angle) * (std::f32::consts::TAU / wavelength);
            phases[i] = rng.random_range(0.0..std::f32::consts::TAU);
            amplitudes[i] = rng.random_range(0.5..1.0f32);
            total += amplitudes[i];
        }
        for a in &mut amplitudes {
            *a *= config.relief_amplitude / total;
        }
        let relief = Relief {
            wave_vectors,
            phases,
            amplitudes,
            flat_radius: config.relief_flat_radius,
            full_radius: config.relief_full_radius,
        };

        let mut trees: Vec<Tree> = Vec::with_capacity(config.tree_count);
        let mut attempts = 0;
        while trees.len() < config.tree_count && attempts < config.tree_count * 200 {
            attempts += 1;
            // Uniform over the disc.
            let r = config.tree_radius * rng.random::<f32>().sqrt();
            let p = Vec2::from_angle(rng.random_range(0.0..std::f32::consts::TAU)) * r;
            let in_clearing =
                p.cmpge(config.clearing_min).all() && p.cmple(config.clearing_max).all();
            let crowded = trees
                .iter()
                .any(|t| Vec2::new(t.base.x, t.base.z).distance(p) < config.tree_spacing);
            if in_clearing || crowded {
                continue;
            }
            let trunk_radius = rng.random_range(0.15..0.35);
            trees.push(Tree {
                base: Vec3::new(p.x, relief.height_at(p.x, p.y), p.y),
                trunk_radius,
                trunk_height: rng.random_range(2.5..4.5),
                crown_radius: rng.random_range(1.0..2.2),
                crown_height: rng.random_range(2.5..5.0),
            });
        }

        let t = config.wall_thickness * 0.5;
        let h = config.wall_height * 0.5;
        let (x0, x1) = (config.wall_x.x, config.wall_x.y);
        let (z0, z1) = (config.wall_z.x, config.wall_z.y);
        let (cx, cz) = ((x0 + x1) * 0.5, (z0 + z1) * 0.5);
        let (hx, hz) = ((x1 - x0) * 0.5 + 2.0 * t, (z1 - z0) * 0.5 + 2.0 * t);
        // Each wall's inner face lies on the configured line.
        let walls = [
            Wall {
                centre: Vec3::new(x0 - t, h, cz),
                half_extents: Vec3::new(t, h, hz),
            },
            Wall {
                centre: Vec3::new(x1 + t, h, cz),
                half_extents: Vec3::new(t, h, hz),
            },
            Wall {
                centre: Vec3::new(cx, h, z0 - t),
                half_extents: Vec3::new(hx, h, t),
            },
            Wall {
                centre: Vec3::new(cx, h, z1 + t),
                half_extents: Vec3::new(hx, h, t),
            },
        ];
        SceneLayout {
            relief,
            trees,
            walls,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_map_other_seed_other_map() {
        let config = SceneConfig::default();
        let a = SceneLayout::generate(&config, 0);
        assert_eq!(a, SceneLayout::generate(&config, 0));
        assert_ne!(a.trees, SceneLayout::generate(&config, 1).trees);
        assert_eq!(a.trees.len(), config.tree_count);
    }

    #[test]
    fn clearing_is_flat_and_treeless_hills_are_gentle() {
        let config = SceneConfig::default();
        let map = SceneLayout::generate(&config, 0);
        for t in &map.trees {
            let p = Vec2::new(t.base.x, t.base.z);
            assert!(!(p.cmpge(config.clearing_min).all() && p.cmple(config.clearing_max).all()));
            assert!((t.base.y - map.relief.height_at(p.x, p.y)).abs() < 1e-5);
        }
        assert_eq!(map.relief.height_at(0.0, 0.0), 0.0);
        assert_eq!(map.relief.height_at(5.0, 2.5), 0.0);
        let mut peak: f32 = 0.0;
        for i in 0..200 {
            let h = map.relief.height_at(60.0 + i as f32, -40.0);
            assert!((0.0..=config.relief_amplitude + 1e-4).contains(&h));
            peak = peak.max(h);
        }
        assert!(peak > 0.1, "the hills are missing");
    }
}
