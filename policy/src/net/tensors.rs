//! Where the network's tensors come from: a weights file, a seeded initialisation that
//! records every tensor it creates so it can be written out, or trainable variables (a
//! file's tensors made [`Var`]s, for training: [`Scope::trainable`]). All are read through
//! [`Scope`], whose dotted paths (`scope.pp("cvat").pp("attn")`) read exactly like the names
//! in POLICY-SPEC.
//!
//! A network loaded from a trainable scope is differentiable end to end: its layers see
//! that their weights are variables and take candle's composed ops instead of the fast
//! kernels, which have no backward pass (see [`super::kernels`]).

use candle_core::{DType, Device, Tensor, Var};
use std::cell::RefCell;
use std::collections::{BTreeMap, HashMap};
use std::rc::Rc;

use super::rng::SplitMix64;

/// A tensor the network needs is absent or unusable.
#[derive(Debug, thiserror::Error)]
pub enum WeightError {
    #[error("tensor `{name}` is missing from the weights (expected shape {expected:?})")]
    Missing { name: String, expected: Vec<usize> },
    #[error("tensor `{name}` has shape {found:?}, expected {expected:?}")]
    WrongShape {
        name: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    #[error("tensor `{name}` has dtype {found:?}; float tensors must be f32 (or f16/bf16/f64, converted on load)")]
    WrongDtype { name: String, found: DType },
    /// `EATR_POLICY_KERNELS` is unusable: no network loads.
    #[error(transparent)]
    Kernels(#[from] super::kernels::KernelsError),
    #[error("tensor `{name}`: {source}")]
    Candle {
        name: String,
        source: candle_core::Error,
    },
}

/// How a freshly initialised tensor is drawn.
#[derive(Debug, Clone, Copy)]
pub enum Init {
    /// Uniform in `[-bound, bound]` (PyTorch's Linear default uses `1/sqrt(fan_in)`).
    Uniform(f32),
    /// `1 + U(-0.1, 0.1)`: a LayerNorm gain near one that still tells gain from bias apart.
    NearOne,
}

enum Origin {
    File(HashMap<String, Tensor>),
    /// A file's tensors, each handed out as a [`Var`] (created on first read, so only the
    /// tensors the variant reads are trained).
    Trainable {
        tensors: HashMap<String, Tensor>,
        vars: BTreeMap<String, Var>,
    },
    Seeded {
        rng: SplitMix64,
        created: BTreeMap<String, Tensor>,
    },
}

struct Store {
    origin: Origin,
    device: Device,
    used: Vec<String>,
}

/// A dotted path into the tensor store.
#[derive(Clone)]
pub struct Scope {
    store: Rc<RefCell<Store>>,
    prefix: String,
}

impl Scope {
    /// Tensors of a loaded file (already f32 or converted by the caller).
    pub fn from_tensors(tensors: HashMap<String, Tensor>, device: &Device) -> Self {
        Self::new(Origin::File(tensors), device)
    }

    /// `tensors` as trainable variables: every tensor the network reads becomes a [`Var`]
    /// (a copy: `tensors` are not changed by training), listed by [`Scope::vars`].
    pub fn trainable(tensors: HashMap<String, Tensor>, device: &Device) -> Self {
        Self::new(
            Origin::Trainable {
                tensors,
                vars: BTreeMap::new(),
            },
            device,
        )
    }

    /// A seeded initialisation: the same seed gives bit-identical tensors.
    pub fn seeded(seed: u64, device: &Device) -> Self {
        Self::new(
            Origin::Seeded {
                rng: SplitMix64::new(seed),
                created: BTreeMap::new(),
            },
            device,
        )
    }

    fn new(origin: Origin, device: &Device) -> Self {
        Self {
            store: Rc::new(RefCell::new(Store {
                origin,
                device: device.clone(),
                used: Vec::new(),
            })),
            prefix: String::new(),
        }
    }

    /// The scope one level down: `pp("attn")` of `cvat` is `cvat.attn`.
    pub fn pp(&self, name: impl std::fmt::Display) -> Self {
        let prefix = if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.prefix)
        };
        Self {
            store: self.store.clone(),
            prefix,
        }
    }

    pub fn device(&self) -> Device {
        self.store.borrow().device.clone()
    }

    /// The full name of `name` in this scope.
    pub fn path(&self, name: &str) -> String {
        if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.prefix)
        }
    }

    /// The f32 tensor `name` of exactly `shape`.
    pub fn get(&self, shape: &[usize], name: &str, init: Init) -> Result<Tensor, WeightError> {
        let full = self.path(name);
        let mut store = self.store.borrow_mut();
        let device = store.device.clone();
        store.used.push(full.clone());
        match &mut store.origin {
            Origin::File(tensors) => checked(tensors, full, shape).cloned(),
            Origin::Trainable { tensors, vars } => {
                if let Some(var) = vars.get(&full) {
                    return Ok(var.as_tensor().clone());
                }
                let tensor = checked(tensors, full.clone(), shape)?;
                // A copy of the storage: the update of a step must not reach the source.
                let var =
                    Var::from_tensor(&tensor.copy().map_err(|source| WeightError::Candle {
                        name: full.clone(),
                        source,
                    })?)
                    .map_err(|source| WeightError::Candle {
                        name: full.clone(),
                        source,
                    })?;
                let tensor = var.as_tensor().clone();
                vars.insert(full, var);
                Ok(tensor)
            }
            Origin::Seeded { rng, created } => {
                let count: usize = shape.iter().product();
                let values: Vec<f32> = (0..count)
                    .map(|_| match init {
                        Init::Uniform(bound) => rng.uniform_f32(-bound, bound),
                        Init::NearOne => 1.0 + rng.uniform_f32(-0.1, 0.1),
                    })
                    .collect();
                let tensor = Tensor::from_vec(values, shape, &device).map_err(|source| {
                    WeightError::Candle {
                        name: full.clone(),
                        source,
                    }
                })?;
                created.insert(full, tensor.clone());
                Ok(tensor)
            }
        }
    }

    /// The trainable variables the network read, by name; empty unless the scope is
    /// [`Scope::trainable`].
    pub fn vars(&self) -> BTreeMap<String, Var> {
        match &self.store.borrow().origin {
            Origin::Trainable { vars, .. } => vars.clone(),
            _ => BTreeMap::new(),
        }
    }

    /// Every tensor name the network read, in reading order.
    pub fn used_names(&self) -> Vec<String> {
        self.store.borrow().used.clone()
    }

    /// Tensors in the store the network never read (a file for another variant, a typo in a
    /// converter); empty for a seeded store.
    pub fn unused_names(&self) -> Vec<String> {
        let store = self.store.borrow();
        match &store.origin {
            Origin::File(tensors) | Origin::Trainable { tensors, .. } => {
                let used: std::collections::HashSet<&String> = store.used.iter().collect();
                let mut unused: Vec<String> = tensors
                    .keys()
                    .filter(|name| !used.contains(name))
                    .cloned()
                    .collect();
                unused.sort();
                unused
            }
            Origin::Seeded { .. } => Vec::new(),
        }
    }

    /// Every tensor a seeded store created, by name; empty for a file.
    pub fn created(&self) -> BTreeMap<String, Tensor> {
        match &self.store.borrow().origin {
            Origin::Seeded { created, .. } => created.clone(),
            _ => BTreeMap::new(),
        }
    }
}

/// The tensor `name` of `tensors`, checked to be f32 of exactly `shape`.
fn checked<'a>(
    tensors: &'a HashMap<String, Tensor>,
    name: String,
    shape: &[usize],
) -> Result<&'a Tensor, WeightError> {
    let Some(tensor) = tensors.get(&name) else {
        return Err(WeightError::Missing {
            name,
            expected: shape.to_vec(),
        });
    };
    if tensor.dims() != shape {
        return Err(WeightError::WrongShape {
            name,
            expected: shape.to_vec(),
            found: tensor.dims().to_vec(),
        });
    }
    if tensor.dtype() != DType::F32 {
        return Err(WeightError::WrongDtype {
            name,
            found: tensor.dtype(),
        });
    }
    Ok(tensor)
}
