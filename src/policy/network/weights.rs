//! Reading trained parameters out of burn, for the hand-written sampling paths.

use burn::module::Param;
use burn::tensor::backend::Backend;
use burn::tensor::Tensor;

use crate::{Error, Result};

/// A tensor's values, row-major, as `f32` (`what` names the reader in errors).
pub(super) fn tensor_values<B: Backend, const D: usize>(
    what: &'static str,
    t: Tensor<B, D>,
) -> Result<Vec<f32>> {
    t.into_data()
        .convert::<f32>()
        .to_vec::<f32>()
        .map_err(|e| Error::Model {
            what,
            reason: format!("reading weights: {e:?}"),
        })
}

/// A layer's bias, or `width` zeros when it has none.
pub(super) fn bias_values<B: Backend>(
    what: &'static str,
    bias: &Option<Param<Tensor<B, 1>>>,
    width: usize,
) -> Result<Vec<f32>> {
    match bias {
        Some(b) => tensor_values(what, b.val()),
        None => Ok(vec![0.0; width]),
    }
}

/// A linear layer's `[n_in, n_out]`, its weights (`[n_in][n_out]`, burn's
/// layout) and its bias.
pub(super) fn linear_values<B: Backend>(
    what: &'static str,
    l: &burn::nn::Linear<B>,
) -> Result<([usize; 2], Vec<f32>, Vec<f32>)> {
    let dims = l.weight.val().dims();
    let w = tensor_values(what, l.weight.val())?;
    let b = bias_values(what, &l.bias, dims[1])?;
    Ok((dims, w, b))
}
