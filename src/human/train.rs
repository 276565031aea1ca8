//! "Train on what I drove": fits the branched network on the session's
//! dataset directory in a background thread, one epoch at a time so the page
//! can show progress, and saves the model inside the directory
//! (`DIR/models/model-NNN.uail`, one file each, never overwritten).

use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, TryRecvError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use serde::Serialize;

use super::record::MODEL_DIR;
use crate::dataset::Dataset;
use crate::policy::network::{NetworkLearner, NetworkLearnerConfig, NetworkPolicy};
use crate::policy::{Learner, TrainingStart};
use crate::rng::derive_seed;
use crate::{Error, Result};

/// At most this many models are kept in `DATA/models` (`model-001` … `model-999`).
const MAX_MODELS: usize = 999;

/// Most epochs the page may ask for.
pub const MAX_EPOCHS: usize = 500;

/// Where a training run stands.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct TrainProgress {
    /// `idle`, `running`, `done` or `failed`.
    pub state: &'static str,
    /// Epochs finished.
    pub epoch: usize,
    /// Epochs asked for.
    pub epochs: usize,
    /// Labelled frames trained on.
    pub frames: usize,
    /// The last epoch's training loss.
    pub loss: Option<f64>,
    /// The error, when it failed.
    pub message: Option<String>,
    /// The saved model's file name (in `DATA/models`), when done.
    pub model: Option<String>,
}

/// A training run in a background thread.
pub struct Training {
    progress: Arc<Mutex<TrainProgress>>,
    result: Receiver<Result<(NetworkPolicy, PathBuf)>>,
    handle: Option<JoinHandle<()>>,
}

impl Training {
    /// Starts training `epochs` epochs on the dataset in `dir`.
    pub fn spawn(dir: PathBuf, epochs: usize, seed: u64) -> Result<Training> {
        if epochs == 0 || epochs > MAX_EPOCHS {
            return Err(Error::invalid(
                "epochs",
                epochs,
                "must be between 1 and 500",
            ));
        }
        let progress = Arc::new(Mutex::new(TrainProgress {
            state: "running",
            epochs,
            ..Default::default()
        }));
        let (tx, result) = mpsc::channel();
        let shared = Arc::clone(&progress);
        let handle = std::thread::Builder::new()
            .name("uail-train".into())
            .spawn(move || {
                let outcome = train(&dir, epochs, seed, &shared);
                if let Ok(mut p) = shared.lock() {
                    match &outcome {
                        Ok((_, path)) => {
                            p.state = "done";
                            p.model = path.file_name().map(|n| n.to_string_lossy().into_owned());
                        }
                        Err(e) => {
                            p.state = "failed";
                            p.message = Some(e.to_string());
                        }
                    }
                }
                let _ = tx.send(outcome);
            })
            .map_err(|e| Error::System {
                what: "cannot start the training thread",
                source: Box::new(e),
            })?;
        Ok(Training {
            progress,
            result,
            handle: Some(handle),
        })
    }

    /// The progress so far.
    pub fn progress(&self) -> TrainProgress {
        self.progress.lock().map(|p| p.clone()).unwrap_or_default()
    }

    /// The model once training has finished (`None` while it runs).
    pub fn poll(&mut self) -> Option<Result<(NetworkPolicy, PathBuf)>> {
        match self.result.try_recv() {
            Ok(outcome) => {
                if let Some(h) = self.handle.take() {
                    let _ = h.join();
                }
                Some(outcome)
            }
            Err(TryRecvError::Empty) => None,
            Err(TryRecvError::Disconnected) => {
                // The thread ended without a result: it panicked. Say so,
                // and show the run as failed rather than running forever.
                let why = match self.handle.take().map(JoinHandle::join) {
                    Some(Err(payload)) => panic_text(payload.as_ref()),
                    _ => "it ended without a result".into(),
                };
                let reason = format!("the training thread stopped: {why}");
                if let Ok(mut p) = self.progress.lock() {
                    p.state = "failed";
                    p.message = Some(reason.clone());
                }
                Some(Err(Error::Internal {
                    what: "drive-ui training",
                    reason,
                }))
            }
        }
    }
}

fn train(
    dir: &Path,
    epochs: usize,
    seed: u64,
    progress: &Mutex<TrainProgress>,
) -> Result<(NetworkPolicy, PathBuf)> {
    let dataset = Dataset::load(dir)?;
    if dataset.is_empty() {
        return Err(Error::EmptyDataset {
            what: "training on what you drove",
        });
    }
    if let Ok(mut p) = progress.lock() {
        p.frames = dataset.len();
    }
    // One epoch per fit, warm-started: the same training as `uail train`,
    // cut into steps that report progress.
    let mut learner = NetworkLearner::new(NetworkLearnerConfig {
        epochs: 1,
        start: TrainingStart::Warm,
        ..Default::default()
    })?;
    let mut model = None;
    for epoch in 0..epochs {
        model = Some(learner.fit(&dataset, derive_seed(seed, epoch as u64))?);
        if let Ok(mut p) = progress.lock() {
            p.epoch = epoch + 1;
            p.loss = learner.history().last().map(|e| e.train);
        }
    }
    let model = model.ok_or(Error::EmptyDataset { what: "training" })?;
    let models = dir.join(MODEL_DIR);
    std::fs::create_dir_all(&models).map_err(|source| Error::Io {
        path: models.clone(),
        source,
    })?;
    // The first free number: a model once saved is never overwritten.
    let path = (1..=MAX_MODELS)
        .map(|k| models.join(format!("model-{k:03}.uail")))
        .find(|p| !p.exists())
        .ok_or_else(|| {
            Error::State(format!(
                "{} already holds {MAX_MODELS} models; move some away",
                models.display()
            ))
        })?;
    model.save(&path)?;
    Ok((model, path))
}

/// The text of a panic's payload (a thread's, after `join` or `catch_unwind`).
pub(super) fn panic_text(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "a panic without a message".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_training_thread_that_panics_is_reported_as_failed() {
        let (tx, result) = mpsc::channel::<Result<(NetworkPolicy, PathBuf)>>();
        let handle = std::thread::spawn(move || {
            let _tx = tx;
            panic!("no memory for the batch");
        });
        let mut training = Training {
            progress: Arc::new(Mutex::new(TrainProgress {
                state: "running",
                ..Default::default()
            })),
            result,
            handle: Some(handle),
        };
        let outcome = loop {
            if let Some(outcome) = training.poll() {
                break outcome;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        };
        let e = outcome.err().unwrap().to_string();
        assert!(e.contains("no memory for the batch"), "{e}");
        let progress = training.progress();
        assert_eq!(progress.state, "failed");
        assert!(progress.message.unwrap().contains("no memory"));
    }
}
