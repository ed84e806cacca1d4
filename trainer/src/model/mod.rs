//! The seed paper's networks (its appendix, tables "Track 1" and "Track 2"), each an encoder of
//! the `[batch, 1, 86, 155]` frame, an optional GLU block, and a Gaussian policy head and a
//! value head.

mod conv;
mod conv_kernel;
mod glu;
pub mod init;
mod nature;
mod norm;
mod resnet;
mod simple;

use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Initializer, Linear};
use burn::prelude::*;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

pub use conv::{StridedConv, StridedConvConfig};
pub use glu::{Glu, GluConfig, GluStart, NEAR_IDENTITY_GATE_BIAS, NEAR_IDENTITY_SHIFT};
pub use nature::{NatureCnn, NatureCnnConfig};
pub use norm::{
    pixel_stats, standardise_locally, unit_stats, NormScope, ObsNorm, FRAME_VARIANCE_FLOOR,
    LOCAL_WINDOW,
};
pub use resnet::{ResNetGlu, ResNetGluConfig};
pub use simple::{SimpleCnn, SimpleCnnConfig};

/// Which network (`forage-train --model`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ModelKind {
    /// Conv 8×8/4 → 16, conv 4×4/2 → 32, LeakyReLU 0.2, FC 256.
    Simple,
    /// `simple` with running observation normalisation (phase 1 of the seed's recipe).
    SimpleNorm,
    /// `simple` with the GLU block.
    SimpleGlu,
    /// `simple`, GLU and normalisation: the seed's Track 1 model (the default).
    SimpleGluNorm,
    /// The 16-convolution residual network with GLU gating (Track 2): 17.0M parameters (the
    /// seed states 17.8M; see `model/resnet.rs`).
    ResnetGlu,
    /// The ML-Agents starter kit's NatureCNN baseline.
    Nature,
}

impl ModelKind {
    /// Every model, in `forage-train models` order.
    pub const ALL: [ModelKind; 6] = [
        ModelKind::Simple,
        ModelKind::SimpleNorm,
        ModelKind::SimpleGlu,
        ModelKind::SimpleGluNorm,
        ModelKind::ResnetGlu,
        ModelKind::Nature,
    ];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Simple => "simple",
            ModelKind::SimpleNorm => "simple-norm",
            ModelKind::SimpleGlu => "simple-glu",
            ModelKind::SimpleGluNorm => "simple-glu-norm",
            ModelKind::ResnetGlu => "resnet-glu",
            ModelKind::Nature => "nature",
        }
    }

    /// Whether frames go through running normalisation before the network.
    pub fn normalises(self) -> bool {
        matches!(self, ModelKind::SimpleNorm | ModelKind::SimpleGluNorm)
    }

    /// Whether the features pass the GLU block of the Track 1 table.
    pub fn has_glu(self) -> bool {
        matches!(self, ModelKind::SimpleGlu | ModelKind::SimpleGluNorm)
    }
}

/// The policy network: what to build.
#[derive(Config, Debug)]
pub struct PolicyConfig {
    /// The network.
    pub kind: ModelKind,
    /// Frame rows. Default 86.
    #[config(default = 86)]
    pub height: usize,
    /// Frame columns. Default 155.
    #[config(default = 155)]
    pub width: usize,
    /// Width of the feature vector the heads read. Default 256.
    #[config(default = 256)]
    pub hidden: usize,
    /// Action dimensions (`[strafe, forward, yaw]`). Default 3.
    #[config(default = 3)]
    pub action_dims: usize,
    /// Initial log standard deviation of the Gaussian policy. Default 0.
    #[config(default = 0.0)]
    pub init_log_std: f64,
    /// Seed of the initial weights. Default 0.
    #[config(default = 0)]
    pub seed: u64,
}

/// The frame encoder of a [`ModelKind`].
// The variants hold parameter handles, not weights: the size difference is a few KB, once.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum Encoder<B: Backend> {
    /// The Track 1 two-convolution network.
    Simple(SimpleCnn<B>),
    /// The Track 2 residual network (its GLU layers included).
    Resnet(ResNetGlu<B>),
    /// NatureCNN.
    Nature(NatureCnn<B>),
}

/// Encoder, optional GLU block, policy mean and value heads, and the learned log-std.
#[derive(Module, Debug)]
pub struct Policy<B: Backend> {
    encoder: Encoder<B>,
    glu: Option<Glu<B>>,
    policy_head: Linear<B>,
    value_head: Linear<B>,
    /// State-independent log standard deviation, one per action dimension.
    pub log_std: Param<Tensor<B, 1>>,
}

/// A linear layer with orthogonal weights of `gain` and zero bias (CleanRL's `layer_init`).
pub(crate) fn orthogonal<B: Backend>(
    d_in: usize,
    d_out: usize,
    gain: f64,
    device: &B::Device,
    rng: &mut Pcg64Mcg,
) -> Linear<B> {
    // burn keeps the weight as [d_in, d_out]: the transpose of PyTorch's, as orthogonal.
    let weight = init::orthogonal_matrix(d_in, d_out, gain, rng);
    Linear {
        weight: Param::from_tensor(Tensor::from_data(
            TensorData::new(weight, [d_in, d_out]),
            device,
        )),
        bias: Some(Param::from_tensor(Tensor::zeros([d_out], device))),
    }
}

/// A convolution with orthogonal weights of gain √2 (over `[out, in·k·k]`) and zero bias.
pub(crate) fn orthogonal_conv<B: Backend>(
    config: Conv2dConfig,
    device: &B::Device,
    rng: &mut Pcg64Mcg,
) -> Conv2d<B> {
    let [c_in, c_out] = config.channels;
    let [kh, kw] = config.kernel_size;
    let mut conv = config
        .with_bias(false)
        .with_initializer(Initializer::Zeros)
        .init(device);
    let weight = init::orthogonal_matrix(c_out, c_in * kh * kw, RELU_GAIN, rng);
    conv.weight = Param::from_tensor(Tensor::from_data(
        TensorData::new(weight, [c_out, c_in, kh, kw]),
        device,
    ));
    conv.bias = Some(Param::from_tensor(Tensor::zeros([c_out], device)));
    conv
}

/// The policy head's orthogonal gain (CleanRL's 0.01: every action mean starts near 0).
pub const POLICY_HEAD_GAIN: f64 = 0.01;

/// Where a forward pass shows its intermediate layers, each flattened to `[batch, features]`
/// under its name (Track 2's readout taps them; `None` everywhere else, where it costs
/// nothing).
pub type LayerTap<'a, B> = Option<&'a mut dyn FnMut(&str, Tensor<B, 2>)>;

/// Shows `x` `[batch, c, h, w]` to the tap as `name`.
pub(crate) fn tap4<B: Backend>(tap: &mut LayerTap<'_, B>, name: &str, x: &Tensor<B, 4>) {
    if let Some(f) = tap {
        f(name, x.clone().flatten(1, 3));
    }
}

/// Shows `x` `[batch, features]` to the tap as `name`.
pub(crate) fn tap2<B: Backend>(tap: &mut LayerTap<'_, B>, name: &str, x: &Tensor<B, 2>) {
    if let Some(f) = tap {
        f(name, x.clone());
    }
}

/// √2, the gain of layers followed by a (leaky) rectifier.
pub(crate) const RELU_GAIN: f64 = std::f64::consts::SQRT_2;

impl PolicyConfig {
    /// Builds the network with orthogonal weights: policy head gain 0.01, value head 1.
    pub fn init<B: Backend>(&self, device: &B::Device) -> Policy<B> {
        let rng = &mut init::rng(self.seed);
        let frame = [self.height, self.width];
        let encoder = match self.kind {
            ModelKind::ResnetGlu => {
                Encoder::Resnet(ResNetGluConfig::new(frame, self.hidden).init(device, rng))
            }
            ModelKind::Nature => {
                Encoder::Nature(NatureCnnConfig::new(frame, self.hidden).init(device, rng))
            }
            _ => Encoder::Simple(SimpleCnnConfig::new(frame, self.hidden).init(device, rng)),
        };
        let glu = self
            .kind
            .has_glu()
            .then(|| GluConfig::new(self.hidden).init(device, rng));
        let log_std = Tensor::full([self.action_dims], self.init_log_std, device);
        Policy {
            encoder,
            glu,
            policy_head: orthogonal(self.hidden, self.action_dims, POLICY_HEAD_GAIN, device, rng),
            value_head: orthogonal(self.hidden, 1, 1.0, device, rng),
            log_std: Param::from_tensor(log_std),
        }
    }
}

impl<B: Backend> Policy<B> {
    /// This network with the weights of `from` wherever the two have the same part: the
    /// encoder, the GLU block (when both have one), both heads and the log-std. Phase 2 of
    /// the seed's Track 1 recipe: `simple-norm` trained first, then `simple-glu-norm` from it
    /// with a new GLU block, started as `glu_start` says. Returns the network and the names
    /// of the parts taken.
    ///
    /// # Errors
    /// When the encoders differ (another family, frame size or width): nothing would carry.
    pub fn adopt(
        self,
        mine: &PolicyConfig,
        from: Policy<B>,
        theirs: &PolicyConfig,
        glu_start: GluStart,
    ) -> Result<(Policy<B>, Vec<&'static str>), String> {
        let family = |k: ModelKind| match k {
            ModelKind::ResnetGlu => "resnet",
            ModelKind::Nature => "nature",
            _ => "simple",
        };
        let shape = |c: &PolicyConfig| (family(c.kind), c.height, c.width, c.hidden, c.action_dims);
        if shape(mine) != shape(theirs) {
            return Err(format!(
                "{} cannot start from {}: expected the same encoder (family, frame, width,                  actions), got {:?} and {:?}",
                mine.kind.name(),
                theirs.kind.name(),
                shape(mine),
                shape(theirs)
            ));
        }
        let mut taken = vec!["encoder", "policy head", "value head", "log-std"];
        let glu = match (self.glu, from.glu, glu_start) {
            (Some(_), Some(theirs), _) => {
                taken.insert(1, "GLU block");
                Some(theirs)
            }
            (Some(mine), None, GluStart::NearIdentity) => {
                taken.push("GLU block started near the identity");
                Some(GluConfig::new(mine.width()).init_near_identity(&from.log_std.val().device()))
            }
            (mine, _, _) => mine,
        };
        let policy = Policy {
            encoder: from.encoder,
            glu,
            policy_head: from.policy_head,
            value_head: from.value_head,
            log_std: from.log_std,
        };
        Ok((policy, taken))
    }

    /// The features the heads read, `[batch, hidden]`: the encoder, then the GLU block when
    /// there is one; every intermediate layer shown to `tap` on the way (the visual
    /// encoder's, named as its module names them, then `_body_endoder`, the GLU output).
    pub fn features(&self, frames: Tensor<B, 4>, tap: &mut LayerTap<'_, B>) -> Tensor<B, 2> {
        let features = match &self.encoder {
            Encoder::Simple(e) => e.forward_tapped(frames, tap),
            Encoder::Resnet(e) => e.forward_tapped(frames, tap),
            Encoder::Nature(e) => e.forward_tapped(frames, tap),
        };
        match &self.glu {
            Some(glu) => {
                let out = glu.forward(features);
                tap2(tap, "_body_endoder", &out);
                out
            }
            None => features,
        }
    }

    /// The action means of [`forward`](Self::forward) as ONNX operators on normalised frames
    /// `x`, named as ML-Agents names an actor: the encoder at
    /// `network_body.observation_encoder.processors.0`, the GLU block (when there is one) at
    /// `network_body._body_endoder.seq_layers`, the mean at
    /// `action_model._continuous_distribution.mu`. The value head is not exported (ML-Agents
    /// exports the actor only).
    pub(crate) fn onnx_mean(&self, g: &mut crate::onnx::Graph, x: &str) -> String {
        use crate::onnx::Scope;
        let body = Scope::root().child("network_body");
        let processor = body.child("observation_encoder").child("processors.0");
        let features = match &self.encoder {
            Encoder::Simple(e) => e.onnx(g, &processor, x),
            Encoder::Resnet(e) => e.onnx(g, &processor, x),
            Encoder::Nature(e) => e.onnx(g, &processor, x),
        };
        let features = match &self.glu {
            Some(glu) => glu.onnx(
                g,
                &body.child("_body_endoder").child("seq_layers"),
                &features,
            ),
            None => features,
        };
        let mu = Scope::root()
            .child("action_model")
            .child("_continuous_distribution")
            .child("mu");
        g.linear(&mu, &features, &self.policy_head)
    }

    /// This network with its policy head's weights times `factor` (an untrained network
    /// whose actions are not all near 0: `forage-train init --policy-head-gain`).
    pub fn scale_policy_head(mut self, factor: f64) -> Self {
        let weight = self.policy_head.weight.val().mul_scalar(factor).detach();
        self.policy_head.weight = Param::from_tensor(weight);
        self
    }

    /// Action means `[batch, 3]` and values `[batch]` of frames `[batch, 1, 86, 155]`
    /// (already scaled or normalised).
    pub fn forward(&self, frames: Tensor<B, 4>) -> (Tensor<B, 2>, Tensor<B, 1>) {
        let features = self.features(frames, &mut None); // [batch, hidden]
        let mean = self.policy_head.forward(features.clone()); // [batch, 3]
        let value = self.value_head.forward(features).squeeze_dim::<1>(1); // [batch]
        (mean, value)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::NdArray;
    use rand::{Rng, SeedableRng};

    type B = NdArray;

    fn values(t: Tensor<B, 1>) -> Vec<f32> {
        t.into_data().to_vec().unwrap()
    }

    #[test]
    fn phase_two_takes_the_shared_parts_and_keeps_its_new_glu() {
        let device = Default::default();
        let (c1, c2) = (
            PolicyConfig::new(ModelKind::SimpleNorm).with_seed(1),
            PolicyConfig::new(ModelKind::SimpleGluNorm).with_seed(2),
        );
        let (phase1, phase2) = (c1.init::<B>(&device), c2.init::<B>(&device));
        let z = Tensor::<B, 2>::ones([1, 256], &device);
        let glu_out =
            |p: &Policy<B>| values(p.glu.as_ref().unwrap().forward(z.clone()).flatten(0, 1));
        let glu_before = glu_out(&phase2);
        let head = values(phase1.policy_head.weight.val().flatten(0, 1));
        let x = Tensor::<B, 4>::ones([2, 1, 86, 155], &device);
        let features = match &phase1.encoder {
            Encoder::Simple(e) => e.forward(x.clone()),
            _ => unreachable!(),
        };
        let (adopted, taken) = phase2.adopt(&c2, phase1, &c1, GluStart::Fresh).unwrap();
        assert_eq!(
            taken,
            ["encoder", "policy head", "value head", "log-std"],
            "no GLU in phase 1"
        );
        let Encoder::Simple(e) = &adopted.encoder else {
            unreachable!()
        };
        let same = (e.forward(x) - features).abs().max().into_scalar();
        assert_eq!(same, 0.0, "the encoder is phase 1's");
        assert_eq!(values(adopted.policy_head.weight.val().flatten(0, 1)), head);
        assert_eq!(
            glu_out(&adopted),
            glu_before,
            "the GLU block is phase 2's own"
        );

        let resnet = PolicyConfig::new(ModelKind::ResnetGlu);
        let err = resnet
            .init::<B>(&device)
            .adopt(&resnet, c1.init::<B>(&device), &c1, GluStart::Fresh)
            .unwrap_err();
        assert!(err.contains("cannot start from simple-norm"), "{err}");
    }

    #[test]
    fn a_glu_block_started_near_the_identity_keeps_phase_1s_actions() {
        type B = NdArray;
        let device = Default::default();
        let c1 = PolicyConfig::new(ModelKind::SimpleNorm).with_seed(4);
        let c2 = PolicyConfig::new(ModelKind::SimpleGluNorm).with_seed(5);
        let phase1 = c1.init::<B>(&device).scale_policy_head(100.0);
        let mut rng = Pcg64Mcg::seed_from_u64(9);
        let frames: Vec<f32> = (0..8 * 86 * 155)
            .map(|_| rng.random_range(-1.5..1.5))
            .collect();
        let x = Tensor::<B, 4>::from_data(TensorData::new(frames, [8, 1, 86, 155]), &device);
        let means = |p: &Policy<B>| values(p.forward(x.clone()).0.flatten(0, 1));
        let before = means(&phase1);
        let distance = |start| {
            let (adopted, taken) = c2
                .init::<B>(&device)
                .adopt(&c2, phase1.clone(), &c1, start)
                .unwrap();
            let after = means(&adopted);
            let d = before
                .iter()
                .zip(&after)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f32>();
            (d.sqrt(), taken)
        };
        let size = before.iter().map(|a| a * a).sum::<f32>().sqrt();
        let (near, taken) = distance(GluStart::NearIdentity);
        let (fresh, _) = distance(GluStart::Fresh);
        assert!(
            taken.contains(&"GLU block started near the identity"),
            "{taken:?}"
        );
        assert!(size > 0.1, "the actions are not all 0: {size}");
        assert!(
            near < 0.1 * size,
            "near identity moves the means by {near} of {size}"
        );
        assert!(
            fresh > 0.5 * size,
            "fresh weights move them by {fresh} of {size}"
        );
    }

    #[test]
    fn the_track_1_model_has_the_papers_layers_and_parameter_count() {
        let device = Default::default();
        let model = PolicyConfig::new(ModelKind::SimpleGluNorm).init::<B>(&device);
        // The paper's rows: conv1 1,040, conv2 8,224, FC1 (32·9·18 → 256) 1,327,360, three
        // GLU layers of 65,792, heads 771 + 257 (its stated total, 1,395,256, is not their
        // sum). On 86×155 the map is 32·9·17, so FC1 has 4,896·256 + 256; the log-std adds 3.
        let fc1 = 4896 * 256 + 256;
        assert_eq!(
            model.num_params(),
            1_040 + 8_224 + fc1 + 3 * 65_792 + 771 + 257 + 3
        );
        let (mean, value) = model.forward(Tensor::zeros([2, 1, 86, 155], &device));
        assert_eq!(mean.dims(), [2, 3]);
        assert_eq!(value.dims(), [2]);
    }

    #[test]
    fn every_model_runs_on_a_frame_batch() {
        let device = Default::default();
        for kind in ModelKind::ALL {
            if kind == ModelKind::ResnetGlu {
                continue; // its own test: large
            }
            let model = PolicyConfig::new(kind).init::<B>(&device);
            let (mean, value) = model.forward(Tensor::zeros([3, 1, 86, 155], &device));
            assert_eq!((mean.dims(), value.dims()), ([3, 3], [3]), "{kind:?}");
        }
    }

    #[test]
    fn the_track_2_model_is_about_17_8_million_parameters() {
        let device = Default::default();
        let model = PolicyConfig::new(ModelKind::ResnetGlu).init::<B>(&device);
        let n = model.num_params();
        // 17.0M by our reading of the table (see resnet.rs); the paper states 17.87M.
        assert!((16_500_000..18_500_000).contains(&n), "{n}");
        let (mean, _) = model.forward(Tensor::zeros([1, 1, 86, 155], &device));
        assert_eq!(mean.dims(), [1, 3]);
    }
}
