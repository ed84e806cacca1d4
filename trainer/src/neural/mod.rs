//! Track 2: how well a model's visual encoder predicts mouse visual-cortex activity, scored as
//! the organisers' benchmark scores it (`shared/DESIGN.md`, "Neural alignment").
//!
//! Per session: blacked-out bins dropped; every intermediate layer of the encoder (batches of
//! 128 frames) flattened; 5 contiguous folds; per fold a sparse random projection to
//! k = ceil(4·ln(n_train)/0.2²), ridge α = 1 with an intercept, predictions and held-out
//! spikes smoothed by a 20-bin boxcar, Pearson r per neuron averaged over folds. The best
//! layer of each session by mean r; the score is the mean r of all neurons of all sessions
//! pooled.

mod readout;
mod session;
mod synth;

use std::collections::BTreeMap;
use std::time::Instant;

use burn::prelude::*;

pub use readout::{
    boxcar_same, fold_range, pearson, projection_dims, LayerReadout, LayerScore, ReadoutConfig,
    SparseProjection,
};
pub use session::{Session, SessionError, F16};
pub use synth::{synthesize, SynthConfig, SynthError};

use crate::model::{ObsNorm, Policy};

/// Frames per forward pass (the organisers' batch).
pub const BATCH: usize = 128;

/// One session's scores.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SessionScore {
    /// The file.
    pub session: String,
    /// Kept bins and neurons.
    pub bins: usize,
    /// Neurons.
    pub neurons: usize,
    /// Every layer, in the encoder's order.
    pub layers: Vec<LayerScore>,
    /// The best layer's name.
    pub best_layer: String,
    /// Its mean r.
    pub best_mean_r: f64,
    /// Seconds for the whole session.
    pub seconds: f64,
    /// Of which in the forward passes and the layers' copies out of them (the rest is the
    /// layers' readouts, each timed in its `seconds`).
    pub forward_seconds: f64,
}

/// All sessions' scores.
#[derive(Clone, Debug, serde::Serialize)]
pub struct NeuralScore {
    /// Per session.
    pub sessions: Vec<SessionScore>,
    /// The mean r over all neurons of all sessions (each at its session's best layer).
    pub score: f64,
    /// Neurons pooled.
    pub neurons: usize,
}

/// Runs the encoder of `policy` (frames scaled as `norm` says) over `session`'s kept bins and
/// scores every layer whose name `keep` accepts. `progress(done, total)` after each batch.
pub fn score_session<B: Backend>(
    policy: &Policy<B>,
    norm: &ObsNorm,
    session: &Session,
    config: &ReadoutConfig,
    keep: &dyn Fn(&str) -> bool,
    progress: &mut dyn FnMut(usize, usize),
    device: &B::Device,
) -> SessionScore {
    let started = Instant::now();
    let kept = session.kept();
    let spikes = session.kept_spikes(); // [T_kept, N]
    let (bins, neurons) = spikes.dim();
    let [_, _, h, w] = session.frames.shape().try_into().expect("4-D frames");
    let mut readouts: BTreeMap<usize, LayerReadout> = BTreeMap::new();
    let mut readout_seconds = 0.0;
    for (batch_index, chunk) in kept.chunks(BATCH).enumerate() {
        let start = batch_index * BATCH;
        let mut data = vec![0.0f32; chunk.len() * h * w];
        for (out, &t) in data.chunks_exact_mut(h * w).zip(chunk) {
            // A session's frames are pixel / 255; a file in Fortran order is copied.
            let frame = session.frames.index_axis(ndarray::Axis(0), t);
            let frame: std::borrow::Cow<[f32]> = match frame.as_slice() {
                Some(contiguous) => contiguous.into(),
                None => frame.iter().copied().collect::<Vec<_>>().into(),
            };
            norm.convert_unit(&frame, [h, w], out);
        }
        let x = Tensor::<B, 4>::from_data(TensorData::new(data, [chunk.len(), 1, h, w]), device);
        let mut layer = 0;
        let mut tap = |name: &str, t: Tensor<B, 2>| {
            let i = layer;
            layer += 1;
            if !keep(name) {
                return;
            }
            let features = t.dims()[1];
            let values: Vec<f32> = t.into_data().convert::<f32>().to_vec().expect("f32 layer");
            let readout = readouts
                .entry(i)
                .or_insert_with(|| LayerReadout::new(name, features, bins, neurons, config));
            let fed = Instant::now();
            readout.feed(start..start + chunk.len(), &values, &spikes);
            readout_seconds += fed.elapsed().as_secs_f64();
        };
        let _ = policy.features(x, &mut Some(&mut tap));
        progress(start + chunk.len(), bins);
    }
    let forward_seconds = started.elapsed().as_secs_f64() - readout_seconds;
    let layers: Vec<LayerScore> = readouts.into_values().map(|r| r.finish(&spikes)).collect();
    let best = layers
        .iter()
        .enumerate()
        .fold(None::<(usize, f64)>, |best, (i, l)| match best {
            Some((_, r)) if r >= l.mean_r => best,
            _ => Some((i, l.mean_r)),
        });
    let (best_layer, best_mean_r) =
        best.map_or((String::new(), 0.0), |(i, r)| (layers[i].layer.clone(), r));
    SessionScore {
        session: session.path.display().to_string(),
        bins,
        neurons,
        layers,
        best_layer,
        best_mean_r,
        seconds: started.elapsed().as_secs_f64(),
        forward_seconds,
    }
}

/// The pooled score: every neuron of every session at its session's best layer.
pub fn pool(sessions: Vec<SessionScore>) -> NeuralScore {
    let mut sum = 0.0;
    let mut neurons = 0;
    for s in &sessions {
        if let Some(best) = s.layers.iter().find(|l| l.layer == s.best_layer) {
            sum += best.per_neuron.iter().sum::<f64>();
            neurons += best.per_neuron.len();
        }
    }
    NeuralScore {
        sessions,
        score: if neurons > 0 {
            sum / neurons as f64
        } else {
            0.0
        },
        neurons,
    }
}
