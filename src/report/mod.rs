//! Analyses behind the paper's figures and tables: ROC curves of uncertainty
//! as an infraction predictor (Fig. 3), summary statistics over seeds, and
//! the statistics of the label-efficiency comparison (confidence intervals,
//! a clustered bootstrap with paired differences, the area under a
//! label-efficiency curve, and the verdict rule).

mod auc_interval;
mod bootstrap;
mod curve;
mod interval;
mod roc;
mod summary;
mod verdict;

pub use auc_interval::{pooled_auc, pooled_auc_difference, ScoredEpisode};
pub use bootstrap::{mean_of, percentile, Bootstrap, Draw};
pub use curve::log_label_auc;
pub use interval::{normal_quantile, wilson, Interval};
pub use roc::{label_with_buffer, Roc};
pub use summary::MeanStd;
pub use verdict::{Better, Verdict, RULE};
