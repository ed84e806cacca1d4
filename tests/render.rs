//! The renderer, judged on its pixels: every test runs on both backends (`mod cpu`, `mod wgpu`
//! at the end). The wgpu half needs a graphics adapter (lavapipe on CI).

mod common;

use common::batch;
use forage_sim::render::{
    DistanceFog, PerturbationLook, PerturbationProfile, PerturbationStrength, RenderConfig,
    RenderError, Renderer, RendererChoice, TargetMaterial,
};
use forage_sim::scene::SceneConfig;
use forage_sim::{
    ArenaBatch, BatchConfig, Condition, ConditionSchedule, CurriculumMode, StepBuffers,
};

const W: usize = 155;
const H: usize = 86;

fn eval_batch(n: usize, seed: u64, distance: f32, conditions: ConditionSchedule) -> ArenaBatch {
    batch(BatchConfig {
        num_arenas: n,
        seed,
        curriculum: CurriculumMode::Evaluation { distance },
        conditions,
        ..BatchConfig::default()
    })
}

/// The default settings on `renderer`.
fn on(renderer: RendererChoice) -> RenderConfig {
    RenderConfig {
        renderer,
        ..RenderConfig::default()
    }
}

fn renderer(b: &ArenaBatch, config: RenderConfig) -> Renderer {
    Renderer::new(config, b)
        .expect("a graphics adapter (apt-get install mesa-vulkan-drivers libvulkan1)")
}

fn render(b: &ArenaBatch, config: RenderConfig) -> Vec<u8> {
    let mut r = renderer(b, config);
    let mut frames = vec![0u8; b.len() * W * H];
    r.render(b, &mut frames).unwrap();
    frames
}

fn frame(frames: &[u8], i: usize) -> &[u8] {
    &frames[i * W * H..][..W * H]
}

fn px(frame: &[u8], col: usize, row: usize) -> i32 {
    i32::from(frame[row * W + col])
}

/// Turns every arena to face its target from the start.
fn face_targets(b: &mut ArenaBatch) {
    for i in 0..b.len() {
        let a = &b.arenas()[i];
        let to = a.target() - a.position();
        let (x, z) = (a.position().x, a.position().z);
        b.place_agent(i, x, z, to.z.atan2(to.x));
    }
}

/// Two arenas of one batch posed alike, facing the first one's target, whose targets lie far
/// apart (more than the half field of view of 28 degrees): the second cannot see its own
/// target, so where the two frames differ is exactly the first one's target.
fn posed_pair(
    on: RenderConfig,
    condition: Condition,
    distance: f32,
) -> (ArenaBatch, Vec<u8>, usize, usize) {
    let n = 16;
    let mut b = eval_batch(n, 21, distance, ConditionSchedule::Fixed(condition));
    let bearing = |i: usize| b.arenas()[i].target().z.atan2(b.arenas()[i].target().x);
    let (a, other) = (0..n)
        .flat_map(|a| (0..n).map(move |o| (a, o)))
        .find(|&(a, o)| (bearing(a) - bearing(o)).abs() > 40f32.to_radians())
        .expect("targets spread widely enough");
    let yaw = bearing(a);
    b.place_agent(a, 0.0, 0.0, yaw);
    b.place_agent(other, 0.0, 0.0, yaw);
    let frames = render(&b, on);
    (b, frames, a, other)
}

/// The pixels where a posed pair's frames differ, and their mean absolute difference.
fn target_pixels(frames: &[u8], a: usize, other: usize) -> (Vec<(usize, usize)>, f64) {
    let (fa, fo) = (frame(frames, a), frame(frames, other));
    let mask: Vec<(usize, usize)> = (0..H)
        .flat_map(|r| (0..W).map(move |c| (c, r)))
        .filter(|&(c, r)| fa[r * W + c] != fo[r * W + c])
        .collect();
    let total: i32 = mask
        .iter()
        .map(|&(c, r)| (px(fa, c, r) - px(fo, c, r)).abs())
        .sum();
    let mean = f64::from(total) / mask.len().max(1) as f64;
    (mask, mean)
}

fn the_target_sits_at_the_centre_when_faced_and_is_gone_when_not(r: RendererChoice) {
    let (mut b, frames, a, other) = posed_pair(on(r), Condition::Normal, 3.0);
    let (mask, contrast) = target_pixels(&frames, a, other);
    // A sphere of 0.3 at 3 units: about 14.6 pixels of radius, ~670 pixels.
    assert!(
        (400..=900).contains(&mask.len()),
        "target covers {} pixels",
        mask.len()
    );
    assert!(contrast > 20.0, "the target barely stands out: {contrast}");
    let (cx, cy) = mask
        .iter()
        .fold((0.0, 0.0), |(x, y), &(c, r)| (x + c as f64, y + r as f64));
    let (cx, cy) = (cx / mask.len() as f64, cy / mask.len() as f64);
    assert!(
        (cx - 77.0).abs() < 2.0 && (cy - 42.5).abs() < 2.0,
        "target centred at ({cx}, {cy})"
    );
    // Facing away from every target, no frame shows anything of its target: all are equal.
    for i in 0..b.len() {
        b.place_agent(i, 0.0, 0.0, std::f32::consts::PI);
    }
    let away = render(&b, on(r));
    for i in 1..b.len() {
        assert!(
            frame(&away, i) == frame(&away, 0),
            "arena {i} shows something of its target"
        );
    }
}

fn a_pose_renders_the_same_tile_whatever_the_batch_size_or_slot(r: RendererChoice) {
    // Arena 3 of seed 7 has seed 10, like arena 0 of seed 10: same target.
    let mut big = eval_batch(5, 7, 2.0, ConditionSchedule::Fixed(Condition::Normal));
    let mut one = eval_batch(1, 10, 2.0, ConditionSchedule::Fixed(Condition::Normal));
    big.place_agent(3, 0.4, -0.3, 0.2);
    one.place_agent(0, 0.4, -0.3, 0.2);
    let (fb, fo) = (render(&big, on(r)), render(&one, on(r)));
    assert!(frame(&fb, 3) == frame(&fo, 0), "same pose, different tile");
    // Different poses differ.
    big.place_agent(2, 0.4, -0.3, 1.2);
    let fb = render(&big, on(r));
    assert!(frame(&fb, 2) != frame(&fb, 3));
}

fn rendering_is_deterministic_byte_for_byte(r: RendererChoice) {
    let make = || {
        let mut b = eval_batch(
            6,
            3,
            2.0,
            ConditionSchedule::PerArena(Condition::ALL.to_vec()),
        );
        let mut out = StepBuffers::new(6);
        let mut walker = forage_sim::wanderer::Wanderer::new(6, 9);
        for _ in 0..15 {
            b.step(walker.actions(), &mut out.as_outputs()).unwrap();
        }
        b
    };
    let (a, b) = (make(), make());
    let mut first = renderer(&a, on(r));
    let mut f1 = vec![0u8; 6 * W * H];
    let mut f2 = vec![0u8; 6 * W * H];
    first.render(&a, &mut f1).unwrap();
    first.render(&b, &mut f2).unwrap();
    assert!(f1 == f2);
    assert!(f1 == render(&a, on(r)), "a second renderer disagrees");
}

fn fog_lowers_the_targets_contrast(r: RendererChoice) {
    // From 3 units on (5 is the evaluation's distance): nearer, the target stands in thin fog
    // and far hills behind it, fogged brighter, keep 70% of its contrast. Under both looks,
    // and the target stays in sight (measured at 5 units: 4.9 grey levels calibrated, 11.1
    // harsh, 42.8 clear).
    for profile in [PerturbationProfile::Calibrated, PerturbationProfile::Harsh] {
        for distance in [3.0, 5.0] {
            let look = with_profile(r, profile);
            let (_, clear, a, other) = posed_pair(look.clone(), Condition::Normal, distance);
            let (_, foggy, fa, fother) = posed_pair(look, Condition::Fog, distance);
            assert_eq!((a, other), (fa, fother), "same seeds pick the same pair");
            let (_, clear) = target_pixels(&clear, a, other);
            let (_, foggy) = target_pixels(&foggy, a, other);
            eprintln!(
                "{} at {distance}: target contrast {foggy:.1} in fog, {clear:.1} in the clear",
                profile.name()
            );
            assert!(
                foggy < 0.7 * clear && foggy > 3.0,
                "{} at {distance}: target contrast {foggy} in fog, {clear} in the clear",
                profile.name()
            );
        }
    }
}

fn contrast_mode_hides_the_terrain(r: RendererChoice) {
    for profile in [PerturbationProfile::Calibrated, PerturbationProfile::Harsh] {
        contrast_hides_the_terrain_in(with_profile(r, profile));
    }
}

fn contrast_hides_the_terrain_in(look: RenderConfig) {
    let bare = RenderConfig {
        strength: PerturbationStrength {
            contrast: 0.0,
            ..PerturbationStrength::default()
        },
        ..look.clone()
    };
    let name = if look.perturbations.contrast.keep_ground {
        "ground kept"
    } else {
        "groundless"
    };
    let mut normal = eval_batch(1, 2, 4.0, ConditionSchedule::Fixed(Condition::Normal));
    let mut hidden = eval_batch(1, 2, 4.0, ConditionSchedule::Fixed(Condition::Contrast));
    // Facing into the forest, away from the target.
    normal.place_agent(0, 0.0, 0.0, 2.0);
    hidden.place_agent(0, 0.0, 0.0, 2.0);
    let (n, h) = (render(&normal, bare.clone()), render(&hidden, bare));
    let spread = |f: &[u8], rows: std::ops::Range<usize>| {
        let v: Vec<i32> = rows
            .flat_map(|r| (0..W).map(move |c| (r, c)))
            .map(|(r, c)| px(f, c, r))
            .collect();
        v.iter().max().unwrap() - v.iter().min().unwrap()
    };
    // Ground (bottom rows) and tree line (middle rows): textured normally, flat when hidden
    // (a grey plane, or the wall behind where the ground was).
    assert!(
        spread(&n, 60..86) > 10 && spread(&n, 35..50) > 30,
        "the normal scene is textured"
    );
    assert!(
        spread(&h, 44..86) <= 1,
        "{name}: ground or trees still visible in contrast mode"
    );
    // Without a ground plane the wall is what is seen below the horizon.
    let below = px(&h, 77, 80);
    let ground_grey = (0.5f32 * 255.0).round() as i32;
    if look.perturbations.contrast.keep_ground {
        assert_eq!(below, ground_grey, "{name}: the flat ground's grey");
    } else {
        assert_ne!(
            below, ground_grey,
            "{name}: a grey ground plane is still drawn"
        );
    }
    // At full strength the animated noise modulates the frame.
    let mut full = eval_batch(1, 2, 4.0, ConditionSchedule::Fixed(Condition::Contrast));
    full.place_agent(0, 0.0, 0.0, 2.0);
    let f = render(&full, look);
    eprintln!("{name}: spread {}", spread(&f, 44..86));
    assert!(spread(&f, 44..86) > 3, "{name}: no modulation");
}

/// `on(r)` with the perturbations of `profile`.
fn with_profile(r: RendererChoice, profile: PerturbationProfile) -> RenderConfig {
    RenderConfig {
        perturbations: PerturbationLook::of(profile),
        ..on(r)
    }
}

fn contrast_reduces_the_targets_contrast_without_inverting_it(r: RendererChoice) {
    // The target's pixels, found by difference in a pair with the modulation off, against a
    // ring of background round them; then the same pixels with the modulation on. The
    // calibrated `mod` lies in [0.5, 1]: every pixel stays at or above mid-grey, and the
    // target keeps the sign of its contrast and 0-50% of it (the build's "contrast
    // reduction"). The harsh profile's `mod` dips under 0.5 and inverts parts of the frame.
    let bare = |profile| RenderConfig {
        strength: PerturbationStrength {
            contrast: 0.0,
            ..PerturbationStrength::default()
        },
        ..with_profile(r, profile)
    };
    let (_, frames, a, other) = posed_pair(
        bare(PerturbationProfile::Calibrated),
        Condition::Contrast,
        3.0,
    );
    let (mask, _) = target_pixels(&frames, a, other);
    assert!(mask.len() > 300, "target of {} pixels", mask.len());
    let inside: std::collections::HashSet<(usize, usize)> = mask.iter().copied().collect();
    let ring: Vec<(usize, usize)> = mask
        .iter()
        .flat_map(|&(c, r)| {
            [
                (c + 4, r),
                (c.wrapping_sub(4), r),
                (c, r + 4),
                (c, r.wrapping_sub(4)),
            ]
        })
        .filter(|&(c, r)| c < W && r < H && !inside.contains(&(c, r)))
        .collect();
    let target_minus_ring = |f: &[u8]| {
        let mean = |pixels: &[(usize, usize)]| {
            pixels
                .iter()
                .map(|&(c, r)| f64::from(px(f, c, r)))
                .sum::<f64>()
                / pixels.len() as f64
        };
        mean(&mask) - mean(&ring)
    };
    let plain = target_minus_ring(frame(&frames, a));
    assert!(plain.abs() > 20.0, "the target barely stands out: {plain}");
    for profile in [PerturbationProfile::Calibrated, PerturbationProfile::Harsh] {
        let (_, full, fa, _) = posed_pair(with_profile(r, profile), Condition::Contrast, 3.0);
        assert_eq!(fa, a, "same seeds pick the same pair");
        let modulated = target_minus_ring(frame(&full, a));
        let darkest = full.iter().copied().min().unwrap();
        eprintln!(
            "{}: target - ring {modulated:.1} (plain {plain:.1}), darkest pixel {darkest}",
            profile.name()
        );
        if profile == PerturbationProfile::Calibrated {
            let kept = modulated / plain;
            assert!(
                (0.05..=0.55).contains(&kept),
                "the target keeps {kept:.2} of its contrast ({modulated:.1} of {plain:.1})"
            );
            assert!(
                darkest >= 127,
                "a pixel at {darkest}: the image was inverted"
            );
        } else {
            assert!(
                darkest < 127,
                "the harsh profile no longer inverts (darkest {darkest})"
            );
        }
    }
}

fn clutter_blobs_float_between_start_and_target_and_scale_with_strength(r: RendererChoice) {
    // The same seeds and poses with and without clutter: where the frames differ are the
    // blobs. Facing the target from the start they are in view; facing away, none are; half
    // the strength draws fewer of them; a standing agent sees them where they were (they
    // bob by 5 cm only).
    let pose = |condition: Condition, yaw_offset: f32| {
        let mut b = eval_batch(4, 5, 3.0, ConditionSchedule::Fixed(condition));
        face_targets(&mut b);
        for i in 0..b.len() {
            let yaw = b.arenas()[i].yaw() + yaw_offset;
            b.place_agent(i, 0.0, 0.0, yaw);
        }
        b
    };
    let blob_pixels = |config: RenderConfig, yaw_offset: f32| {
        let clear = render(&pose(Condition::Normal, yaw_offset), config.clone());
        let cluttered = render(&pose(Condition::Clutter, yaw_offset), config);
        let differ: Vec<bool> = clear.iter().zip(&cluttered).map(|(a, b)| a != b).collect();
        differ
    };
    let count = |mask: &[bool]| mask.iter().filter(|&&d| d).count();
    let ahead = blob_pixels(on(r), 0.0);
    let behind = blob_pixels(on(r), std::f32::consts::PI);
    assert!(
        count(&ahead) > 4 * 100,
        "{} blob pixels in 4 frames",
        count(&ahead)
    );
    assert_eq!(count(&behind), 0, "blobs behind the start");
    let half = blob_pixels(
        RenderConfig {
            strength: PerturbationStrength {
                clutter: 0.5,
                ..PerturbationStrength::default()
            },
            ..on(r)
        },
        0.0,
    );
    assert!(
        count(&half) < count(&ahead) && count(&half) > 0,
        "half strength: {} pixels against {}",
        count(&half),
        count(&ahead)
    );
    // One decision standing still: the same blobs, bobbing a little (their shading changes
    // everywhere, so compare where they are: the masks against the clear frames, which a
    // standing agent leaves as they were).
    let clear = render(&pose(Condition::Normal, 0.0), on(r));
    let mut b = pose(Condition::Clutter, 0.0);
    let first = render(&b, on(r));
    let mut out = StepBuffers::new(b.len());
    b.step(&[[0.0; 3]; 4], &mut out.as_outputs()).unwrap();
    let next = render(&b, on(r));
    let mask = |f: &[u8]| -> Vec<bool> { f.iter().zip(&clear).map(|(a, b)| a != b).collect() };
    let (m0, m1) = (mask(&first), mask(&next));
    let both = m0.iter().zip(&m1).filter(|(a, b)| **a && **b).count();
    let either = m0.iter().zip(&m1).filter(|(a, b)| **a || **b).count();
    let iou = both as f64 / either.max(1) as f64;
    assert!(
        iou > 0.8,
        "the blobs moved in one standing decision: IoU {iou:.2}"
    );
}

/// The harsh profile is forage's first look's perturbations, byte for byte: the CPU
/// renderer's frames of a mixed batch hash (FNV-1a) to what the renderer gave when the
/// scene took the build's distance fog, walls and metal target (2026-12-17; before that,
/// over the first scene, the hash was d3f883f27f71ad67, the frames of commit 79b91b4, from
/// before the perturbations were calibrated).
#[test]
fn the_harsh_profile_draws_the_first_look_byte_for_byte() {
    let mut b = batch(BatchConfig {
        num_arenas: 10,
        seed: 9,
        conditions: ConditionSchedule::PerArena(Condition::ALL.to_vec()),
        ..BatchConfig::default()
    });
    let mut out = StepBuffers::new(b.len());
    let mut walker = forage_sim::wanderer::Wanderer::new(b.len(), 3);
    for _ in 0..12 {
        b.step(walker.actions(), &mut out.as_outputs()).unwrap();
    }
    let fnv = |frames: &[u8]| {
        frames.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &x| {
            (h ^ u64::from(x)).wrapping_mul(0x100_0000_01b3)
        })
    };
    let harsh = render(
        &b,
        with_profile(RendererChoice::Cpu, PerturbationProfile::Harsh),
    );
    let calibrated = render(&b, on(RendererChoice::Cpu));
    assert_eq!(format!("{:016x}", fnv(&harsh)), "f927789734c5360a");
    assert_ne!(fnv(&harsh), fnv(&calibrated), "the profiles draw alike");
}

fn rdk_dots_move_from_step_to_step_and_normal_frames_do_not(r: RendererChoice) {
    for (condition, should_change) in [(Condition::Rdk, true), (Condition::Normal, false)] {
        let mut b = eval_batch(1, 8, 4.0, ConditionSchedule::Fixed(condition));
        b.place_agent(0, 0.0, 0.0, 2.0);
        let mut drawer = renderer(&b, on(r));
        let mut before = vec![0u8; W * H];
        let mut after = vec![0u8; W * H];
        drawer.render(&b, &mut before).unwrap();
        // Standing still: only the perturbation can change the frame.
        b.step(&[[0.0, 0.0, 0.0]], &mut StepBuffers::new(1).as_outputs())
            .unwrap();
        drawer.render(&b, &mut after).unwrap();
        let changed = before.iter().zip(&after).filter(|(x, y)| x != y).count();
        if should_change {
            assert!(changed > 100, "{changed} pixels changed under RDK");
            // What changed are dots: pure black or white.
            assert!(before
                .iter()
                .zip(&after)
                .filter(|(x, y)| x != y)
                .all(|(x, y)| [0, 255].contains(x) || [0, 255].contains(y)));
        } else {
            assert_eq!(changed, 0, "a normal frame changed while standing still");
        }
    }
}

/// The 3×3 lattice cells of an RDK frame that hold a dot: cells all black or all white
/// where the frame without dots (`clear`) is not; whole cells only (51 × 28).
fn rdk_dots(rdk: &[u8], clear: &[u8]) -> Vec<Option<u8>> {
    let (cols, rows) = (W / 3, H / 3);
    let mut dots = vec![None; cols * rows];
    for cy in 0..rows {
        for cx in 0..cols {
            let cell = (0..9).map(|k| (cx * 3 + k % 3, cy * 3 + k / 3));
            let first = rdk[cy * 3 * W + cx * 3];
            let uniform = cell.clone().all(|(c, r)| rdk[r * W + c] == first);
            let changed = cell
                .clone()
                .any(|(c, r)| rdk[r * W + c] != clear[r * W + c]);
            if uniform && changed && (first == 0 || first == 255) {
                dots[cy * cols + cx] = Some(first);
            }
        }
    }
    dots
}

fn rdk_density_follows_its_setting_and_strength_and_coherence_its_share(r: RendererChoice) {
    // A standing agent: frames of decisions 1 and 2 (the RDK field changes each decision)
    // against the same pose without dots.
    let frames = |config: RenderConfig| {
        let mut clear = eval_batch(1, 8, 4.0, ConditionSchedule::Fixed(Condition::Normal));
        let mut dotted = eval_batch(1, 8, 4.0, ConditionSchedule::Fixed(Condition::Rdk));
        let mut out = Vec::new();
        for b in [&mut clear, &mut dotted] {
            b.place_agent(0, 0.0, 0.0, 2.0);
            let mut drawer = renderer(b, config.clone());
            let mut pair = vec![0u8; 2 * W * H];
            for t in 0..2 {
                b.step(&[[0.0; 3]], &mut StepBuffers::new(1).as_outputs())
                    .unwrap();
                drawer.render(b, &mut pair[t * W * H..][..W * H]).unwrap();
            }
            out.push(pair);
        }
        let (clear, dotted) = (&out[0], &out[1]);
        [0, 1].map(|t| rdk_dots(frame(dotted, t), frame(clear, t)))
    };
    let share = |dots: &[Option<u8>]| dots.iter().flatten().count() as f64 / dots.len() as f64;
    // Dots of decision 1 found again, same colour, one cell to the right at decision 2.
    let drifted = |[now, next]: &[Vec<Option<u8>>; 2]| {
        let cols = W / 3;
        let (mut found, mut kept) = (0, 0);
        for (i, dot) in now.iter().enumerate() {
            if dot.is_some() && i % cols + 1 < cols {
                found += 1;
                kept += usize::from(next[i + 1] == *dot);
            }
        }
        kept as f64 / found.max(1) as f64
    };
    let with = |coherence: f32, density: f32, strength: f32| {
        let mut config = on(r);
        config.perturbations.rdk.coherence = coherence;
        config.perturbations.rdk.density = density;
        config.strength.rdk = strength;
        frames(config)
    };

    // Density: the share of cells holding a dot (1,428 cells: ±0.03 is over 3 sd).
    let default = with(0.5, 0.15, 1.0);
    let d = share(&default[0]);
    assert!((0.12..0.18).contains(&d), "density 0.15 gave {d:.3}");
    let d = share(&with(0.5, 0.3, 1.0)[0]);
    assert!((0.26..0.34).contains(&d), "density 0.3 gave {d:.3}");
    let d = share(&with(0.5, 0.3, 0.5)[0]);
    assert!(
        (0.12..0.18).contains(&d),
        "density 0.3 at strength 0.5 gave {d:.3}"
    );
    // Coherence: all cells drift together, none do, or half of them (a dot survives the
    // drift when both its cell and the next are coherent, 1/4, or by chance, ~7%).
    let all = drifted(&with(1.0, 0.15, 1.0));
    assert!(all > 0.95, "coherence 1: {all:.3} of the dots drifted");
    let none = drifted(&with(0.0, 0.15, 1.0));
    assert!(none < 0.15, "coherence 0: {none:.3} of the dots drifted");
    let half = drifted(&default);
    assert!(
        (0.2..0.42).contains(&half),
        "coherence 0.5: {half:.3} of the dots drifted"
    );
}

fn strength_zero_removes_each_perturbation(r: RendererChoice) {
    // "0 removes it": at strength 0 every condition draws the normal frame, byte for byte.
    let zero = RenderConfig {
        strength: PerturbationStrength {
            fog: 0.0,
            clutter: 0.0,
            contrast: 0.0,
            rdk: 0.0,
        },
        ..on(r)
    };
    let posed = |c: Condition| {
        let mut b = eval_batch(2, 12, 3.0, ConditionSchedule::Fixed(c));
        face_targets(&mut b);
        b
    };
    let normal = render(&posed(Condition::Normal), zero.clone());
    for c in [Condition::Fog, Condition::Clutter, Condition::Rdk] {
        let f = render(&posed(c), zero.clone());
        let off = f.iter().zip(&normal).filter(|(a, b)| a != b).count();
        assert_eq!(
            off, 0,
            "{c:?} at strength 0: {off} pixels differ from normal"
        );
        // And at strength 1 it does draw something.
        let full = render(&posed(c), on(r));
        assert!(full != normal, "{c:?} at strength 1 draws nothing");
    }
    // Contrast's scene has no ground at any strength (the build disables the terrain in
    // case 4), so its strength-0 frame is not the normal one: what strength 0 removes is the
    // moving noise modulation, so a standing agent's frames stop changing.
    let still_frames = |config: RenderConfig| {
        let mut b = posed(Condition::Contrast);
        let mut drawer = renderer(&b, config);
        let mut pair = vec![0u8; 2 * 2 * W * H];
        for t in 0..2 {
            for _ in 0..3 {
                b.step(&[[0.0; 3]; 2], &mut StepBuffers::new(2).as_outputs())
                    .unwrap();
            }
            drawer
                .render(&b, &mut pair[t * 2 * W * H..][..2 * W * H])
                .unwrap();
        }
        let (a, b) = pair.split_at(2 * W * H);
        a == b
    };
    assert!(still_frames(zero), "contrast at strength 0 still moves");
    assert!(!still_frames(on(r)), "contrast at strength 1 does not move");
}

fn the_fog_box_fogs_only_the_rays_that_cross_it(r: RendererChoice) {
    // One pose, facing +x from the origin; the fog box moved about the world. Frames
    // compared with the same pose without fog: behind the agent it changes nothing; ahead
    // and to the right it changes pixels in the right half of the frame only; ahead and to
    // the left, the left half only.
    use forage_sim::camera::{forward, right};
    let yaw = 0.0;
    let posed = |c: Condition| {
        let mut b = eval_batch(1, 14, 4.0, ConditionSchedule::Fixed(c));
        b.place_agent(0, 0.0, 0.0, yaw);
        b
    };
    let normal = render(&posed(Condition::Normal), on(r));
    let changed_columns = |centre: glam::Vec3| {
        let mut config = on(r);
        config.perturbations.fog.centre = centre;
        config.perturbations.fog.half_extents = glam::Vec3::new(1.5, 3.0, 1.5);
        let fog = render(&posed(Condition::Fog), config);
        let mut columns = std::collections::BTreeSet::new();
        for (i, (a, b)) in fog.iter().zip(&normal).enumerate() {
            if a != b {
                columns.insert(i % W);
            }
        }
        columns
    };
    let (ahead, side) = (forward(yaw), right(yaw));
    let at = |v: glam::Vec3| v.with_y(1.5);
    let behind = changed_columns(at(-ahead * 12.0));
    assert!(
        behind.is_empty(),
        "a box behind the agent changed columns {behind:?}"
    );
    let to_the_right = changed_columns(at(ahead * 8.0 + side * 4.0));
    assert!(
        !to_the_right.is_empty(),
        "a box ahead and right changed nothing"
    );
    assert!(
        to_the_right.iter().all(|&c| c > W / 2),
        "a box to the right changed columns {to_the_right:?}"
    );
    let to_the_left = changed_columns(at(ahead * 8.0 - side * 4.0));
    assert!(
        !to_the_left.is_empty(),
        "a box ahead and left changed nothing"
    );
    assert!(
        to_the_left.iter().all(|&c| c < W / 2),
        "a box to the left changed columns {to_the_left:?}"
    );
}

fn conditions_never_leak_into_neighbouring_tiles(r: RendererChoice) {
    let n = Condition::ALL.len();
    let mut mixed = eval_batch(
        n,
        40,
        3.0,
        ConditionSchedule::PerArena(Condition::ALL.to_vec()),
    );
    face_targets(&mut mixed);
    let all = render(&mixed, on(r));
    for (i, c) in Condition::ALL.into_iter().enumerate() {
        let mut alone = eval_batch(1, 40 + i as u64, 3.0, ConditionSchedule::Fixed(c));
        face_targets(&mut alone);
        let f = render(&alone, on(r));
        assert!(
            frame(&all, i) == frame(&f, 0),
            "{c} tile differs inside a mixed batch"
        );
    }
}

fn a_wrong_frame_buffer_or_batch_is_refused(r: RendererChoice) {
    let b = eval_batch(2, 1, 1.0, ConditionSchedule::default());
    let mut drawer = renderer(&b, on(r));
    let mut short = vec![0u8; 2 * W * H - 1];
    let err = drawer.render(&b, &mut short).unwrap_err();
    assert!(
        matches!(err, RenderError::FrameBuffer { got, expected } if got == 2 * W * H - 1 && expected == 2 * W * H)
    );
    assert!(err.to_string().contains("26659"), "{err}");
    let three = eval_batch(3, 1, 1.0, ConditionSchedule::default());
    let mut frames = vec![0u8; 3 * W * H];
    let err = drawer.render(&three, &mut frames).unwrap_err();
    assert!(
        matches!(
            err,
            RenderError::ArenaCount {
                got: 3,
                expected: 2
            }
        ),
        "{err}"
    );
}

/// Four arenas of seed 5 without trees, their agents at (`x`, 0) looking along `yaws`: only
/// ground, hills and walls (and the target where a yaw finds it), drawn with `look`.
fn treeless_looking_out(scene: SceneConfig, x: f32, yaws: [f32; 4], look: RenderConfig) -> Vec<u8> {
    let config = BatchConfig {
        num_arenas: 4,
        seed: 5,
        scene: SceneConfig {
            tree_count: 0,
            ..scene
        },
        ..BatchConfig::default()
    };
    let mut b = batch(config);
    for (i, yaw) in yaws.into_iter().enumerate() {
        b.place_agent(i, x, 0.0, yaw);
    }
    render(&b, look)
}

/// The mean grey of `frame` over `mask`'s (column, row) pixels.
fn mean_grey(frame: &[u8], mask: &[(usize, usize)]) -> i32 {
    mask.iter().map(|&(c, r)| px(frame, c, r)).sum::<i32>() / mask.len() as i32
}

fn hills_rise_above_the_horizon_and_the_clearing_stays_flat(r: RendererChoice) {
    // The target out of sight: only ground, hills, walls and sky.
    let looking_out = |relief_amplitude: f32| {
        let scene = SceneConfig {
            relief_amplitude,
            ..SceneConfig::default()
        };
        treeless_looking_out(scene, 2.0, [0.0, 1.6, 3.1, -1.6], on(r))
    };
    let (flat, hilly) = (looking_out(0.0), looking_out(3.0));
    // Rows from the horizon (row 43 looks down a little) up: hills seen where sky was.
    let above = |f: &[u8]| f[..42 * W].to_vec();
    let raised: usize = (0..4)
        .map(|i| {
            above(frame(&hilly, i))
                .iter()
                .zip(above(frame(&flat, i)))
                .filter(|(h, f)| h != &f)
                .count()
        })
        .sum();
    assert!(
        raised > 4 * W,
        "only {raised} pixels above the horizon changed"
    );
    // The bottom rows look at the clearing's flat ground, 1.7 to 3 units away: unchanged.
    for i in 0..4 {
        assert_eq!(
            &frame(&hilly, i)[70 * W..],
            &frame(&flat, i)[70 * W..],
            "arena {i}: the clearing's ground changed"
        );
    }
}

#[test]
fn the_cpu_renderer_gives_the_same_bytes_on_1_2_and_3_threads() {
    // 64 arenas of every condition, walked about: with 2 or 3 threads the pool takes the
    // arenas in chunks (4 a thread), and the test checks that it really ran on several.
    let n = 64;
    let mut b = eval_batch(
        n,
        5,
        3.0,
        ConditionSchedule::PerArena(Condition::ALL.to_vec()),
    );
    let mut out = StepBuffers::new(n);
    let mut walker = forage_sim::wanderer::Wanderer::new(n, 4);
    for _ in 0..12 {
        b.step(walker.actions(), &mut out.as_outputs()).unwrap();
    }
    let frames: Vec<Vec<u8>> = [1, 2, 3]
        .into_iter()
        .map(|threads| {
            let mut r = renderer(
                &b,
                RenderConfig {
                    threads,
                    ..on(RendererChoice::Cpu)
                },
            );
            let mut frames = vec![0u8; n * W * H];
            r.render(&b, &mut frames).unwrap();
            let first = frames.clone();
            // Work stealing may leave one thread to draw everything on a loaded box: render
            // again (the same frames every time) until the pool is seen to share the work.
            let mut used = r
                .threads_used()
                .expect("the CPU renderer counts its threads");
            for _ in 0..50 {
                if threads == 1 || used >= 2 {
                    break;
                }
                r.render(&b, &mut frames).unwrap();
                assert!(
                    frames == first,
                    "{threads} threads: a second render differs"
                );
                used = r.threads_used().expect("counted");
            }
            if threads == 1 {
                assert_eq!(used, 1);
            } else {
                assert!(
                    used >= 2,
                    "{threads} threads asked, {used} drew in 50 renders"
                );
            }
            frames
        })
        .collect();
    assert!(frames[0] == frames[1], "1 and 2 threads differ");
    assert!(frames[0] == frames[2], "1 and 3 threads differ");
}

fn the_far_landscape_fades_into_the_fog_grey_and_the_walls_hide_the_sky(r: RendererChoice) {
    // No trees: ground, hills and walls, looking out from the start in four directions away
    // from the target (which lies within 27 degrees of +x).
    let looking_out = |look: RenderConfig| {
        treeless_looking_out(SceneConfig::default(), 0.0, [1.6, 3.1, -1.6, 2.4], look)
    };
    let fogged = looking_out(on(r));
    let clear = looking_out(RenderConfig {
        distance_fog: DistanceFog {
            start: 5000.0,
            end: 5001.0,
            ..DistanceFog::default()
        },
        ..on(r)
    });
    let early = looking_out(RenderConfig {
        distance_fog: DistanceFog {
            start: 5.0,
            ..DistanceFog::default()
        },
        ..on(r)
    });
    let fog_grey = (DistanceFog::default().grey * 255.0).round() as i32;
    for i in 0..4 {
        let (f, c, e) = (frame(&fogged, i), frame(&clear, i), frame(&early, i));
        // Above the horizon: the walls, 1,460 units out and 700 high, beyond the fog's end.
        for row in [0, 20, 38] {
            for col in [0, 77, 154] {
                assert_eq!(px(f, col, row), fog_grey, "arena {i}, row {row}, col {col}");
            }
        }
        // Without the fog the walls' own shading shows, and they still hide the sky.
        assert_ne!(px(c, 77, 0), fog_grey, "arena {i}: the fog is off, yet");
        assert_eq!(px(c, 77, 0), px(c, 77, 38), "arena {i}: sky above the wall");
        // The clearing's ground, 2 to 3 units away, is untouched by the fog.
        assert_eq!(&f[75 * W..], &c[75 * W..], "arena {i}: near ground fogged");
        // The ground just below the horizon (hills tens of units out) lies before the fog
        // starts; with the fog starting at 5 units it moves towards the fog's grey.
        let (g, unfogged) = (px(e, 77, 43), px(c, 77, 43));
        assert_eq!(
            px(f, 77, 43),
            unfogged,
            "arena {i}: ground before the fog fogged"
        );
        assert!(
            (g - fog_grey).abs() < (unfogged - fog_grey).abs(),
            "arena {i}: far ground {g} with the fog from 5 units, {unfogged} without"
        );
    }
}

fn the_target_is_a_dark_metal_against_the_light_distance(r: RendererChoice) {
    // Facing the target 5 units out (the evaluation's distance): its pixels are darker than the
    // fog grey behind it on average (a metal reflecting a grey sky at half strength), and a
    // smoother, brighter material changes them.
    let (_, frames, a, other) = posed_pair(on(r), Condition::Normal, 5.0);
    let (mask, _) = target_pixels(&frames, a, other);
    assert!(mask.len() > 100, "target of {} pixels", mask.len());
    let fa = frame(&frames, a);
    let mean = mean_grey(fa, &mask);
    let fog_grey = (DistanceFog::default().grey * 255.0).round() as i32;
    assert!(mean < fog_grey - 60, "the target's mean grey {mean}");
    let shiny = RenderConfig {
        target: TargetMaterial {
            grey: 0.9,
            ..TargetMaterial::default()
        },
        ..on(r)
    };
    let (_, brighter, _, _) = posed_pair(shiny, Condition::Normal, 5.0);
    let fb = frame(&brighter, a);
    let brighter_mean = mean_grey(fb, &mask);
    assert!(
        brighter_mean > mean + 20,
        "material grey 0.9: {brighter_mean} against {mean}"
    );
}

/// Settings built in code are checked as a look file's are: a fog that ends where it starts
/// would divide by zero.
#[test]
fn render_settings_out_of_range_are_refused_by_name() {
    let b = eval_batch(1, 2, 4.0, ConditionSchedule::Fixed(Condition::Normal));
    let fog = RenderConfig {
        distance_fog: DistanceFog {
            start: 800.0,
            ..DistanceFog::default()
        },
        ..on(RendererChoice::Cpu)
    };
    let err = Renderer::new(fog, &b).err().expect("refused").to_string();
    assert!(
        err.contains("distance_fog: start 800 is not below end 800"),
        "{err}"
    );
}

/// Each test above, once on each backend.
macro_rules! on_both_backends {
    ($($name:ident),* $(,)?) => {
        mod cpu {
            $(#[test] fn $name() { super::$name(forage_sim::render::RendererChoice::Cpu) })*
        }
        mod wgpu {
            $(#[test] fn $name() { super::$name(forage_sim::render::RendererChoice::Wgpu) })*
        }
    };
}

on_both_backends!(
    the_target_sits_at_the_centre_when_faced_and_is_gone_when_not,
    a_pose_renders_the_same_tile_whatever_the_batch_size_or_slot,
    rendering_is_deterministic_byte_for_byte,
    fog_lowers_the_targets_contrast,
    contrast_mode_hides_the_terrain,
    contrast_reduces_the_targets_contrast_without_inverting_it,
    clutter_blobs_float_between_start_and_target_and_scale_with_strength,
    rdk_dots_move_from_step_to_step_and_normal_frames_do_not,
    rdk_density_follows_its_setting_and_strength_and_coherence_its_share,
    strength_zero_removes_each_perturbation,
    the_fog_box_fogs_only_the_rays_that_cross_it,
    conditions_never_leak_into_neighbouring_tiles,
    a_wrong_frame_buffer_or_batch_is_refused,
    hills_rise_above_the_horizon_and_the_clearing_stays_flat,
    the_far_landscape_fades_into_the_fog_grey_and_the_walls_hide_the_sky,
    the_target_is_a_dark_metal_against_the_light_distance,
);
