//! `y = x W^T + b` for trainable weights, as one node of candle's graph.
//!
//! Why: through candle ops a linear layer on `(B, T, in)` is four nodes (reshape, matmul,
//! reshape, bias add), and candle's gradient store pays a `zeros` and an `add` of the
//! node's size for each of them in the backward pass: measured, a fifth of a `tiny` training
//! step went to those accumulations. As one custom op the layer is one node: the product
//! runs on `gemm` over the bias rows, and the backward pass is `dX = dY W`,
//! `dW = dY^T X` (candle's matmul, which reads the transposed view in place) and the bias
//! gradient as contiguous column sums.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use gemm::Parallelism;

use super::elementwise::contiguous_f32;
use super::elementwise::differentiable::column_sums_of;

/// `x (.., in) W^T + b` with `W (out, in)`, `b (out)`, all f32 on the CPU, as one
/// differentiable node.
pub fn linear(x: &Tensor, weight: &Tensor, bias: &Tensor) -> Result<Tensor> {
    x.contiguous()?
        .apply_op3(&weight.contiguous()?, &bias.contiguous()?, TrainLinear)
}

struct TrainLinear;

/// Rows of `x` and the layer's widths, checked.
fn dims(x: &Layout, weight: &Layout, bias: &Layout) -> Result<(usize, usize, usize)> {
    let (&in_dim, leading) = x
        .shape()
        .dims()
        .split_last()
        .ok_or_else(|| candle_core::Error::Msg("linear: a scalar input".into()))?;
    let rows = leading.iter().product::<usize>();
    match (weight.shape().dims(), bias.shape().dims()) {
        (&[out_w, in_w], &[out_b]) if in_w == in_dim && out_b == out_w => Ok((rows, in_dim, out_w)),
        (w, b) => candle_core::bail!(
            "linear: weight {w:?} and bias {b:?} do not fit an input of width {in_dim}"
        ),
    }
}

impl CustomOp3 for TrainLinear {
    fn name(&self) -> &'static str {
        "eatr-train-linear"
    }

    fn cpu_fwd(
        &self,
        x_storage: &CpuStorage,
        x_layout: &Layout,
        w_storage: &CpuStorage,
        w_layout: &Layout,
        b_storage: &CpuStorage,
        b_layout: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (rows, in_dim, out_dim) = dims(x_layout, w_layout, b_layout)?;
        let x = contiguous_f32(x_storage, x_layout, "linear (x)")?;
        let w = contiguous_f32(w_storage, w_layout, "linear (weight)")?;
        let b = contiguous_f32(b_storage, b_layout, "linear (bias)")?;
        let mut out = Vec::with_capacity(rows * out_dim);
        for _ in 0..rows {
            out.extend_from_slice(b);
        }
        let threads = candle_core::utils::get_num_threads();
        let parallelism = if threads > 1 {
            Parallelism::Rayon(threads)
        } else {
            Parallelism::None
        };
        if rows > 0 && in_dim > 0 {
            // SAFETY: out is (rows, out) row-major, x (rows, in) row-major, and W^T is read
            // through W's (out, in) row-major storage: element (c, o) at o * in + c.
            unsafe {
                gemm::gemm(
                    rows,
                    out_dim,
                    in_dim,
                    out.as_mut_ptr(),
                    1,
                    out_dim as isize,
                    true,
                    x.as_ptr(),
                    1,
                    in_dim as isize,
                    w.as_ptr(),
                    in_dim as isize,
                    1,
                    1.0,
                    1.0,
                    false,
                    false,
                    false,
                    parallelism,
                );
            }
        }
        let mut shape = x_layout.shape().dims().to_vec();
        if let Some(last) = shape.last_mut() {
            *last = out_dim;
        }
        Ok((CpuStorage::F32(out), Shape::from(shape)))
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        _bias: &Tensor,
        _out: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        // Detached: a gradient computed from the tracked input would keep the whole forward
        // graph alive in the gradient store, and through the optimizer's moments, every step.
        let (x, weight) = (x.detach(), weight.detach());
        let (out_dim, in_dim) = weight.dims2()?;
        let rows = x.elem_count() / in_dim.max(1);
        let grad = grad.detach().contiguous()?.reshape((rows, out_dim))?;
        let x_rows = x.reshape((rows, in_dim))?;
        let x_grad = grad.matmul(&weight)?.reshape(x.shape())?;
        let weight_grad = grad.t()?.matmul(&x_rows)?;
        let bias_grad = column_sums_of(&grad)?;
        Ok((Some(x_grad), Some(weight_grad), Some(bias_grad)))
    }
}

#[cfg(test)]
mod tests {
    use super::super::max_abs_diff;
    use super::*;
    use candle_core::{Device, Var};

    fn random(shape: &[usize], seed: u64) -> Tensor {
        let mut rng = crate::net::rng::SplitMix64::new(seed);
        let n = shape.iter().product();
        let values: Vec<f32> = (0..n).map(|_| rng.uniform_f32(-1.0, 1.0)).collect();
        Tensor::from_vec(values, shape, &Device::Cpu).unwrap()
    }

    /// The output and the three gradients of a weighted sum against candle's composed
    /// ops, on 2-D and 3-D inputs and widths off every SIMD grid.
    #[test]
    fn one_node_equals_candle_ops_forward_and_backward() {
        for (seed, shape, out_dim) in [
            (1, vec![7, 13], 5),
            (2, vec![3, 11, 64], 256),
            (3, vec![2, 1, 33], 1),
        ] {
            let in_dim = *shape.last().unwrap();
            let x = Var::from_tensor(&random(&shape, seed)).unwrap();
            let w = Var::from_tensor(&random(&[out_dim, in_dim], seed + 1)).unwrap();
            let b = Var::from_tensor(&random(&[out_dim], seed + 2)).unwrap();
            let mut out_shape = shape.clone();
            *out_shape.last_mut().unwrap() = out_dim;
            let weights = random(&out_shape, seed + 3);
            let grads_of = |y: &Tensor| {
                let grads = (y * &weights)
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .backward()
                    .unwrap();
                [&x, &w, &b].map(|t| grads.get(t).expect("a gradient").clone())
            };
            let fused = linear(&x, &w, &b).unwrap();
            let composed = x
                .broadcast_matmul(&w.t().unwrap())
                .unwrap()
                .broadcast_add(&b)
                .unwrap();
            assert_eq!(fused.dims(), composed.dims());
            assert!(max_abs_diff(&fused, &composed) < 1e-5, "{shape:?}");
            for (name, (g, r)) in ["dX", "dW", "db"]
                .iter()
                .zip(grads_of(&fused).iter().zip(&grads_of(&composed)))
            {
                // A gradient that tracked ops would hold the forward graph alive.
                assert!(!g.track_op(), "{name} tracks ops");
                assert!(
                    max_abs_diff(g, r) < 1e-4,
                    "{name} {shape:?}: {}",
                    max_abs_diff(g, r)
                );
            }
        }
    }

    #[test]
    fn a_weight_that_does_not_fit_is_an_error_naming_the_shapes() {
        let x = random(&[2, 8], 1);
        let err = linear(&x, &random(&[4, 7], 2), &random(&[4], 3)).unwrap_err();
        assert!(err.to_string().contains("[4, 7]"), "{err}");
    }
}
