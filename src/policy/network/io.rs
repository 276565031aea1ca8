//! Saving and loading trained networks: one file, written atomically.
//!
//! A model file (format 2) is
//!
//! ```text
//! uail-model 2\n
//! {"format":2,"config":…,"shape":…,"normalizer":…,"action":…,
//!  "parameters":{"bytes":N,"sha256":"…"}}\n
//! N bytes: the parameters in burn's named MessagePack record (full precision)
//! ```
//!
//! The path is taken literally (no extension is added or replaced). The file
//! is written to a temporary name, synced and renamed over the target, so a
//! reader — or a kill at any moment — sees the old model or the new one,
//! never a new configuration with old weights. Loading reads only a regular
//! file of at most [`MAX_MODEL_BYTES`], checks every size in the header
//! before building anything (see [`MAX_PARAMETERS`](super::MAX_PARAMETERS)),
//! the parameters' length and SHA-256, their shapes against the
//! architecture, and that every parameter is finite. Models of format 1
//! (`STEM.json` + `STEM.mpk`, from an older uail) are recognised and refused
//! with a message saying so.

use std::io::Write;
use std::path::{Path, PathBuf};

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::record::{FullPrecisionSettings, NamedMpkBytesRecorder, Recorder};
use burn::tensor::backend::Backend;
use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::model::BranchedNetRecord;
use super::{
    ActionConfig, BranchedNet, InferenceBackend, InputShape, Layout, NetworkConfig, NetworkPolicy,
    Normalizer,
};
use crate::files::{check_regular, read_capped, write_atomic, Links};
use crate::rng::rng_from_seed;
use crate::{Error, Result};

/// The model format this build writes and reads.
pub const MODEL_FORMAT: u32 = 2;

/// The first line of a model file.
const MAGIC: &str = "uail-model 2";

/// Largest model file read.
pub const MAX_MODEL_BYTES: u64 = 1 << 30;

/// Longest header line read.
const MAX_HEADER_BYTES: usize = 16 << 20;

/// The header of a saved network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Saved {
    format: u32,
    config: NetworkConfig,
    shape: InputShape,
    normalizer: Normalizer,
    action: ActionConfig,
    parameters: Parameters,
}

/// Length and checksum of the parameter record that follows the header.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Parameters {
    bytes: u64,
    sha256: String,
}

fn recorder() -> NamedMpkBytesRecorder<FullPrecisionSettings> {
    NamedMpkBytesRecorder::<FullPrecisionSettings>::default()
}

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The SHA-256 of a file's bytes, in hex (for fingerprints of inputs).
pub fn file_sha256(path: impl AsRef<Path>) -> Result<String> {
    let bytes = read_capped(path.as_ref(), MAX_MODEL_BYTES, Links::Follow)?;
    Ok(sha256_hex(&bytes))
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

/// Counts parameters and finds the first non-finite one.
struct FiniteCheck {
    tensors: usize,
    bad: Option<(usize, f32)>,
}

impl<B: Backend> ModuleVisitor<B> for FiniteCheck {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<B, D>>) {
        if self.bad.is_none() {
            let data = param.val().into_data();
            if let Ok(values) = data.to_vec::<f32>() {
                if let Some(v) = values.iter().find(|v| !v.is_finite()) {
                    self.bad = Some((self.tensors, *v));
                }
            }
        }
        self.tensors += 1;
    }
}

/// Numbers the parameters 1, 2, ... in module order: burn draws random
/// parameter ids, which would make two saves of one network differ.
struct NumberIds(u64);

impl<B: Backend> ModuleMapper<B> for NumberIds {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<B, D>>) -> Param<Tensor<B, D>> {
        let (_, tensor, mapper) = param.consume();
        self.0 += 1;
        Param::from_mapped_value(ParamId::from(self.0), tensor, mapper)
    }
}

/// Where a format-1 model (two files) would be for `path`.
fn legacy_files(path: &Path) -> Option<PathBuf> {
    let appended = |ext: &str| {
        let mut s = path.as_os_str().to_owned();
        s.push(ext);
        PathBuf::from(s)
    };
    [appended(".json"), path.with_extension("json")]
        .into_iter()
        .find(|json| json.is_file() && json.with_extension("mpk").is_file())
}

fn older_uail(path: &Path) -> Error {
    invalid(
        path,
        "is a model of format 1 (STEM.json + STEM.mpk), saved by an older uail; this uail reads \
         single-file models of format 2: retrain it with `uail train`",
    )
}

impl NetworkPolicy {
    /// Writes the model to the file `path`, taken literally, atomically (a
    /// temporary file, synced, renamed over `path`).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let bytes = self.to_model_bytes(path)?;
        write_atomic(path, |w| w.write_all(&bytes))
    }

    fn to_model_bytes(&self, path: &Path) -> Result<Vec<u8>> {
        // Same network, same bytes.
        let net = self.net().map(&mut NumberIds(0));
        let record = Recorder::<InferenceBackend>::record(&recorder(), net.into_record(), ())
            .map_err(|e| Error::Solver {
                what: "burn's recorder (serialising the parameters)",
                source: Box::new(e),
            })?;
        let saved = Saved {
            format: MODEL_FORMAT,
            config: self.config.clone(),
            shape: self.shape,
            normalizer: self.normalizer.clone(),
            action: self.action,
            parameters: Parameters {
                bytes: record.len() as u64,
                sha256: sha256_hex(&record),
            },
        };
        let header = serde_json::to_string(&saved)
            .map_err(|e| Error::json(format!("{}: the model header", path.display()), e))?;
        let mut bytes = Vec::with_capacity(MAGIC.len() + header.len() + record.len() + 2);
        bytes.extend_from_slice(MAGIC.as_bytes());
        bytes.push(b'\n');
        bytes.extend_from_slice(header.as_bytes());
        bytes.push(b'\n');
        bytes.extend_from_slice(&record);
        Ok(bytes)
    }

    /// Reads a model written by [`save`](Self::save). Malformed, corrupted
    /// or mismatched files, and models of an older format, give
    /// [`Error::InvalidFile`] naming the file and the fault.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        if let Err(source) = std::fs::symlink_metadata(path) {
            if legacy_files(path).is_some() {
                return Err(older_uail(path));
            }
            return Err(Error::Io {
                path: path.to_path_buf(),
                source,
            });
        }
        check_regular(path, Links::Follow)?;
        let bytes = read_capped(path, MAX_MODEL_BYTES, Links::Follow)?;
        Self::decode(&bytes).map_err(|reason| invalid(path, reason))
    }

    /// Whether `path` holds a model file of this format (judged by its first
    /// line; used to refuse overwriting files that are not models).
    pub fn is_model_file(path: impl AsRef<Path>) -> bool {
        use std::io::Read;
        let mut head = [0u8; MAGIC.len() + 1];
        check_regular(path.as_ref(), Links::Follow).is_ok()
            && std::fs::File::open(path.as_ref())
                .and_then(|mut f| f.read_exact(&mut head))
                .is_ok()
            && head[..MAGIC.len()] == *MAGIC.as_bytes()
            && head[MAGIC.len()] == b'\n'
    }

    /// Decodes a model file's bytes (what [`load`](Self::load) does after
    /// reading the file; public for fuzzing).
    pub fn from_model_bytes(bytes: &[u8]) -> Result<Self> {
        Self::decode(bytes).map_err(|reason| invalid(Path::new("(model bytes)"), reason))
    }

    fn decode(bytes: &[u8]) -> std::result::Result<Self, String> {
        let Some(rest) = bytes
            .strip_prefix(MAGIC.as_bytes())
            .and_then(|r| r.strip_prefix(b"\n"))
        else {
            return Err(Self::not_a_model(bytes));
        };
        let end = rest
            .iter()
            .take(MAX_HEADER_BYTES)
            .position(|&b| b == b'\n')
            .ok_or("the model header line is missing or too long")?;
        let (header, record) = (&rest[..end], &rest[end + 1..]);
        let header = std::str::from_utf8(header).map_err(|_| "the model header is not UTF-8")?;
        let saved: Saved =
            serde_json::from_str(header).map_err(|e| format!("model header: {e}"))?;
        if saved.format != MODEL_FORMAT {
            return Err(format!(
                "model header says format {}, the first line format {MODEL_FORMAT}",
                saved.format
            ));
        }
        // Every size is checked before anything is built from it.
        saved.config.validate().map_err(|e| e.to_string())?;
        saved.action.validate().map_err(|e| e.to_string())?;
        let layout = Layout::new(&saved.config, &saved.shape).map_err(|e| e.to_string())?;
        let norm = &saved.normalizer;
        if norm.mean.len() != saved.shape.features
            || norm.std.len() != saved.shape.features
            || norm.mean.iter().chain(&norm.std).any(|v| !v.is_finite())
            || norm.std.iter().any(|&s| s <= 0.0)
        {
            return Err(
                "normalizer does not match the feature count or is not finite and positive".into(),
            );
        }
        if record.len() as u64 != saved.parameters.bytes {
            return Err(format!(
                "the parameters are {} bytes but the header says {} (a truncated or altered file)",
                record.len(),
                saved.parameters.bytes
            ));
        }
        if sha256_hex(record) != saved.parameters.sha256 {
            return Err("the parameters do not match their checksum (a corrupted file)".into());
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
        let record: BranchedNetRecord<InferenceBackend> =
            Recorder::<InferenceBackend>::load(&recorder(), record.to_vec(), &device)
                .map_err(|e| format!("reading parameters: {e}"))?;
        // burn panics on a record of another structure: check before loading.
        if shapes(&record) != expected {
            return Err("parameter shapes do not match the architecture in the header".into());
        }
        let net = skeleton.load_record(record);
        let mut finite = FiniteCheck {
            tensors: 0,
            bad: None,
        };
        net.visit(&mut finite);
        if let Some((tensor, value)) = finite.bad {
            return Err(format!(
                "parameter tensor {tensor} holds {value}; every parameter must be finite"
            ));
        }
        NetworkPolicy::new(
            saved.config,
            saved.shape,
            saved.normalizer,
            net,
            saved.action,
        )
        .map_err(|e| e.to_string())
    }

    fn not_a_model(bytes: &[u8]) -> String {
        let text = String::from_utf8_lossy(&bytes[..bytes.len().min(1 << 20)]);
        if text.trim_start().starts_with('{') && text.contains("\"format\"") {
            if let Ok(value) = serde_json::from_str::<serde_json::Value>(&text) {
                if value.get("format").and_then(|f| f.as_u64()) == Some(1) {
                    return "is the JSON half of a format-1 model (STEM.json + STEM.mpk), saved by an \
                            older uail; this uail reads single-file models of format 2: retrain it \
                            with `uail train`"
                        .into();
                }
            }
        }
        format!("not a uail model (the first line is not `{MAGIC}`)")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    #[test]
    fn non_finite_parameters_are_refused_and_good_ones_round_trip() {
        let shape = InputShape {
            features: 3,
            image: None,
            actions: 1,
        };
        let config = NetworkConfig {
            hidden: vec![4],
            ..NetworkConfig::default()
        };
        let policy =
            NetworkPolicy::init(config.clone(), shape, ActionConfig::default(), 3).unwrap();
        let bytes = policy.to_model_bytes(Path::new("x")).unwrap();
        let back = NetworkPolicy::from_model_bytes(&bytes).unwrap();
        assert_eq!(back.to_model_bytes(Path::new("x")).unwrap(), bytes);

        let mut record = policy.net().into_record();
        let device = Default::default();
        record.trunk[0].bias = Some(Param::from_data(
            TensorData::new(vec![0.0, f32::NAN, 0.0, 0.0], [4]),
            &device,
        ));
        let net = policy.net().load_record(record);
        let nan = NetworkPolicy::new(
            config,
            shape,
            policy.normalizer.clone(),
            net,
            ActionConfig::default(),
        )
        .unwrap();
        let bytes = nan.to_model_bytes(Path::new("x")).unwrap();
        let err = NetworkPolicy::from_model_bytes(&bytes).unwrap_err();
        assert!(err.to_string().contains("must be finite"), "{err}");
    }

    #[test]
    fn hostile_headers_fail_before_allocation() {
        let net = |hidden: &str| {
            format!(
                "{{\"hidden\":{hidden},\"head_hidden\":[],\"conv\":[],\"dropout_fc\":0.5,\
                 \"dropout_conv\":0.2,\"num_commands\":4}}"
            )
        };
        let action = serde_json::to_string(&ActionConfig::default()).unwrap();
        let header = |config: &str, shape: &str| {
            format!(
                "{MAGIC}\n{{\"format\":2,\"config\":{config},\"shape\":{shape},\
                 \"normalizer\":{{\"mean\":[0.0],\"std\":[1.0]}},\
                 \"action\":{action},\"parameters\":{{\"bytes\":0,\"sha256\":\"\"}}}}\n"
            )
        };
        // The same header with a small network gets as far as the checksum:
        // the failures below are the sizes, not the syntax.
        let small = header(&net("[8]"), r#"{"features":1,"image":null,"actions":1}"#);
        let err = NetworkPolicy::from_model_bytes(small.as_bytes()).unwrap_err();
        assert!(err.to_string().contains("checksum"), "{err}");
        let cases = [
            header(
                &net("[18446744073709551615]"),
                r#"{"features":1,"image":null,"actions":1}"#,
            ),
            header(
                &net("[100000, 100000]"),
                r#"{"features":1,"image":null,"actions":1}"#,
            ),
            header(
                &net("[8]"),
                r#"{"features":1,"image":[4294967296,4294967296,4294967296],"actions":1}"#,
            ),
            header(
                &net("[8]"),
                r#"{"features":1,"image":null,"actions":18446744073709551615}"#,
            ),
            "{\"format\":1}".to_string(),
            "garbage".to_string(),
        ];
        for (i, case) in cases.iter().enumerate() {
            let err = NetworkPolicy::from_model_bytes(case.as_bytes()).unwrap_err();
            assert!(matches!(err, Error::InvalidFile { .. }), "{err}");
            if i < 4 {
                let text = err.to_string();
                assert!(
                    !text.contains("checksum") && !text.contains("model header:"),
                    "{text}"
                );
            }
        }
        let err = NetworkPolicy::from_model_bytes(br#"{"format":1,"config":{}}"#).unwrap_err();
        assert!(err.to_string().contains("older uail"), "{err}");
    }
}
