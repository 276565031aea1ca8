//! A person drives: the browser session of `uail drive-ui`.
//!
//! In the paper the expert is a person with a steering wheel whom UAIL asks
//! to take over before the learner makes a mistake. This module runs that
//! loop with a real person at a browser page:
//!
//! | part | what | file |
//! |---|---|---|
//! | [`Session`] | modes, who drives each frame, takeover requests, recording | `session.rs` |
//! | [`HumanExpert`], [`InputCell`] | the person's controls as an [`Expert`](crate::expert::Expert) | `input.rs` |
//! | [`HumanGate`], [`gate_by_name`] | HG-DAgger with a person; every library gate by name | `gate.rs` |
//! | [`EpisodeLog`] | controller of every frame, takeover events, reaction times | `record.rs` |
//! | [`Training`] | "train on what I drove" in the background | `train.rs` |
//! | [`protocol`] | the WebSocket messages | `protocol.rs` |
//! | [`server`] | the axum server, token check, session thread | `server.rs` |
//!
//! Labelled frames are appended to a dataset directory through the
//! crash-safe [`DatasetWriter`](crate::dataset::DatasetWriter), so a killed
//! server loses at most the episode in flight. The simulated human-response
//! expert ([`DriveExpert`](crate::drive::DriveExpert) with a
//! [`HumanResponse`](crate::drive::HumanResponse)) stands in for the person
//! in tests and when nobody is at the page. `docs/HUMAN.md` is the user guide.
//!
//! A scripted session without a browser:
//!
//! ```no_run
//! use uail::human::{InputCell, HumanInput, Mode, Session, SessionConfig};
//!
//! let input = InputCell::new();
//! let mut session = Session::new(
//!     SessionConfig { dir: "my-drives".into(), mode: Mode::Demonstrate, ..Default::default() },
//!     input.clone(),
//! )?;
//! input.set(HumanInput { steer: 0.0, throttle: 0.6, active: true, seq: 1 })?;
//! for k in 0..50 {
//!     let frame = session.tick(k as f64 * 100.0)?;
//!     assert_eq!(frame.input_seq, Some(1));
//! }
//! session.end_episode("ended")?; // 50 labelled frames in my-drives/
//! # Ok::<(), uail::Error>(())
//! ```

mod gate;
mod input;
pub mod protocol;
mod record;
pub mod server;
mod session;
mod train;

pub use gate::{gate_by_name, HumanGate};
pub use input::{HumanExpert, HumanInput, InputCell};
pub use record::{
    load_logs, EpisodeLog, FrameRecord, Initiator, TakeoverEvent, LOG_DIR, MODEL_DIR,
};
pub use server::{random_token, run, token_matches, ServerConfig, MAX_SPEED};
pub use session::{
    check_dataset_fits, EpisodeInfo, FrameReport, Mode, Session, SessionConfig, SessionStatus,
    TakeoverStatus, RECORDED_ACTIONS, RECORDED_COMMANDS, RECORDED_FEATURES, UNSAVED_DIR,
};
pub use train::{TrainProgress, Training, MAX_EPOCHS};
