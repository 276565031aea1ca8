//! Saving and loading trained networks.
//!
//! A network is two files side by side: `<stem>.mpk`, the parameters in
//! burn's `NamedMpkFileRecorder` format (full precision), and `<stem>.json`,
//! everything the record does not hold — architecture, input shape, feature
//! normalisation and action setting.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::record::{FullPrecisionSettings, NamedMpkFileRecorder, Recorder};
use serde::{Deserialize, Serialize};

use super::model::BranchedNetRecord;
use super::{
    ActionConfig, BranchedNet, InferenceBackend, InputShape, Layout, NetworkConfig, NetworkPolicy,
    Normalizer,
};
use crate::rng::rng_from_seed;
use crate::{Error, Result};

const FORMAT: u32 = 1;

/// The JSON half of a saved network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Saved {
    format: u32,
    config: NetworkConfig,
    shape: InputShape,
    normalizer: Normalizer,
    action: ActionConfig,
}

fn recorder() -> NamedMpkFileRecorder<FullPrecisionSettings> {
    NamedMpkFileRecorder::<FullPrecisionSettings>::new()
}

fn invalid(path: &Path, reason: impl Into<String>) -> Error {
    Error::InvalidFile {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Every parameter's shape, in module order.
fn shapes(net: &BranchedNetRecord<InferenceBackend>) -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    let dims = |d: &[usize]| d.to_vec();
    for c in &net.convs {
        out.push(dims(&c.weight.val().dims()));
        out.push(c.bias.as_ref().map_or(vec![], |b| dims(&b.val().dims())));
    }
    out.push(vec![net.convs.len(), net.trunk.len(), net.heads.len()]);
    for h in &net.heads {
        out.push(vec![h.layers.len()]);
    }
    let linears = net
        .trunk
        .iter()
        .chain(net.heads.iter().flat_map(|h| h.layers.iter()));
    for l in linears {
        out.push(dims(&l.weight.val().dims()));
        out.push(l.bias.as_ref().map_or(vec![], |b| dims(&b.val().dims())));
    }
    out
}

impl NetworkPolicy {
    /// Writes `<stem>.mpk` and `<stem>.json` (any extension of `stem` is replaced).
    pub fn save(&self, stem: impl AsRef<Path>) -> Result<()> {
        let stem = stem.as_ref();
        let json = stem.with_extension("json");
        let saved = Saved {
            format: FORMAT,
            config: self.config.clone(),
            shape: self.shape,
            normalizer: self.normalizer.clone(),
            action: self.action,
        };
        let text =
            serde_json::to_string_pretty(&saved).map_err(|e| invalid(&json, e.to_string()))?;
        std::fs::write(&json, text).map_err(|source| Error::Io {
            path: json.clone(),
            source,
        })?;
        let mpk: PathBuf = stem.with_extension("mpk");
        self.net
            .clone()
            .save_file(&mpk, &recorder())
            .map_err(|e| invalid(&mpk, format!("writing parameters: {e}")))
    }

    /// Reads a network written by [`save`](Self::save). Malformed or
    /// mismatched files give [`Error::InvalidFile`] naming the file.
    pub fn load(stem: impl AsRef<Path>) -> Result<Self> {
        let stem = stem.as_ref();
        let json = stem.with_extension("json");
        let text = std::fs::read_to_string(&json).map_err(|source| Error::Io {
            path: json.clone(),
            source,
        })?;
        let saved: Saved =
            serde_json::from_str(&text).map_err(|e| invalid(&json, e.to_string()))?;
        if saved.format != FORMAT {
            return Err(invalid(
                &json,
                format!("format {} is not {FORMAT}", saved.format),
            ));
        }
        saved
            .config
            .validate()
            .map_err(|e| invalid(&json, e.to_string()))?;
        saved
            .action
            .validate()
            .map_err(|e| invalid(&json, e.to_string()))?;
        let layout =
            Layout::new(&saved.config, &saved.shape).map_err(|e| invalid(&json, e.to_string()))?;
        let norm = &saved.normalizer;
        if norm.mean.len() != saved.shape.features
            || norm.std.len() != saved.shape.features
            || norm.mean.iter().chain(&norm.std).any(|v| !v.is_finite())
            || norm.std.iter().any(|&s| s <= 0.0)
        {
            return Err(invalid(
                &json,
                "normalizer does not match the feature count or is not finite and positive",
            ));
        }
        let device = Default::default();
        let channels = saved.shape.image.map_or(0, |[c, _, _]| c);
        let skeleton = BranchedNet::<InferenceBackend>::init(
            &saved.config,
            &layout,
            channels,
            saved.shape.actions,
            &mut rng_from_seed(0),
            &device,
        );
        let expected = shapes(&skeleton.clone().into_record());
        let mpk = stem.with_extension("mpk");
        if !mpk.exists() {
            return Err(invalid(&mpk, "parameter file not found"));
        }
        let record: BranchedNetRecord<InferenceBackend> = recorder()
            .load(mpk.clone(), &device)
            .map_err(|e| invalid(&mpk, format!("reading parameters: {e}")))?;
        // burn panics on a record of another structure: check before loading.
        if shapes(&record) != expected {
            return Err(invalid(
                &mpk,
                "parameter shapes do not match the architecture in the JSON file",
            ));
        }
        let net = skeleton.load_record(record);
        NetworkPolicy::new(
            saved.config,
            saved.shape,
            saved.normalizer,
            net,
            saved.action,
        )
    }
}
