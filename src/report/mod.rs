//! Analyses behind the paper's figures and tables: ROC curves of uncertainty
//! as an infraction predictor (Fig. 3), and summary statistics over seeds.

mod roc;
mod summary;

pub use roc::{label_with_buffer, Roc};
pub use summary::MeanStd;
