//! What an episode reports, as types: `Decision` and `StageMs` from `episode::run`
//! (the deployed runtime and the simulator's episodes), and `EpisodeReport`, the line
//! `imagemanip run` prints per episode, which `mock_loop` and the tests read back.

use serde::{Deserialize, Serialize};

/// How the arm's part of the episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArmOutcome {
    /// The action ran to its end.
    Done,
    /// The action ran and did not reach its goal (a reflex, a limit, no contact).
    Failed,
    /// The arm refused the action (unreachable, outside the workspace, a standing reflex).
    Refused,
    /// The arm holds, awaiting a decision.
    Holding,
    /// The arm stopped (a STOP, a lost robot).
    Stopped,
    /// The episode ended before the action: a silent or dead peer, bad frames, a signal.
    Ended,
}

/// Milliseconds per stage.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StageMs {
    /// From asking for view 1 to the prior (includes waiting for the frame).
    pub capture_to_prior: f64,
    /// How old view 1 was when its prior was done.
    pub frame_age_at_prior: f64,
    pub view_selection: f64,
    pub camera_move: f64,
    /// View 2's wait, refine and act.
    pub refine_act: f64,
    pub retreat: f64,
    pub execute: f64,
    /// From view 2's capture to the decision: how long the robot waited for it.
    pub decision_latency: f64,
}

/// What the episode chose, and what the arm refused on the way (`episode::run`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Decision {
    /// The candidate the camera moved to; none when view 2 was view 1 again.
    #[serde(default)]
    pub view: Option<usize>,
    /// The best pixel of A1 and the contact pixel on A2 (row, column).
    pub p1: [usize; 2],
    pub pixel: [usize; 2],
    /// The contact point and the gripper's approach axis, in the base frame.
    pub point: [f64; 3],
    pub up: [f64; 3],
    /// The critic's score of the action.
    pub score: f32,
    /// Why the candidates tried before the chosen one failed.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub refused_views: Vec<String>,
    /// The move back to view 1's pose, when it failed (the approach then starts where
    /// the arm is).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub retreat_error: Option<String>,
}

/// One episode of `imagemanip run`. An episode that ended early has only `episode`,
/// `arm` (`Ended`) and `reason`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeReport {
    pub episode: u64,
    pub arm: ArmOutcome,
    pub reason: String,
    #[serde(default)]
    pub contact: bool,
    /// How far the executor moved the part's contact point (m).
    #[serde(default)]
    pub moved: f64,
    /// What the pipeline chose; none when the episode ended before.
    #[serde(flatten)]
    pub decision: Option<Decision>,
    #[serde(default)]
    pub ms: Option<StageMs>,
}

impl EpisodeReport {
    /// An episode that ended before its action.
    pub fn ended(episode: u64, reason: String) -> Self {
        Self { episode, arm: ArmOutcome::Ended, reason, contact: false, moved: 0.0, decision: None, ms: None }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_ended_episode_round_trips_as_its_three_fields() {
        let r = EpisodeReport::ended(3, "camera silent".into());
        let text = serde_json::to_string(&r).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!((v["arm"].as_str(), v["episode"].as_u64()), (Some("ended"), Some(3)));
        let three: EpisodeReport =
            serde_json::from_str(r#"{"episode":3,"arm":"ended","reason":"camera silent"}"#).unwrap();
        assert_eq!(three, r);
    }

    #[test]
    fn an_unknown_outcome_is_refused_by_name() {
        let e = serde_json::from_str::<EpisodeReport>(r#"{"episode":0,"arm":"exploded","reason":""}"#).unwrap_err();
        assert!(e.to_string().contains("exploded"), "{e}");
    }
}
