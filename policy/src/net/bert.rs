//! A BERT encoder (the architecture of all-MiniLM-L6-v2, the `pretrained` backbone's text
//! encoder): token, position and segment embeddings, then post-LayerNorm transformer layers
//! with exact (erf) GELU. Tensor names are Hugging Face's `BertModel` names
//! (`embeddings.word_embeddings.weight`, `encoder.layer.{i}.attention.self.query.weight`, …),
//! with or without a leading `bert.`; the pooler is not used.
//!
//! Written on this crate's layers rather than taken from candle-transformers, whose hundred
//! models cost every build of this workspace minutes to compile for the one used here.
//! `tools/reference/encoders_ref.py text` is the numpy reference it is checked against.

use candle_core::{Module, Result, Tensor};
use serde::Deserialize;
use std::collections::HashMap;

use super::layers::{attend, merge_heads, split_heads, LayerNorm, Linear};
use super::tensors::{Init, Scope, WeightError};

/// The fields of a Hugging Face BERT `config.json` the encoder reads; the others are ignored.
#[derive(Debug, Clone, Deserialize)]
pub struct BertConfig {
    pub vocab_size: usize,
    pub hidden_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub intermediate_size: usize,
    pub max_position_embeddings: usize,
    pub type_vocab_size: usize,
    #[serde(default = "default_layer_norm_eps")]
    pub layer_norm_eps: f64,
    #[serde(default = "default_hidden_act")]
    pub hidden_act: String,
    #[serde(default = "default_position_embedding_type")]
    pub position_embedding_type: String,
}

fn default_layer_norm_eps() -> f64 {
    1e-12
}
fn default_hidden_act() -> String {
    "gelu".to_string()
}
fn default_position_embedding_type() -> String {
    "absolute".to_string()
}

/// Largest sizes a config may give (all-MiniLM-L6-v2 has 30522, 384, 6, 12, 1536, 512, 2): a
/// config is outside input and must not size allocations without bound.
const MAX_VOCAB: usize = 1 << 20;
const MAX_WIDTH: usize = 8192;
const MAX_LAYERS: usize = 128;
const MAX_POSITIONS: usize = 1 << 16;

impl BertConfig {
    /// What in the config this encoder cannot run, if anything.
    pub fn check(&self) -> std::result::Result<(), String> {
        let ranges = [
            ("vocab_size", self.vocab_size, MAX_VOCAB),
            ("hidden_size", self.hidden_size, MAX_WIDTH),
            ("num_hidden_layers", self.num_hidden_layers, MAX_LAYERS),
            ("num_attention_heads", self.num_attention_heads, MAX_WIDTH),
            ("intermediate_size", self.intermediate_size, 4 * MAX_WIDTH),
            (
                "max_position_embeddings",
                self.max_position_embeddings,
                MAX_POSITIONS,
            ),
            ("type_vocab_size", self.type_vocab_size, MAX_VOCAB),
        ];
        for (name, value, max) in ranges {
            if !(1..=max).contains(&value) {
                return Err(format!("{name} {value} is outside 1..={max}"));
            }
        }
        if !self.hidden_size.is_multiple_of(self.num_attention_heads) {
            return Err(format!(
                "hidden_size {} is not a multiple of num_attention_heads {}",
                self.hidden_size, self.num_attention_heads
            ));
        }
        if !(self.layer_norm_eps > 0.0 && self.layer_norm_eps < 1.0) {
            return Err(format!(
                "layer_norm_eps {} is outside (0, 1)",
                self.layer_norm_eps
            ));
        }
        if self.hidden_act != "gelu" {
            return Err(format!(
                "hidden_act {:?} is not supported (this encoder has the exact GELU, \"gelu\")",
                self.hidden_act
            ));
        }
        if self.position_embedding_type != "absolute" {
            return Err(format!(
                "position_embedding_type {:?} is not supported (only \"absolute\")",
                self.position_embedding_type
            ));
        }
        Ok(())
    }
}

/// One post-LayerNorm transformer layer: `x = LN(x + O(attn(x)))`, `x = LN(x + W2 GELU(W1 x))`.
#[derive(Debug, Clone)]
struct BertLayer {
    query: Linear,
    key: Linear,
    value: Linear,
    attention_out: Linear,
    attention_norm: LayerNorm,
    intermediate: Linear,
    output: Linear,
    output_norm: LayerNorm,
    heads: usize,
}

impl BertLayer {
    fn load(scope: &Scope, config: &BertConfig) -> std::result::Result<Self, WeightError> {
        let width = config.hidden_size;
        let eps = config.layer_norm_eps;
        let attention = scope.pp("attention");
        let own = attention.pp("self");
        Ok(Self {
            query: Linear::load(&own.pp("query"), width, width)?,
            key: Linear::load(&own.pp("key"), width, width)?,
            value: Linear::load(&own.pp("value"), width, width)?,
            attention_out: Linear::load(&attention.pp("output").pp("dense"), width, width)?,
            attention_norm: LayerNorm::load_with_eps(
                &attention.pp("output").pp("LayerNorm"),
                width,
                eps,
            )?,
            intermediate: Linear::load(
                &scope.pp("intermediate").pp("dense"),
                width,
                config.intermediate_size,
            )?,
            output: Linear::load(
                &scope.pp("output").pp("dense"),
                config.intermediate_size,
                width,
            )?,
            output_norm: LayerNorm::load_with_eps(&scope.pp("output").pp("LayerNorm"), width, eps)?,
            heads: config.num_attention_heads,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let q = split_heads(&self.query.forward(x)?, self.heads)?;
        let k = split_heads(&self.key.forward(x)?, self.heads)?;
        let v = split_heads(&self.value.forward(x)?, self.heads)?;
        let context = merge_heads(&attend(&q, &k, &v)?)?;
        let x = self
            .attention_norm
            .forward(&(x + self.attention_out.forward(&context)?)?)?;
        let hidden = self.intermediate.forward(&x)?.gelu_erf()?;
        self.output_norm
            .forward(&(&x + self.output.forward(&hidden)?)?)
    }
}

/// The encoder: token ids in, the last hidden state out.
#[derive(Debug, Clone)]
pub struct BertEncoder {
    word_embeddings: Tensor,
    position_embeddings: Tensor,
    /// Segment 0's embedding `(1, D)`: one instruction is one segment.
    segment_embedding: Tensor,
    embeddings_norm: LayerNorm,
    layers: Vec<BertLayer>,
    max_positions: usize,
}

impl BertEncoder {
    /// The encoder of `tensors` (a Hugging Face `BertModel` state dict, f32) for `config`;
    /// every tensor it reads must have the config's shape.
    pub fn load(
        mut tensors: HashMap<String, Tensor>,
        config: &BertConfig,
        device: &candle_core::Device,
    ) -> std::result::Result<Self, WeightError> {
        if !tensors.keys().any(|k| k.starts_with("embeddings."))
            && tensors.keys().any(|k| k.starts_with("bert."))
        {
            tensors = tensors
                .into_iter()
                .filter_map(|(k, v)| k.strip_prefix("bert.").map(|k| (k.to_string(), v)))
                .collect();
        }
        let scope = Scope::from_tensors(tensors, device);
        let width = config.hidden_size;
        let embeddings = scope.pp("embeddings");
        // Init is unused for a file's tensors (a missing one is an error).
        let table = |name: &str, rows: usize| {
            embeddings
                .pp(name)
                .get(&[rows, width], "weight", Init::Uniform(0.0))
        };
        let word_embeddings = table("word_embeddings", config.vocab_size)?;
        let position_embeddings = table("position_embeddings", config.max_position_embeddings)?;
        let segment_embedding = table("token_type_embeddings", config.type_vocab_size)?
            .narrow(0, 0, 1)
            .map_err(|source| WeightError::Candle {
                name: embeddings.pp("token_type_embeddings").path("weight"),
                source,
            })?;
        let embeddings_norm =
            LayerNorm::load_with_eps(&embeddings.pp("LayerNorm"), width, config.layer_norm_eps)?;
        let layers = (0..config.num_hidden_layers)
            .map(|i| BertLayer::load(&scope.pp("encoder").pp("layer").pp(i), config))
            .collect::<std::result::Result<_, _>>()?;
        Ok(Self {
            word_embeddings,
            position_embeddings,
            segment_embedding,
            embeddings_norm,
            layers,
            max_positions: config.max_position_embeddings,
        })
    }

    /// The last hidden state `(1, N, D)` of the token ids `(1, N)` (u32).
    pub fn forward(&self, ids: &Tensor) -> Result<Tensor> {
        let (batch, count) = ids.dims2()?;
        if batch != 1 {
            candle_core::bail!("the encoder takes one sequence, got a batch of {batch}");
        }
        if count == 0 || count > self.max_positions {
            candle_core::bail!(
                "{count} tokens: the encoder takes 1..={} (max_position_embeddings)",
                self.max_positions
            );
        }
        let tokens = self.word_embeddings.index_select(&ids.flatten_all()?, 0)?;
        let positions = self.position_embeddings.narrow(0, 0, count)?;
        let x = (tokens + positions)?
            .broadcast_add(&self.segment_embedding)?
            .unsqueeze(0)?;
        let mut x = self.embeddings_norm.forward(&x)?;
        for layer in &self.layers {
            x = layer.forward(&x)?;
        }
        Ok(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn minilm() -> BertConfig {
        serde_json::from_str(
            r#"{"vocab_size": 30522, "hidden_size": 384, "num_hidden_layers": 6,
                "num_attention_heads": 12, "intermediate_size": 1536,
                "max_position_embeddings": 512, "type_vocab_size": 2,
                "hidden_act": "gelu", "layer_norm_eps": 1e-12}"#,
        )
        .unwrap()
    }

    #[test]
    fn minilm_passes_and_each_unsupported_field_is_named() {
        assert_eq!(minilm().check(), Ok(()));
        type Change = fn(&mut BertConfig);
        let cases: [(Change, &str); 5] = [
            (|c| c.hidden_act = "relu".into(), "hidden_act"),
            (
                |c| c.position_embedding_type = "relative_key".into(),
                "position_embedding_type",
            ),
            (|c| c.vocab_size = usize::MAX, "vocab_size"),
            (|c| c.num_attention_heads = 7, "not a multiple"),
            (|c| c.layer_norm_eps = f64::NAN, "layer_norm_eps"),
        ];
        for (change, named) in cases {
            let mut config = minilm();
            change(&mut config);
            let error = config.check().expect_err(named);
            assert!(error.contains(named), "{error}");
        }
    }

    #[test]
    fn a_sequence_longer_than_the_positions_is_an_error() {
        let device = candle_core::Device::Cpu;
        let config = BertConfig {
            vocab_size: 10,
            hidden_size: 8,
            num_hidden_layers: 1,
            num_attention_heads: 2,
            intermediate_size: 16,
            max_position_embeddings: 4,
            type_vocab_size: 2,
            layer_norm_eps: 1e-12,
            hidden_act: "gelu".into(),
            position_embedding_type: "absolute".into(),
        };
        let seeded = Scope::seeded(3, &device);
        // A state dict of the right shapes, drawn from a seed.
        let mut tensors = HashMap::new();
        let mut add = |name: &str, shape: &[usize]| {
            let t = seeded.get(shape, name, Init::Uniform(0.5)).unwrap();
            tensors.insert(name.to_string(), t);
        };
        add("bert.embeddings.word_embeddings.weight", &[10, 8]);
        add("bert.embeddings.position_embeddings.weight", &[4, 8]);
        add("bert.embeddings.token_type_embeddings.weight", &[2, 8]);
        for p in [
            "bert.embeddings.LayerNorm",
            "bert.encoder.layer.0.attention.output.LayerNorm",
            "bert.encoder.layer.0.output.LayerNorm",
        ] {
            add(&format!("{p}.weight"), &[8]);
            add(&format!("{p}.bias"), &[8]);
        }
        for (p, rows, cols) in [
            ("attention.self.query", 8, 8),
            ("attention.self.key", 8, 8),
            ("attention.self.value", 8, 8),
            ("attention.output.dense", 8, 8),
            ("intermediate.dense", 16, 8),
            ("output.dense", 8, 16),
        ] {
            add(&format!("bert.encoder.layer.0.{p}.weight"), &[rows, cols]);
            add(&format!("bert.encoder.layer.0.{p}.bias"), &[rows]);
        }
        let encoder = BertEncoder::load(tensors, &config, &device).unwrap();
        let ids = Tensor::new(&[[1u32, 2, 3]], &device).unwrap();
        assert_eq!(encoder.forward(&ids).unwrap().dims(), &[1, 3, 8]);
        let long = Tensor::new(&[[1u32, 2, 3, 4, 5]], &device).unwrap();
        let error = encoder.forward(&long).unwrap_err().to_string();
        assert!(error.contains("max_position_embeddings"), "{error}");
    }
}
