//! Renderer throughput (`cargo bench --bench render`): one batch of 64 frames, normal and
//! mixed conditions, and the empty pass (the output path alone), on both renderers: the CPU
//! one and wgpu on the adapter `BackendChoice::Auto` picks. Throughput is frames.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use forage_sim::render::{RenderConfig, Renderer, RendererChoice};
use forage_sim::wanderer::Wanderer;
use forage_sim::{ArenaBatch, BatchConfig, Condition, ConditionSchedule, StepBuffers};
use std::time::Duration;

fn render(c: &mut Criterion) {
    let n = 64;
    let mut group = c.benchmark_group("render");
    group
        .measurement_time(Duration::from_secs(4))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(30);
    group.throughput(Throughput::Elements(n as u64));
    for (name, conditions) in [
        ("normal", ConditionSchedule::Fixed(Condition::Normal)),
        (
            "mixed",
            ConditionSchedule::PerArena(Condition::ALL.to_vec()),
        ),
    ] {
        let mut batch = ArenaBatch::new(BatchConfig {
            num_arenas: n,
            conditions,
            ..BatchConfig::default()
        })
        .unwrap();
        let mut out = StepBuffers::new(n);
        let mut walker = Wanderer::new(n, 1);
        for _ in 0..20 {
            batch.step(walker.actions(), &mut out.as_outputs()).unwrap();
        }
        for renderer in [RendererChoice::Cpu, RendererChoice::Wgpu] {
            let config = RenderConfig {
                renderer,
                ..RenderConfig::default()
            };
            let mut r = Renderer::new(config, &batch).expect("a graphics adapter");
            let mut frames = vec![0u8; n * r.frame_bytes()];
            group.bench_function(format!("{}/{name}", renderer.name()), |b| {
                b.iter(|| r.render(&batch, &mut frames).unwrap())
            });
            if name == "normal" {
                group.bench_function(format!("{}/empty", renderer.name()), |b| {
                    b.iter(|| r.render_empty(&mut frames).unwrap())
                });
            }
        }
    }
    group.finish();
}

criterion_group!(benches, render);
criterion_main!(benches);
