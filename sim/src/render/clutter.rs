//! Where the clutter perturbation's blobs float (condition 2): placed on the CPU once per
//! frame, drawn by either backend (`clutter_hit` in `shaders/render.wgsl`, `cpu::perturb`).

use glam::Vec3;

/// Blobs of the clutter perturbation per arena (`CLUTTER_BLOBS` in the shader).
pub const CLUTTER_BLOBS: usize = 10;

/// Places the clutter blobs of an arena's trial: spread between the trial's start and its
/// target, up to 0.8 aside and 0.15 to 0.95 high, radius 0.05 to 0.15, fixed for the trial
/// (drawn from the arena's seed and trial count) and bobbing 5 cm at 1.3 rad/s. `strength`
/// is the share of the blobs drawn; a blob not drawn has radius 0.
pub fn place(arena: &crate::Arena, start: Vec3, seconds: f32, strength: f32, out: &mut [[f32; 4]]) {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_pcg::Pcg32::seed_from_u64(
        arena.seed() ^ arena.trials().wrapping_mul(0x9e37_79b9_7f4a_7c15),
    );
    let span = arena.target() - start;
    let across = Vec3::new(-span.z, 0.0, span.x).normalize_or(Vec3::Z);
    let drawn = (out.len() as f32 * strength.clamp(0.0, 1.0)).round() as usize;
    for (i, blob) in out.iter_mut().enumerate() {
        let (u, side, lift, radius, phase): (f32, f32, f32, f32, f32) = (
            rng.random(),
            rng.random(),
            rng.random(),
            rng.random(),
            rng.random(),
        );
        let centre = start
            + span * (0.15 + 0.7 * u)
            + across * ((side - 0.5) * 1.6)
            + Vec3::Y
                * (0.15 + 0.8 * lift - start.y
                    + 0.05 * (seconds * 1.3 + phase * std::f32::consts::TAU).sin());
        let radius = if i < drawn { 0.05 + 0.1 * radius } else { 0.0 };
        *blob = [centre.x, centre.y, centre.z, radius];
    }
}
