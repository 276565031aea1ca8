//! Output samples of a stochastic learner and their histograms.
//!
//! [`Samples`] are `N` draws of the learner's action (MC-Dropout passes,
//! ensemble members); [`Binning`] and [`Histogram`] turn one action component's
//! draws into the discrete distribution the paper's score and the mode action
//! read. The module sits below both [`policy`](crate::policy) (a network acts
//! on the mode of its samples) and [`uncertainty`](crate::uncertainty) (the
//! scores), so neither imports the other for them.

pub(crate) mod binning;

pub use binning::{BinCount, Binning, Histogram};

use std::borrow::Cow;
use std::sync::OnceLock;

use binning::DenseHistogram;

use crate::error::{check_finite, check_len};
use crate::{Error, Result};

/// `N` samples of a `dim`-dimensional action, stored row by row.
#[derive(Debug, Clone, PartialEq)]
pub struct Samples {
    dim: usize,
    values: Vec<f32>,
    columns: ColumnHistograms,
}

/// The dense histograms of every column under the first binning asked for,
/// made once: a UAIL frame reads its samples' histograms for the score and
/// for the mode action, and the next frame's score reads them again as the
/// previous step's.
#[derive(Clone, Default)]
struct ColumnHistograms(OnceLock<Option<(Binning, Box<[DenseHistogram]>)>>);

impl PartialEq for ColumnHistograms {
    /// Derived from the values, so equal samples have equal histograms.
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl std::fmt::Debug for ColumnHistograms {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ColumnHistograms")
    }
}

impl Samples {
    /// Samples from row-major `values` (`N * dim` of them, all finite, `N >= 1`).
    pub fn new(dim: usize, values: Vec<f32>) -> Result<Self> {
        if dim == 0 {
            return Err(Error::invalid("dim", 0, "must be >= 1"));
        }
        if values.is_empty() || !values.len().is_multiple_of(dim) {
            return Err(Error::DimensionMismatch {
                what: format!("samples of a {dim}-dimensional action"),
                expected: dim * (values.len() / dim).max(1),
                got: values.len(),
            });
        }
        check_finite(|| "uncertainty samples".into(), &values)?;
        Ok(Samples {
            dim,
            values,
            columns: ColumnHistograms::default(),
        })
    }

    /// Stacks equal-length sample rows.
    pub fn from_rows(rows: &[Vec<f32>]) -> Result<Self> {
        let dim = rows.first().map_or(0, Vec::len);
        let mut values = Vec::with_capacity(rows.len() * dim);
        for row in rows {
            check_len(|| "uncertainty sample row".into(), dim, row.len())?;
            values.extend_from_slice(row);
        }
        Samples::new(dim, values)
    }

    /// Number of samples `N`.
    pub fn len(&self) -> usize {
        self.values.len() / self.dim
    }

    /// Always false: a sample set holds at least one sample.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Action dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Sample `n`.
    pub fn row(&self, n: usize) -> &[f32] {
        &self.values[n * self.dim..(n + 1) * self.dim]
    }

    /// All samples of action component `j` (e.g. all steering samples).
    pub fn column(&self, j: usize) -> impl ExactSizeIterator<Item = f32> + '_ {
        self.values.iter().skip(j).step_by(self.dim).copied()
    }

    /// The per-component mean.
    pub fn mean(&self) -> Vec<f32> {
        (0..self.dim)
            .map(|j| (self.column(j).map(f64::from).sum::<f64>() / self.len() as f64) as f32)
            .collect()
    }

    /// The raw row-major values.
    pub fn values(&self) -> &[f32] {
        &self.values
    }

    /// The dense histogram of every column under `binning` (`None` when
    /// the samples or bins are too many for the dense path). Made once for
    /// the first binning asked for and kept; another binning's are made
    /// afresh on every call.
    pub(crate) fn dense_histograms(&self, binning: &Binning) -> Option<Cow<'_, [DenseHistogram]>> {
        let make = || -> Option<Box<[DenseHistogram]>> {
            let bins = binning.num_bins();
            // Exactly `dim` slots: collecting through `Option` would guess a
            // larger capacity and then shrink, two allocations per sample set.
            let mut histograms = Vec::with_capacity(self.dim);
            for j in 0..self.dim {
                histograms.push(DenseHistogram::new(binning, bins, self.column(j))?);
            }
            Some(histograms.into_boxed_slice())
        };
        match self.columns.0.get_or_init(|| make().map(|h| (*binning, h))) {
            Some((kept, histograms)) if kept == binning => Some(Cow::Borrowed(&histograms[..])),
            _ => make().map(|h| Cow::Owned(h.into_vec())),
        }
    }

    /// The dense histograms under `binning` if they were already made.
    pub(crate) fn cached_histograms(&self, binning: &Binning) -> Option<&[DenseHistogram]> {
        match self.columns.0.get() {
            Some(Some((kept, histograms))) if kept == binning => Some(&histograms[..]),
            _ => None,
        }
    }
}

/// The per-control mode value of `samples` under `binning`.
pub fn mode_action(binning: &Binning, samples: &Samples) -> Vec<f32> {
    match samples.dense_histograms(binning) {
        Some(histograms) => histograms.iter().map(|h| h.mode_value() as f32).collect(),
        None => (0..samples.dim())
            .map(|j| binning.histogram(samples.column(j)).mode_value() as f32)
            .collect(),
    }
}
