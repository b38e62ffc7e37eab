//! What an agent did over a scored horizon, in the Waymo Open Motion
//! Dataset's eight trajectory types (stationary, straight, straight left or
//! right, left or right turn, left or right U-turn), so that metrics can be
//! broken down by the manoeuvre the truth made.
//!
//! The rule is WOMD's (its motion metrics' track classification), applied to
//! the truth from t = 0 to its last valid state within the horizon:
//! stationary when both end speeds are under 2 m/s and the displacement is
//! under 5 m; else straight when the heading changed by less than 30°
//! (straight left / right when it also moved more than 5 m sideways); else a
//! turn to the side the heading turned to and the displacement lies on, a
//! U-turn when it also ended more than 5 m behind its start. WOMD classifies
//! 8 s futures; over the 3 s horizon of our predictors more of the slow
//! turns read as straight.

use serde::Serialize;

use crate::baseline::wrap_angle_rad;
use crate::AgentState;

/// Under this speed at both ends (m/s), and under
/// [`MAX_STATIONARY_DISPLACEMENT_M`] of displacement, an agent is stationary.
pub const MAX_STATIONARY_SPEED_MPS: f64 = 2.0;
/// See [`MAX_STATIONARY_SPEED_MPS`].
pub const MAX_STATIONARY_DISPLACEMENT_M: f64 = 5.0;
/// The most sideways displacement (m, in the start's frame) of `straight`.
pub const MAX_STRAIGHT_LATERAL_M: f64 = 5.0;
/// Ending further behind the start than this (m, in the start's frame) makes
/// a turn a U-turn.
pub const MIN_U_TURN_LONGITUDINAL_M: f64 = -5.0;
/// The largest heading change (rad) of the straight types.
pub const MAX_STRAIGHT_HEADING_CHANGE_RAD: f64 = std::f64::consts::PI / 6.0;

/// WOMD's trajectory types; `as_str` gives the keys of the reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TrajectoryType {
    Stationary,
    Straight,
    StraightLeft,
    StraightRight,
    LeftTurn,
    LeftUTurn,
    RightTurn,
    RightUTurn,
}

impl TrajectoryType {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Stationary => "stationary",
            Self::Straight => "straight",
            Self::StraightLeft => "straight_left",
            Self::StraightRight => "straight_right",
            Self::LeftTurn => "left_turn",
            Self::LeftUTurn => "left_u_turn",
            Self::RightTurn => "right_turn",
            Self::RightUTurn => "right_u_turn",
        }
    }

    /// Every type but `stationary` and `straight`: a turn, a U-turn or a
    /// straight run that ends more than 5 m sideways.
    pub fn is_manoeuvre(self) -> bool {
        !matches!(self, Self::Stationary | Self::Straight)
    }
}

/// The type of the motion from `start` (t = 0) to the last valid state of
/// `future` (`[T]` truth after t = 0); `None` when `start` or every state of
/// `future` is invalid.
pub fn classify(start: &AgentState, future: &[AgentState]) -> Option<TrajectoryType> {
    let end = future.iter().rev().find(|s| s.valid)?;
    start.valid.then(|| classify_ends(start, end))
}

/// [`classify`] of the two end states.
pub fn classify_ends(start: &AgentState, end: &AgentState) -> TrajectoryType {
    let (dx, dy) = (end.x_m - start.x_m, end.y_m - start.y_m);
    let displacement_m = (dx * dx + dy * dy).sqrt();
    let (sin, cos) = start.heading_rad.sin_cos();
    // The displacement in the start's frame: x ahead, y to the left.
    let ahead_m = dx * cos + dy * sin;
    let left_m = -dx * sin + dy * cos;
    let heading_change_rad = wrap_angle_rad(end.heading_rad - start.heading_rad);
    if start.speed_mps.max(end.speed_mps) < MAX_STATIONARY_SPEED_MPS
        && displacement_m < MAX_STATIONARY_DISPLACEMENT_M
    {
        return TrajectoryType::Stationary;
    }
    if heading_change_rad.abs() < MAX_STRAIGHT_HEADING_CHANGE_RAD {
        return if left_m.abs() < MAX_STRAIGHT_LATERAL_M {
            TrajectoryType::Straight
        } else if left_m < 0.0 {
            TrajectoryType::StraightRight
        } else {
            TrajectoryType::StraightLeft
        };
    }
    let u_turn = ahead_m < MIN_U_TURN_LONGITUDINAL_M;
    match (heading_change_rad < 0.0 && left_m < 0.0, u_turn) {
        (true, true) => TrajectoryType::RightUTurn,
        (true, false) => TrajectoryType::RightTurn,
        (false, true) => TrajectoryType::LeftUTurn,
        (false, false) => TrajectoryType::LeftTurn,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn state(x_m: f64, y_m: f64, heading_rad: f64, speed_mps: f64) -> AgentState {
        AgentState {
            x_m,
            y_m,
            heading_rad,
            speed_mps,
            valid: true,
        }
    }

    /// The end state of a start at (10, 20) heading `h0`, displaced by
    /// (`ahead`, `left`) in its frame and turned by `turn`.
    fn ends(h0: f64, ahead: f64, left: f64, turn: f64, speed: f64) -> TrajectoryType {
        let start = state(10.0, 20.0, h0, speed);
        let (s, c) = h0.sin_cos();
        let end = state(
            10.0 + ahead * c - left * s,
            20.0 + ahead * s + left * c,
            h0 + turn,
            speed,
        );
        classify_ends(&start, &end)
    }

    #[test]
    fn each_type_in_any_start_heading() {
        use TrajectoryType::*;
        for h0 in [0.0, 1.0, -2.5, PI] {
            assert_eq!(ends(h0, 1.0, 0.5, 0.0, 0.5), Stationary, "h0 {h0}");
            // Slow, but 6 m moved: not stationary.
            assert_eq!(ends(h0, 6.0, 0.0, 0.0, 1.5), Straight, "h0 {h0}");
            assert_eq!(ends(h0, 40.0, 1.0, 0.1, 14.0), Straight, "h0 {h0}");
            assert_eq!(ends(h0, 40.0, 6.0, 0.1, 14.0), StraightLeft, "h0 {h0}");
            assert_eq!(ends(h0, 40.0, -6.0, -0.1, 14.0), StraightRight, "h0 {h0}");
            assert_eq!(ends(h0, 12.0, 12.0, FRAC_PI_2, 8.0), LeftTurn, "h0 {h0}");
            assert_eq!(ends(h0, 12.0, -12.0, -FRAC_PI_2, 8.0), RightTurn, "h0 {h0}");
            assert_eq!(ends(h0, -6.0, 8.0, PI - 0.1, 5.0), LeftUTurn, "h0 {h0}");
            assert_eq!(
                ends(h0, -6.0, -8.0, -(PI - 0.1), 5.0),
                RightUTurn,
                "h0 {h0}"
            );
        }
    }

    #[test]
    fn the_heading_change_wraps_at_pi() {
        // From +170° to -170° is a 20° left change: straight, not a turn.
        let start = state(0.0, 0.0, 170f64.to_radians(), 10.0);
        let end = state(-30.0, 1.0, -170f64.to_radians(), 10.0);
        assert_eq!(classify_ends(&start, &end), TrajectoryType::Straight);
    }

    #[test]
    fn classify_reads_the_last_valid_state() {
        let start = state(0.0, 0.0, 0.0, 10.0);
        let mut future = vec![
            state(10.0, 0.0, 0.0, 10.0),
            state(12.0, 12.0, FRAC_PI_2, 8.0),
        ];
        assert_eq!(classify(&start, &future), Some(TrajectoryType::LeftTurn));
        future[1].valid = false;
        assert_eq!(classify(&start, &future), Some(TrajectoryType::Straight));
        future[0].valid = false;
        assert_eq!(classify(&start, &future), None);
        let mut gone = start;
        gone.valid = false;
        assert_eq!(classify(&gone, &[start]), None);
    }
}
