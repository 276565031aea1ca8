//! The frames Fig. 4's map view is drawn from, kept in `results.json` so
//! that `uail report` redraws the map as well as the other figures.

use serde::{Deserialize, Serialize};

use super::study::FrameSignals;

/// Episodes the map view draws: the first this many that turn.
pub const MAP_EPISODES: usize = 8;

/// The turning episodes of the ROC study's town2 drive that Fig. 4 shows
/// (the first [`MAP_EPISODES`] with a left or right command).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapTrace {
    /// The episodes, each frame by frame.
    pub episodes: Vec<Vec<MapFrame>>,
}

/// What the map view needs of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapFrame {
    /// Ego position east, metres.
    pub east: f64,
    /// Ego position north, metres.
    pub north: f64,
    /// The paper's total `U` of the frame.
    pub total_u: f64,
    /// An infraction happened during this frame's step.
    pub infraction: bool,
}

impl MapTrace {
    /// The map's episodes out of the study's: the first [`MAP_EPISODES`]
    /// that turn (command 1 or 2 in some frame).
    pub fn from_episodes(episodes: &[Vec<FrameSignals>]) -> Self {
        let episodes = episodes
            .iter()
            .filter(|e| e.iter().any(|f| f.command == 1 || f.command == 2))
            .take(MAP_EPISODES)
            .map(|e| e.iter().map(MapFrame::from).collect())
            .collect();
        MapTrace { episodes }
    }
}

impl From<&FrameSignals> for MapFrame {
    fn from(frame: &FrameSignals) -> Self {
        MapFrame {
            east: frame.position.0,
            north: frame.position.1,
            total_u: frame.total_u,
            infraction: frame.infraction,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(command: u8, east: f64) -> FrameSignals {
        FrameSignals {
            command,
            sd_steer: 0.0,
            sd_throttle: 0.0,
            total_u: east / 10.0,
            position: (east, -east),
            infraction: east > 5.0,
        }
    }

    #[test]
    fn keeps_the_first_turning_episodes_frame_by_frame() {
        // Episode k turns when k is odd; 20 episodes give 10 turning ones.
        let episodes: Vec<Vec<FrameSignals>> = (0..20)
            .map(|k| {
                let turn = if k % 2 == 1 { 2 } else { 0 };
                vec![frame(0, k as f64), frame(turn, k as f64 + 0.5)]
            })
            .collect();
        let trace = MapTrace::from_episodes(&episodes);
        assert_eq!(trace.episodes.len(), MAP_EPISODES);
        let firsts: Vec<f64> = trace.episodes.iter().map(|e| e[0].east).collect();
        assert_eq!(firsts, [1.0, 3.0, 5.0, 7.0, 9.0, 11.0, 13.0, 15.0]);
        let last = trace.episodes[7][1];
        assert_eq!((last.east, last.north, last.total_u), (15.5, -15.5, 1.55));
        assert!(last.infraction);
        assert!(!trace.episodes[0][0].infraction);
    }

    #[test]
    fn round_trips_through_json_bit_for_bit() {
        let episodes = vec![vec![frame(1, 0.1 + 0.2), frame(1, 1.0 / 3.0)]];
        let trace = MapTrace::from_episodes(&episodes);
        let json = serde_json::to_string(&trace).unwrap();
        let back: MapTrace = serde_json::from_str(&json).unwrap();
        assert_eq!(back, trace);
        let unknown = json.replacen("\"east\"", "\"x\":1,\"east\"", 1);
        assert!(serde_json::from_str::<MapTrace>(&unknown).is_err());
    }
}
