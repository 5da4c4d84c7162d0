//! The training set in memory: per frame the frozen backbone's tokens of both views (computed
//! once: the backbone is frozen, so a step never runs it), the normalised state and action,
//! and per task its text tokens; and the batches a step trains on.
//!
//! A sample is frame `t` of an episode: the state history is the K states ending at `t`
//! (before the episode's start the first state stands in, as the policy role does until K
//! ticks have passed) and the target chunk the H actions from `t` on (past the episode's end
//! the last action repeats: the robot holds where the demonstration ended).

use candle_core::{Device, Result, Tensor};

/// One episode's frames, already through the backbone and normalised.
#[derive(Debug, Clone)]
pub struct EpisodeFeatures {
    /// Index into [`TrainingSet::texts`].
    pub task: usize,
    /// Per frame, the primary view's tokens `(N, d)` row-major.
    pub primary: Vec<Vec<f32>>,
    /// Per frame, the auxiliary view's tokens; empty when the variant does not use them
    /// (the primary tokens stand in, as in the policy).
    pub auxiliary: Vec<Vec<f32>>,
    /// Per frame, the normalised state.
    pub states: Vec<Vec<f32>>,
    /// Per frame, the normalised action.
    pub actions: Vec<Vec<f32>>,
}

impl EpisodeFeatures {
    pub fn len(&self) -> usize {
        self.states.len()
    }

    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }
}

/// The shapes every sample shares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleShape {
    /// Visual tokens per view, N.
    pub tokens: usize,
    /// Width of a visual token: d, or the encoder's channels when adapters map them to d.
    pub token_width: usize,
    /// Width of a text token: d, or the text encoder's when an adapter maps it to d.
    pub text_width: usize,
    /// K.
    pub history: usize,
    /// H.
    pub horizon: usize,
    pub state_dim: usize,
    pub action_dim: usize,
}

/// Every sample of a dataset.
#[derive(Debug, Clone)]
pub struct TrainingSet {
    shape: SampleShape,
    episodes: Vec<EpisodeFeatures>,
    /// Per task, its text tokens `(1, N_L, d)`.
    texts: Vec<Tensor>,
    /// (episode, frame) of sample i.
    index: Vec<(usize, usize)>,
}

/// A batch's tensors, one task (text length) throughout.
#[derive(Debug, Clone)]
pub struct Batch {
    pub m: Tensor,
    pub a: Tensor,
    pub l: Tensor,
    pub s: Tensor,
    pub actions: Tensor,
}

impl TrainingSet {
    /// Checks every width against `shape`; names the episode and frame that disagrees.
    pub fn new(
        shape: SampleShape,
        episodes: Vec<EpisodeFeatures>,
        texts: Vec<Tensor>,
    ) -> std::result::Result<Self, String> {
        let tokens = shape.tokens * shape.token_width;
        for (e, ep) in episodes.iter().enumerate() {
            if ep.is_empty() {
                return Err(format!("episode {e} has no frames"));
            }
            if ep.task >= texts.len() {
                return Err(format!("episode {e}: task {} has no text tokens", ep.task));
            }
            let lens = [ep.primary.len(), ep.actions.len()];
            if lens.iter().any(|&n| n != ep.len())
                || !(ep.auxiliary.is_empty() || ep.auxiliary.len() == ep.len())
            {
                return Err(format!(
                    "episode {e}: frames, views and actions differ in count"
                ));
            }
            for t in 0..ep.len() {
                let widths = [
                    (ep.primary[t].len(), tokens, "primary tokens"),
                    (ep.states[t].len(), shape.state_dim, "state"),
                    (ep.actions[t].len(), shape.action_dim, "action"),
                ];
                for (got, want, what) in widths {
                    if got != want {
                        return Err(format!(
                            "episode {e} frame {t}: {what} has {got} values, expected {want}"
                        ));
                    }
                }
                if !ep.auxiliary.is_empty() && ep.auxiliary[t].len() != tokens {
                    return Err(format!(
                        "episode {e} frame {t}: auxiliary tokens have {} values, expected {tokens}",
                        ep.auxiliary[t].len()
                    ));
                }
            }
        }
        for (k, text) in texts.iter().enumerate() {
            let dims = text.dims();
            if dims.len() != 3 || dims[0] != 1 || dims[2] != shape.text_width {
                return Err(format!(
                    "task {k}: text tokens have shape {dims:?}, expected (1, N_L, {})",
                    shape.text_width
                ));
            }
        }
        let index = episodes
            .iter()
            .enumerate()
            .flat_map(|(e, ep)| (0..ep.len()).map(move |t| (e, t)))
            .collect();
        Ok(Self {
            shape,
            episodes,
            texts,
            index,
        })
    }

    pub fn len(&self) -> usize {
        self.index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    pub fn shape(&self) -> SampleShape {
        self.shape
    }

    pub fn episodes(&self) -> &[EpisodeFeatures] {
        &self.episodes
    }

    /// The task of sample `i`.
    pub fn task_of(&self, i: usize) -> usize {
        self.episodes[self.index[i].0].task
    }

    /// The batch of samples `samples` (all of one task).
    pub fn batch(&self, samples: &[usize], device: &Device) -> Result<Batch> {
        let SampleShape {
            tokens,
            token_width,
            history,
            horizon,
            state_dim,
            action_dim,
            ..
        } = self.shape;
        let b = samples.len();
        let task = samples.first().map(|&i| self.task_of(i)).unwrap_or(0);
        if samples.iter().any(|&i| self.task_of(i) != task) {
            candle_core::bail!("a batch must be of one task");
        }
        let mut m = Vec::with_capacity(b * tokens * token_width);
        let mut a = Vec::with_capacity(b * tokens * token_width);
        let mut s = Vec::with_capacity(b * history * state_dim);
        let mut actions = Vec::with_capacity(b * horizon * action_dim);
        for &i in samples {
            let (e, t) = self.index[i];
            let ep = &self.episodes[e];
            m.extend_from_slice(&ep.primary[t]);
            a.extend_from_slice(if ep.auxiliary.is_empty() {
                &ep.primary[t]
            } else {
                &ep.auxiliary[t]
            });
            for k in 0..history {
                // Oldest first: s_{t-K+1} .. s_t, the first state standing in before 0.
                let frame = (t + k + 1).saturating_sub(history);
                s.extend_from_slice(&ep.states[frame]);
            }
            for k in 0..horizon {
                let frame = (t + k).min(ep.len() - 1);
                actions.extend_from_slice(&ep.actions[frame]);
            }
        }
        let l = self.texts[task].repeat((b, 1, 1))?;
        Ok(Batch {
            m: Tensor::from_vec(m, (b, tokens, token_width), device)?,
            a: Tensor::from_vec(a, (b, tokens, token_width), device)?,
            l,
            s: Tensor::from_vec(s, (b, history, state_dim), device)?,
            actions: Tensor::from_vec(actions, (b, horizon, action_dim), device)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(task: usize, frames: usize) -> EpisodeFeatures {
        EpisodeFeatures {
            task,
            primary: (0..frames).map(|t| vec![t as f32; 2 * 3]).collect(),
            auxiliary: Vec::new(),
            states: (0..frames).map(|t| vec![t as f32, -(t as f32)]).collect(),
            actions: (0..frames).map(|t| vec![10.0 + t as f32]).collect(),
        }
    }

    fn shape() -> SampleShape {
        SampleShape {
            tokens: 2,
            token_width: 3,
            text_width: 3,
            history: 3,
            horizon: 4,
            state_dim: 2,
            action_dim: 1,
        }
    }

    #[test]
    fn history_pads_with_the_first_state_and_chunks_hold_the_last_action() {
        let device = Device::Cpu;
        let text = Tensor::zeros((1, 2, 3), candle_core::DType::F32, &device).unwrap();
        let set = TrainingSet::new(shape(), vec![episode(0, 5)], vec![text]).unwrap();
        assert_eq!(set.len(), 5);
        let batch = set.batch(&[0, 1, 4], &device).unwrap();
        let s = batch.s.to_vec3::<f32>().unwrap();
        assert_eq!(
            s[0],
            [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]],
            "frame 0: first state x3"
        );
        assert_eq!(s[1], [[0.0, 0.0], [0.0, 0.0], [1.0, -1.0]], "oldest first");
        assert_eq!(s[2], [[2.0, -2.0], [3.0, -3.0], [4.0, -4.0]]);
        let a = batch.actions.to_vec3::<f32>().unwrap();
        assert_eq!(a[1], [[11.0], [12.0], [13.0], [14.0]], "actions t..t+H");
        assert_eq!(
            a[2],
            [[14.0], [14.0], [14.0], [14.0]],
            "the last action repeats"
        );
        // Without auxiliary tokens the primary ones stand in.
        assert_eq!(
            batch.a.to_vec3::<f32>().unwrap(),
            batch.m.to_vec3::<f32>().unwrap()
        );
        assert_eq!(batch.l.dims(), [3, 2, 3]);
    }

    #[test]
    fn inconsistent_widths_are_refused_by_episode_and_frame() {
        let text = Tensor::zeros((1, 2, 3), candle_core::DType::F32, &Device::Cpu).unwrap();
        let mut bad = episode(0, 3);
        bad.states[2] = vec![0.0; 5];
        let err =
            TrainingSet::new(shape(), vec![episode(0, 2), bad], vec![text.clone()]).unwrap_err();
        assert!(
            err.contains("episode 1 frame 2: state has 5 values, expected 2"),
            "{err}"
        );
        let err = TrainingSet::new(shape(), vec![episode(1, 2)], vec![text]).unwrap_err();
        assert!(err.contains("task 1 has no text tokens"), "{err}");
    }
}
