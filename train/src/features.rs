//! A LeRobot dataset through the frozen backbone, once: every frame's two views become the
//! tokens the network sees (for `wide`, the side-by-side image's; for variants without the
//! auxiliary view, the primary's alone), every state and action is normalised with the
//! dataset's own statistics, and every task's text is tokenised. A training step then never
//! decodes an image or runs the backbone. With the pretrained backbone what is kept is the
//! encoders' output before the adapters ([`FrozenEncoder::PreAdapter`]): the adapters train
//! with the network.

use candle_core::Tensor;
use eatr_dataset::{decode_rgb8, Dataset};
use eatr_policy::net::backbone::side_by_side;
use eatr_policy::net::pretrained::PretrainedEncoders;
use eatr_policy::net::{Backbone, Image, NetConfig, Normalisation};

use crate::cache::{CacheCounts, EpisodeShape, FeatureCache};
use crate::checkpoint::{fingerprint, DatasetFingerprint};
use crate::samples::{EpisodeFeatures, SampleShape, TrainingSet};

/// The smallest standard deviation a dimension is scaled by: a joint the demonstrations
/// never move (the legs of the fixed-base simulation, the base's orientation) would
/// otherwise divide by zero.
pub const STD_FLOOR: f32 = 1e-2;

/// A dataset ready to train on.
pub struct Featurised {
    pub set: TrainingSet,
    /// The dataset's statistics, as the weights file carries them.
    pub normalisation: Normalisation,
    pub fingerprint: DatasetFingerprint,
    pub tasks: Vec<String>,
    /// What the feature cache gave and took (all zero without one).
    pub cache: CacheCounts,
    /// Why cached episode files were not used, one line each (they were replaced).
    pub cache_refusals: Vec<String>,
}

/// Mean and standard deviation (population) of each dimension, the std floored at
/// [`STD_FLOOR`].
fn mean_std<'a>(rows: impl Iterator<Item = &'a [f32]>, width: usize) -> (Vec<f32>, Vec<f32>) {
    let mut sum = vec![0f64; width];
    let mut sum_sq = vec![0f64; width];
    let mut n = 0f64;
    for row in rows {
        for (k, &v) in row.iter().enumerate() {
            sum[k] += f64::from(v);
            sum_sq[k] += f64::from(v) * f64::from(v);
        }
        n += 1.0;
    }
    let mean: Vec<f64> = sum.iter().map(|s| s / n.max(1.0)).collect();
    let std = sum_sq
        .iter()
        .zip(&mean)
        .map(|(sq, m)| ((sq / n.max(1.0) - m * m).max(0.0).sqrt() as f32).max(STD_FLOOR))
        .collect();
    (mean.iter().map(|&m| m as f32).collect(), std)
}

/// What a frame's views and a task's text go through once, before any step.
#[derive(Clone, Copy)]
pub enum FrozenEncoder<'a> {
    /// A whole frozen backbone: its tokens are what the network takes.
    Backbone(&'a dyn Backbone),
    /// The pretrained encoders without their adapters, which train with the network.
    PreAdapter(&'a PretrainedEncoders),
}

impl FrozenEncoder<'_> {
    /// Width of an image feature.
    pub fn image_width(&self) -> usize {
        match self {
            FrozenEncoder::Backbone(b) => b.width(),
            FrozenEncoder::PreAdapter(e) => e.image_width(),
        }
    }

    /// Width of a text feature.
    pub fn text_width(&self) -> usize {
        match self {
            FrozenEncoder::Backbone(b) => b.width(),
            FrozenEncoder::PreAdapter(e) => e.text_width(),
        }
    }

    fn image(&self, image: &Image<'_>) -> candle_core::Result<Tensor> {
        match self {
            FrozenEncoder::Backbone(b) => b.encode_image(image),
            FrozenEncoder::PreAdapter(e) => e.image_features(image),
        }
    }

    fn text(&self, text: &str) -> candle_core::Result<Tensor> {
        match self {
            FrozenEncoder::Backbone(b) => b.encode_text(text),
            FrozenEncoder::PreAdapter(e) => e.text_features(text),
        }
    }
}

fn tokens(backbone: FrozenEncoder<'_>, image: &Image<'_>) -> Result<(Vec<f32>, usize), String> {
    let t = backbone.image(image).map_err(|e| e.to_string())?;
    let n = t.dims().get(1).copied().unwrap_or(0);
    let flat = t
        .flatten_all()
        .and_then(|t| t.to_vec1::<f32>())
        .map_err(|e| e.to_string())?;
    Ok((flat, n))
}

/// What of a frame's two views the backbone encodes for a variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ViewLayout {
    /// The primary view alone (the variants without the auxiliary view).
    Primary,
    /// Each view on its own.
    PrimaryAndAuxiliary,
    /// One image of the two side by side (`wide`).
    SideBySide,
}

impl ViewLayout {
    pub fn of(net: &NetConfig) -> Self {
        match (net.variant.uses_auxiliary(), net.variant.wide_image()) {
            (_, true) => ViewLayout::SideBySide,
            (true, false) => ViewLayout::PrimaryAndAuxiliary,
            (false, false) => ViewLayout::Primary,
        }
    }

    /// Token sequences a frame gives.
    pub fn encoded_views(self) -> u64 {
        match self {
            ViewLayout::PrimaryAndAuxiliary => 2,
            ViewLayout::Primary | ViewLayout::SideBySide => 1,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            ViewLayout::Primary => "primary",
            ViewLayout::PrimaryAndAuxiliary => "primary+auxiliary",
            ViewLayout::SideBySide => "side-by-side",
        }
    }
}

/// Bytes the tokens of `frames` frames take in memory: `tokens_per_view` tokens of
/// `token_width` f32 values ([`FrozenEncoder::image_width`]) for each view the variant
/// encodes ([`ViewLayout::encoded_views`]).
pub fn feature_bytes(
    frames: u64,
    tokens_per_view: usize,
    token_width: usize,
    net: &NetConfig,
) -> u64 {
    frames * ViewLayout::of(net).encoded_views() * tokens_per_view as u64 * token_width as u64 * 4
}

/// Featurises every episode of `dataset` for the network `net`; `progress(frames_done,
/// frames_total)` after each episode. The tokens stay in memory: a dataset whose
/// [`feature_bytes`] exceed `max_feature_bytes` is refused before anything is read.
pub fn featurise(
    dataset: &Dataset,
    backbone: FrozenEncoder<'_>,
    net: &NetConfig,
    tokens_per_view: usize,
    max_feature_bytes: u64,
    cache: Option<&FeatureCache>,
    progress: impl FnMut(u64, u64),
) -> Result<Featurised, String> {
    featurise_with(
        dataset,
        backbone,
        net,
        tokens_per_view,
        max_feature_bytes,
        None,
        cache,
        progress,
    )
}

/// [`featurise`], normalised with `normalisation` when given (a held-out set is scaled as
/// the training set it is compared with) instead of the dataset's own statistics. With a
/// `cache` ([`FeatureCache`], made for this dataset and encoder) an episode whose tokens are
/// in it is read without its images, and every other one is written to it.
#[allow(clippy::too_many_arguments)]
pub fn featurise_with(
    dataset: &Dataset,
    backbone: FrozenEncoder<'_>,
    net: &NetConfig,
    tokens_per_view: usize,
    max_feature_bytes: u64,
    normalisation: Option<&Normalisation>,
    cache: Option<&FeatureCache>,
    mut progress: impl FnMut(u64, u64),
) -> Result<Featurised, String> {
    let needed = feature_bytes(
        dataset.summary().frames,
        tokens_per_view,
        backbone.image_width(),
        net,
    );
    if needed > max_feature_bytes {
        return Err(format!(
            "its {} frames' tokens would take {:.1} GiB of memory, over the limit of {:.1} GiB: \
             raise --max-feature-gib if the machine has the memory, or train on fewer episodes",
            dataset.summary().frames,
            needed as f64 / f64::from(1u32 << 30),
            max_feature_bytes as f64 / f64::from(1u32 << 30)
        ));
    }
    let spec = dataset.spec();
    if spec.state_names.len() != net.state_dim || spec.action_names.len() != net.action_dim {
        return Err(format!(
            "the dataset has {}-D states and {}-D actions, the network takes {} and {}",
            spec.state_names.len(),
            spec.action_names.len(),
            net.state_dim,
            net.action_dim
        ));
    }
    let summary = dataset.summary();
    if summary.frames == 0 {
        return Err("the dataset has no frames".into());
    }
    let (width_px, height_px) = (spec.image_width_px, spec.image_height_px);
    let (width, height) = (width_px as usize, height_px as usize);
    // One pass: the tokens do not depend on the statistics, so the states and actions are
    // kept raw and normalised once every episode has been read.
    let mut tasks: Vec<String> = Vec::new();
    let mut episodes = Vec::new();
    let mut done = 0u64;
    let mut token_count = None;
    let (mut counts, mut refusals) = (CacheCounts::default(), Vec::new());
    let layout = ViewLayout::of(net);
    for meta in dataset.episodes() {
        let shape = EpisodeShape {
            frames: meta.length,
            views: layout.encoded_views(),
            tokens: tokens_per_view as u64,
            width: backbone.image_width() as u64,
        };
        let cached = match cache.map(|c| c.read(meta.episode_index, shape)) {
            Some(Ok(tokens)) => tokens,
            Some(Err(reason)) => {
                counts.refused += 1;
                refusals.push(reason);
                None
            }
            None => None,
        };
        let episode = dataset
            .read_episode(meta.episode_index, cached.is_none())
            .map_err(|e| e.to_string())?;
        let task = match tasks.iter().position(|t| *t == episode.task) {
            Some(k) => k,
            None => {
                tasks.push(episode.task.clone());
                tasks.len() - 1
            }
        };
        let mut features = EpisodeFeatures {
            task,
            primary: Vec::new(),
            auxiliary: Vec::new(),
            states: Vec::new(),
            actions: Vec::new(),
        };
        match cached {
            Some((primary, auxiliary)) => {
                if primary.len() != episode.frames.len() {
                    return Err(format!(
                        "episode {}: {} frames, its cached tokens {}",
                        meta.episode_index,
                        episode.frames.len(),
                        primary.len()
                    ));
                }
                token_count.get_or_insert(tokens_per_view);
                features.primary = primary;
                features.auxiliary = auxiliary;
                counts.read += 1;
            }
            None => {
                for (t, frame) in episode.frames.iter().enumerate() {
                    let what = |view: &str| {
                        format!("episode {} frame {t} {view} view", meta.episode_index)
                    };
                    let decode = |png: &[u8], view: &str| {
                        decode_rgb8(png, width_px, height_px)
                            .map_err(|e| format!("{}: {e}", what(view)))
                    };
                    let (left, right) = (
                        decode(&frame.left_png, "left")?,
                        decode(&frame.right_png, "right")?,
                    );
                    let primary = Image::new(width, height, &left).ok_or_else(|| what("left"))?;
                    let auxiliary =
                        Image::new(width, height, &right).ok_or_else(|| what("right"))?;
                    let (m, n) = if layout == ViewLayout::SideBySide {
                        let wide = side_by_side(&primary, &auxiliary);
                        let image = Image::new(width, height, &wide).ok_or_else(|| what("wide"))?;
                        tokens(backbone, &image)?
                    } else {
                        tokens(backbone, &primary)?
                    };
                    // Every view has the spec's size; TrainingSet::new checks every frame's width.
                    token_count.get_or_insert(n);
                    features.primary.push(m);
                    if layout == ViewLayout::PrimaryAndAuxiliary {
                        features.auxiliary.push(tokens(backbone, &auxiliary)?.0);
                    }
                }
                // A cache file holds `tokens_per_view` tokens a view: tokens of another
                // count (a backbone that disagrees with its own count) are not kept.
                if let Some(cache) = cache.filter(|_| token_count == Some(tokens_per_view)) {
                    cache.write(
                        meta.episode_index,
                        &features.primary,
                        &features.auxiliary,
                        shape,
                    )?;
                    counts.written += 1;
                }
            }
        }
        for frame in episode.frames {
            features.states.push(frame.state);
            features.actions.push(frame.action);
        }
        done += features.states.len() as u64;
        progress(done, summary.frames);
        episodes.push(features);
    }
    let (state_mean, state_std, action_mean, action_std) = match normalisation {
        Some(n) => {
            if n.state_mean.len() != net.state_dim || n.action_mean.len() != net.action_dim {
                return Err(format!(
                    "the given normalisation is for {}-D states and {}-D actions, the network \
                     takes {} and {}",
                    n.state_mean.len(),
                    n.action_mean.len(),
                    net.state_dim,
                    net.action_dim
                ));
            }
            (
                n.state_mean.clone(),
                n.state_std.clone(),
                n.action_mean.clone(),
                n.action_std.clone(),
            )
        }
        None => {
            let (state_mean, state_std) = mean_std(
                episodes
                    .iter()
                    .flat_map(|e| e.states.iter().map(Vec::as_slice)),
                net.state_dim,
            );
            let (action_mean, action_std) = mean_std(
                episodes
                    .iter()
                    .flat_map(|e| e.actions.iter().map(Vec::as_slice)),
                net.action_dim,
            );
            (state_mean, state_std, action_mean, action_std)
        }
    };
    let normalise = |rows: &mut [Vec<f32>], mean: &[f32], std: &[f32]| {
        for row in rows {
            for (v, (m, s)) in row.iter_mut().zip(mean.iter().zip(std)) {
                *v = (*v - m) / s;
            }
        }
    };
    for episode in &mut episodes {
        normalise(&mut episode.states, &state_mean, &state_std);
        normalise(&mut episode.actions, &action_mean, &action_std);
    }
    let normalisation = Normalisation {
        state_mean,
        state_std,
        action_mean,
        action_std,
    };
    let texts = tasks
        .iter()
        .map(|task| backbone.text(task).map_err(|e| e.to_string()))
        .collect::<Result<Vec<_>, _>>()?;
    let shape = SampleShape {
        tokens: token_count.unwrap_or(0),
        token_width: backbone.image_width(),
        text_width: backbone.text_width(),
        history: net.history,
        horizon: net.horizon,
        state_dim: net.state_dim,
        action_dim: net.action_dim,
    };
    let fingerprint = fingerprint(
        episodes.len() as u64,
        episodes.iter().flat_map(|e| {
            e.states
                .iter()
                .zip(&e.actions)
                .map(|(s, a)| (s.as_slice(), a.as_slice()))
        }),
    );
    let set = TrainingSet::new(shape, episodes, texts)?;
    Ok(Featurised {
        set,
        normalisation,
        fingerprint,
        tasks,
        cache: counts,
        cache_refusals: refusals,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statistics_floor_a_dimension_that_never_moves() {
        let rows = [vec![1.0f32, 5.0], vec![3.0, 5.0]];
        let (mean, std) = mean_std(rows.iter().map(|r| r.as_slice()), 2);
        assert_eq!(mean, [2.0, 5.0]);
        assert_eq!(std, [1.0, STD_FLOOR]);
    }
}
