//! The WebSocket protocol between the page and the server: JSON text
//! messages with a `type` field.
//!
//! Page → server ([`ClientMessage`]): `input`, `start`, `pause`,
//! `end_episode`, `mode`, `train`, `ping`. Nothing in them names a file: the
//! server reads and writes only inside the dataset directory chosen on its
//! command line. Unknown types, unknown fields, wrong types, oversized
//! messages and out-of-range values are answered with an `error` message and
//! change nothing.
//!
//! Server → page ([`ServerMessage`]): `hello` (on connect), `status`,
//! `episode` (route of a new episode), `state` (every simulated frame),
//! `train` (training progress), `error`, `pong`.

use serde::{Deserialize, Serialize};

use super::session::{EpisodeInfo, FrameReport, Mode, SessionStatus};
use super::train::TrainProgress;
use super::HumanInput;

/// Longest text message accepted (bytes).
pub const MAX_MESSAGE_BYTES: usize = 4096;

/// A message from the page.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ClientMessage {
    /// The controls' current reading.
    Input {
        /// Steering in [-1, 1].
        steer: f64,
        /// Throttle in [-1, 1] (negative brakes).
        throttle: f64,
        /// Whether a control is touched.
        active: bool,
        /// The page's sequence number.
        seq: u64,
    },
    /// Run the simulation (starting an episode if none is in flight).
    Start,
    /// Pause the simulation (the episode stays in flight).
    Pause,
    /// End and record the episode in flight.
    EndEpisode,
    /// Switch mode; the episode in flight is ended and recorded.
    Mode {
        /// The mode.
        mode: Mode,
        /// The gate of mode `gate` (a name from [`gate_names`](crate::aggregation::gate_names)).
        #[serde(default)]
        gate: Option<String>,
        /// A new η.
        #[serde(default)]
        eta: Option<f64>,
    },
    /// Train on the dataset in the background; the new model drives the next episode.
    Train {
        /// Epochs (default: the server's `--train-epochs`).
        #[serde(default)]
        epochs: Option<usize>,
        /// The mode the new model drives in (default: UAIL after
        /// demonstrating, else the current mode).
        #[serde(default)]
        then: Option<Mode>,
    },
    /// Echoed back as `pong` (round-trip time).
    Ping {
        /// The page's clock.
        t: f64,
    },
}

impl ClientMessage {
    /// Parses one text message; the error says what is wrong.
    pub fn parse(text: &str) -> Result<ClientMessage, String> {
        if text.len() > MAX_MESSAGE_BYTES {
            return Err(format!(
                "message of {} bytes is longer than {MAX_MESSAGE_BYTES}",
                text.len()
            ));
        }
        serde_json::from_str(text).map_err(|e| format!("malformed message: {e}"))
    }

    /// The controls' reading of an `input` message.
    pub fn as_input(&self) -> Option<HumanInput> {
        match *self {
            ClientMessage::Input {
                steer,
                throttle,
                active,
                seq,
            } => Some(HumanInput {
                steer,
                throttle,
                active,
                seq,
            }),
            _ => None,
        }
    }
}

/// A message to the page.
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    /// Sent on connect and whenever the mode, model or dataset changes.
    Status {
        /// Mode, gate, model, dataset counts.
        status: SessionStatus,
        /// Whether the simulation runs.
        running: bool,
        /// The gates the page may choose.
        gates: Vec<&'static str>,
        /// Simulation step (s).
        dt: f64,
        /// Simulated seconds per wall-clock second.
        speed: f64,
        /// Epochs of "train on what I drove" (`--train-epochs`): the page's
        /// initial value.
        train_epochs: usize,
    },
    /// A new episode.
    Episode(EpisodeInfo),
    /// One simulated frame.
    State(FrameReport),
    /// Training progress.
    Train(TrainProgress),
    /// Something the page asked for failed, or a message was refused.
    Error {
        /// What went wrong.
        message: String,
    },
    /// Answer to `ping`.
    Pong {
        /// The page's clock from the ping.
        t: f64,
    },
}

impl ServerMessage {
    /// The JSON text.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_else(|e| {
            format!(r#"{{"type":"error","message":"cannot serialise a message: {e}"}}"#)
        })
    }

    /// An `error` message's JSON.
    pub fn error(message: impl Into<String>) -> String {
        ServerMessage::Error {
            message: message.into(),
        }
        .to_json()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_message_and_names_what_is_wrong() {
        let m = ClientMessage::parse(
            r#"{"type":"input","steer":0.5,"throttle":1,"active":true,"seq":7}"#,
        )
        .unwrap();
        assert_eq!(m.as_input().unwrap().seq, 7);
        assert_eq!(
            ClientMessage::parse(r#"{"type":"mode","mode":"gate","gate":"dagger"}"#).unwrap(),
            ClientMessage::Mode {
                mode: Mode::Gate,
                gate: Some("dagger".into()),
                eta: None
            }
        );
        assert_eq!(
            ClientMessage::parse(r#"{"type":"train"}"#).unwrap(),
            ClientMessage::Train {
                epochs: None,
                then: None
            }
        );
        for (bad, says) in [
            ("not json", "malformed"),
            (r#"{"type":"fly"}"#, "unknown variant"),
            (r#"{"type":"train","out":"../../x"}"#, "unknown field"),
            (r#"{"type":"input","steer":"left"}"#, "invalid type"),
            (r#"{"steer":1}"#, "missing field `type`"),
        ] {
            let err = ClientMessage::parse(bad).unwrap_err();
            assert!(err.contains(says), "{bad}: {err}");
        }
        let long = format!(r#"{{"type":"ping","t":{}}}"#, "1".repeat(5000));
        assert!(ClientMessage::parse(&long).unwrap_err().contains("longer"));
    }
}
