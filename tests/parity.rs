//! The CPU renderer against the wgpu one (on lavapipe in CI): the same scene description must
//! give the same frames, within bounds that real bugs break.
//!
//! Both perturbation profiles (calibrated, the default, and harsh) are compared.
//!
//! Per frame: the mean absolute difference (MAD, grey levels) and the share of pixels off by
//! more than `OFF` levels; for the conditions where the target can be found by difference
//! (normal and fog), the IoU of the two backends' target masks.
//!
//! Measured on lavapipe: the clean renderers differ by a MAD of at most 0.003, no pixel by more
//! than `OFF`, and the masks overlap with IoU 1.000. What each bound catches, measured by
//! breaking the CPU renderer once (the worst frame of the failing run):
//! - a missing tree (the nearest span of every column skipped in `cpu::frame::trees`): MAD 23.9
//!   and 13.7% of the pixels off, facing the trees;
//! - a horizon one row off (`frame::background` reading the next row's ray): MAD 0.63, 0.11%
//!   off (the MAD bound catches it; the loose bounds of a first draft, 1.0 and 1%, did not);
//! - fog in the wrong place (the box moved 2 units along x): MAD 26.3, 60% off;
//! - a perturbation leaking between arenas (fog drawn in every arena but clutter's): MAD up to
//!   137 in the normal, contrast and RDK frames;
//! - the target drawn 2 columns aside: IoU 0.82 at 3 units, MAD 2.3.

mod common;

use common::batch;
use forage_sim::render::{
    PerturbationLook, PerturbationProfile, RenderConfig, Renderer, RendererChoice,
};
use forage_sim::{ArenaBatch, BatchConfig, Condition, ConditionSchedule, CurriculumMode};

const W: usize = 155;
const H: usize = 86;
/// A pixel is "off" when the backends differ by more than this many grey levels.
const OFF: i32 = 12;
/// Bounds over every frame: mean absolute difference, share of pixels off.
const MAX_MAD: f64 = 0.1;
const MAX_OFF_SHARE: f64 = 0.001;
/// Least IoU of the two backends' target masks.
const MIN_IOU: f64 = 0.98;

/// The poses, one arena each: (name, x, z, yaw; `None`: face the target).
const POSES: [(&str, f32, f32, Option<f32>); 6] = [
    ("near target", 3.4, 0.0, None),
    ("far target", 0.0, 0.0, None),
    ("facing trees", 0.0, 0.0, Some(2.0)),
    ("facing away", 0.0, 0.0, Some(std::f32::consts::PI)),
    ("on a hill", 40.0, 25.0, Some(0.6)),
    ("among trees", 12.0, -9.0, Some(-2.2)),
];

fn posed(condition: Condition) -> ArenaBatch {
    let mut b = batch(BatchConfig {
        num_arenas: POSES.len(),
        seed: 11,
        curriculum: CurriculumMode::Evaluation { distance: 5.0 },
        conditions: ConditionSchedule::Fixed(condition),
        ..BatchConfig::default()
    });
    for (i, &(_, x, z, yaw)) in POSES.iter().enumerate() {
        let t = b.arenas()[i].target();
        let yaw = yaw.unwrap_or((t.z - z).atan2(t.x - x));
        b.place_agent(i, x, z, yaw);
    }
    b
}

fn render(b: &ArenaBatch, renderer: RendererChoice) -> Vec<u8> {
    render_as(b, renderer, PerturbationProfile::Calibrated)
}

fn render_as(b: &ArenaBatch, renderer: RendererChoice, profile: PerturbationProfile) -> Vec<u8> {
    let config = RenderConfig {
        renderer,
        perturbations: PerturbationLook::of(profile),
        ..RenderConfig::default()
    };
    let mut r = Renderer::new(config, b)
        .expect("a graphics adapter (apt-get install mesa-vulkan-drivers libvulkan1)");
    let mut frames = vec![0u8; b.len() * W * H];
    r.render(b, &mut frames).unwrap();
    frames
}

struct Diff {
    mad: f64,
    off_share: f64,
}

fn diff(a: &[u8], b: &[u8]) -> Diff {
    let d: Vec<i32> = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| (i32::from(x) - i32::from(y)).abs())
        .collect();
    Diff {
        mad: d.iter().map(|&x| f64::from(x)).sum::<f64>() / d.len() as f64,
        off_share: d.iter().filter(|&&x| x > OFF).count() as f64 / d.len() as f64,
    }
}

#[test]
fn cpu_and_wgpu_frames_agree_for_every_condition_and_pose() {
    let mut failures = Vec::new();
    let profiles = [PerturbationProfile::Calibrated, PerturbationProfile::Harsh];
    for (profile, condition) in profiles
        .into_iter()
        .flat_map(|p| Condition::ALL.map(|c| (p, c)))
    {
        let b = posed(condition);
        let (cpu, gpu) = (
            render_as(&b, RendererChoice::Cpu, profile),
            render_as(&b, RendererChoice::Wgpu, profile),
        );
        for (i, (pose, ..)) in POSES.iter().enumerate() {
            let f = i * W * H..(i + 1) * W * H;
            let d = diff(&cpu[f.clone()], &gpu[f]);
            eprintln!(
                "{:<10} {:<9} {pose:<13} MAD {:.3}, off {:.3}%",
                profile.name(),
                condition.name(),
                d.mad,
                100.0 * d.off_share
            );
            if d.mad > MAX_MAD || d.off_share > MAX_OFF_SHARE {
                failures.push(format!(
                    "{} {} / {pose}: MAD {:.3} (bound {MAX_MAD}), {:.2}% off by more than \
                     {OFF} (bound {:.2}%)",
                    profile.name(),
                    condition.name(),
                    d.mad,
                    100.0 * d.off_share,
                    100.0 * MAX_OFF_SHARE
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Two arenas of one batch posed alike, facing the first's target, whose targets lie far
/// apart: where their frames differ is the first one's target (as in `tests/render.rs`).
fn target_mask(condition: Condition, distance: f32, renderer: RendererChoice) -> Vec<bool> {
    let n = 16;
    let mut b = batch(BatchConfig {
        num_arenas: n,
        seed: 21,
        curriculum: CurriculumMode::Evaluation { distance },
        conditions: ConditionSchedule::Fixed(condition),
        ..BatchConfig::default()
    });
    let bearing =
        |b: &ArenaBatch, i: usize| b.arenas()[i].target().z.atan2(b.arenas()[i].target().x);
    let (a, other) = (0..n)
        .flat_map(|a| (0..n).map(move |o| (a, o)))
        .find(|&(a, o)| (bearing(&b, a) - bearing(&b, o)).abs() > 40f32.to_radians())
        .expect("targets spread widely enough");
    let yaw = bearing(&b, a);
    b.place_agent(a, 0.0, 0.0, yaw);
    b.place_agent(other, 0.0, 0.0, yaw);
    let frames = render(&b, renderer);
    let (fa, fo) = (
        &frames[a * W * H..][..W * H],
        &frames[other * W * H..][..W * H],
    );
    fa.iter().zip(fo).map(|(x, y)| x != y).collect()
}

#[test]
fn the_target_covers_the_same_pixels_on_both_backends() {
    for condition in [Condition::Normal, Condition::Fog] {
        for distance in [1.5, 3.0, 5.0] {
            let cpu = target_mask(condition, distance, RendererChoice::Cpu);
            let gpu = target_mask(condition, distance, RendererChoice::Wgpu);
            let both = cpu.iter().zip(&gpu).filter(|(a, b)| **a && **b).count();
            let either = cpu.iter().zip(&gpu).filter(|(a, b)| **a || **b).count();
            let iou = both as f64 / either.max(1) as f64;
            eprintln!(
                "{} at {distance}: {either} pixels, IoU {iou:.3}",
                condition.name()
            );
            assert!(either > 20, "no target found at {distance}");
            assert!(
                iou >= MIN_IOU,
                "{} at {distance}: target masks overlap with IoU {iou:.3} (bound {MIN_IOU})",
                condition.name()
            );
        }
    }
}
