use burn::backend::{Autodiff, NdArray};
use burn::nn::conv::Conv2dConfig;
use burn::tensor::{Distribution, Tensor};
type B = Autodiff<NdArray>;
fn main() {
    let device = Default::default();
    let conv = Conv2dConfig::new([1, 16], [8, 8]).with_stride([4, 4]).init::<B>(&device);
    let x = Tensor::<B, 4>::random([2, 1, 86, 155], Distribution::Default, &device);
    let y = conv.forward(x);
    println!("{:?}", y.dims());
}
