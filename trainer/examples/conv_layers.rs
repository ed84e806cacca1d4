//! Forward and forward+backward of each convolution of `simple`, stock against ours, batch 128.
use burn::backend::{Autodiff, NdArray};
use burn::module::AutodiffModule;
use burn::nn::conv::Conv2dConfig;
use burn::prelude::*;
use burn::tensor::Distribution;
use forage_train::model::{init, StridedConvConfig};
use std::time::Instant;
type B = Autodiff<NdArray>;
fn time(label: &str, mut f: impl FnMut()) {
    f();
    let t = Instant::now();
    for _ in 0..5 {
        f();
    }
    println!(
        "{label:<40} {:>8.1} ms",
        t.elapsed().as_secs_f64() * 1e3 / 5.0
    );
}
fn main() {
    // As `forage-train` runs them: samples in parallel on rayon, each product on one thread.
    std::env::set_var("MATMUL_NUM_THREADS", "1");
    let device = Default::default();
    for (c, k, s, hw, grad_x) in [
        ([1, 16], 8, 4, [86, 155], false),
        ([16, 32], 4, 2, [20, 37], true),
    ] {
        let stock = Conv2dConfig::new(c, [k, k])
            .with_stride([s, s])
            .init::<B>(&device);
        let ours = StridedConvConfig::new(c, k, s).init::<B>(&device, &mut init::rng(0));
        let x = Tensor::<B, 4>::random([128, c[0], hw[0], hw[1]], Distribution::Default, &device);
        let x = if grad_x { x.require_grad() } else { x };
        time(&format!("k{k}/s{s} stock forward (inner)"), || {
            let _ = stock.valid().forward(x.clone().inner()).into_data();
        });
        time(&format!("k{k}/s{s} ours forward (inner)"), || {
            let _ = ours.valid().forward(x.clone().inner()).into_data();
        });
        time(&format!("k{k}/s{s} stock fwd+bwd"), || {
            let _ = stock.forward(x.clone()).sum().backward();
        });
        time(&format!("k{k}/s{s} ours fwd+bwd"), || {
            let _ = ours.forward(x.clone()).sum().backward();
        });
    }
}
