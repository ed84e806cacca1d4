//! Renders one batch of 64 walked-about arenas over and over on the CPU renderer: the workload
//! of `scripts/render-cost`, which counts its instructions per scene element under callgrind.
//!
//! `cargo run --release -p forage-sim --example render_frames -- [CONDITION] [BATCHES] [THREADS]
//! [PROFILE]` prints frames/s (BATCHES renders of the batch; default normal, 100, 1,
//! calibrated) and a hash of the frames.

use clap::ValueEnum;
use forage_sim::render::{
    PerturbationLook, PerturbationProfile, RenderConfig, Renderer, RendererChoice,
};
use forage_sim::wanderer::Wanderer;
use forage_sim::{ArenaBatch, BatchConfig, Condition, ConditionSchedule, StepBuffers};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |i: usize| args.get(i).map(String::as_str);
    let condition = Condition::parse(arg(1).unwrap_or("normal")).expect("a condition name");
    let batches: usize = arg(2).map_or(100, |s| s.parse().expect("a batch count"));
    let threads: usize = arg(3).map_or(1, |s| s.parse().expect("a thread count"));
    let profile = PerturbationProfile::from_str(arg(4).unwrap_or("calibrated"), true)
        .expect("a perturbation profile: calibrated or harsh");
    let n = 64;
    let mut batch = ArenaBatch::new(BatchConfig {
        num_arenas: n,
        conditions: ConditionSchedule::Fixed(condition),
        ..BatchConfig::default()
    })
    .expect("a valid batch");
    // The same views as `forage-sim bench --render`: 20 seeded random decisions.
    let mut out = StepBuffers::new(n);
    let mut walker = Wanderer::new(n, 1);
    for _ in 0..20 {
        batch
            .step(walker.actions(), &mut out.as_outputs())
            .expect("a step");
    }
    let config = RenderConfig {
        renderer: RendererChoice::Cpu,
        threads,
        perturbations: PerturbationLook::of(profile),
        ..RenderConfig::default()
    };
    let mut renderer = Renderer::new(config, &batch).expect("the CPU renderer");
    let mut frames = vec![0u8; n * renderer.frame_bytes()];
    let start = std::time::Instant::now();
    for _ in 0..batches {
        renderer.render(&batch, &mut frames).expect("a render");
    }
    let fps = (batches * n) as f64 / start.elapsed().as_secs_f64();
    // FNV-1a of the last frames: equal across builds and instruction sets when the frames are.
    let hash = frames.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    });
    println!(
        "{} frames/s ({}, {}, {threads} thread(s)), frames hash {hash:016x}",
        fps.round(),
        condition.name(),
        profile.name()
    );
}
