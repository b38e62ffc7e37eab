//! [`PredictorConfig`]: the DESTINE hyperparameters (paper section IV-A), the
//! named presets `paper` and `cpu`, and the ablation switches of the paper's
//! tables III-VI. Saved as JSON beside the weights, so a checkpoint says how it
//! was made and loading it under another config is an error.

use serde::{Deserialize, Serialize};

use crate::{T_OBS, T_PRED};

/// Which goal predictor produces the per-mode goals (paper table IV, and the
/// "goal" column of table III).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum GoalVariant {
    /// No goal predictor: the decoders see only the context encoding.
    None,
    /// The static "learned goal predictor": an MLP on h with `layers` linear
    /// layers (the paper compares 2, 4 and 6).
    LearnedMlp { layers: usize },
    /// The dynamic goal queries of paper eq. (1) with `layers` transformer
    /// layers (the paper compares 2 and 4).
    Dynamic { layers: usize },
}

/// How the temporal transductive alignment masks its attention (paper table V).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TtaMode {
    /// No TTA: the fine decoder's output is final.
    Off,
    /// Full self-attention over the 30 predicted steps.
    NoMask,
    /// Windowed square-subsequent mask: step t sees steps t - tw ..= t.
    Masked,
    /// As `Masked`, with the observed history as extra keys (times <= 0).
    MaskedWithHistory,
}

/// Temporal transductive alignment settings (paper section III-F, eq. 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TtaConfig {
    pub mode: TtaMode,
    /// Attention layers (the paper compares 1 and 2).
    pub layers: usize,
    /// Window tw in 10 Hz steps (paper: 2 s = 20 steps).
    pub window_steps: usize,
    /// Embedding width of the TTA tokens.
    pub hidden_dim: usize,
    /// Attention heads of the TTA layers.
    pub num_heads: usize,
}

/// How the lane vectors an agent attends to are chosen among those whose
/// midpoints lie within the local radius r (issue #13: the nearest 16 of a
/// busy junction cover ~10 m around the agent, half of it behind, while a
/// car drives ~42 m in the 3 s horizon).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum LaneSelection {
    /// Nearest midpoints to the agent first (ties by index): the shipped model.
    Nearest,
    /// Nearest midpoints to a point ahead of the agent first: its position at
    /// t = 0 moved along its heading by `lead_s` seconds at its current speed,
    /// clamped to `min_lead_m ..= max_lead_m` metres (the middle of the
    /// distance it can cover in the horizon). Vectors behind the agent rank
    /// last; the candidates are still those within r of the agent.
    Ahead {
        lead_s: f64,
        min_lead_m: f64,
        max_lead_m: f64,
    },
}

impl LaneSelection {
    /// `lead_s = 1.5` (half the 3 s horizon), 5 m ..= 25 m: with r = 50 m the
    /// preferred region reaches 50 m ahead of a car at 17 m/s.
    pub const AHEAD: LaneSelection = LaneSelection::Ahead {
        lead_s: 1.5,
        min_lead_m: 5.0,
        max_lead_m: 25.0,
    };
}

/// Optional per-vector lane features beyond the centre line, width and
/// intersection flag (issue #13). All off is the shipped model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct LaneFeatureConfig {
    /// Lane type, left/right neighbours, successor/predecessor counts, the
    /// lane's turn direction and those of its successors, the distance to
    /// the lane's end ([`crate::features::LANE_TOPOLOGY_FEATURES`] values;
    /// zero where the scene does not say).
    #[serde(default)]
    pub topology: bool,
    /// The state of the lane's traffic signal, one-hot red / yellow / green
    /// ([`crate::features::LANE_SIGNAL_FEATURES`] values; zero where the
    /// scene has none: Argoverse 2 never has it). An ablation switch.
    #[serde(default)]
    pub signals: bool,
    /// The lane's speed limit and whether the scene knows it
    /// ([`crate::features::LANE_SPEED_FEATURES`] values; zero where it does
    /// not: Argoverse 2 never has it). An ablation switch.
    #[serde(default)]
    pub speed_limits: bool,
}

fn default_lane_selection() -> LaneSelection {
    LaneSelection::Nearest
}

fn default_dropout() -> f64 {
    0.0
}

/// Every hyperparameter of the DESTINE model and its loss.
///
/// Fields added after the shipped weights were made carry serde defaults
/// that give the old behaviour, so the shipped `destine_cpu.config.json`
/// reads back as [`PredictorConfig::cpu`] and predicts as before.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredictorConfig {
    /// Name of the preset this config came from (informational).
    pub preset: String,
    /// Embedding width C (paper: 128).
    pub hidden_dim: usize,
    /// Attention heads (paper: 8).
    pub num_heads: usize,
    /// Hidden width of the transformer MLPs.
    pub ffn_dim: usize,
    /// Number of modes K (paper: 6).
    pub num_modes: usize,
    /// Observed steps at 10 Hz (paper: 20); must equal [`crate::T_OBS`].
    pub obs_steps: usize,
    /// Predicted steps at 10 Hz (paper: 30); must equal [`crate::T_PRED`].
    pub pred_steps: usize,
    /// Radius r of the local patches, metres (paper: 50 m).
    pub local_radius_m: f64,
    /// Most neighbours per agent inside r (the nearest at t = 0 are kept).
    pub max_neighbors: usize,
    /// Pedestrians farther than this from a vehicle (any kind but
    /// pedestrian) are not among its neighbours, metres; `None`: every
    /// agent within r is (issue #16).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pedestrian_neighbor_radius_m: Option<f64>,
    /// A vehicle (any kind but pedestrian) sees as neighbours only the
    /// pedestrians on the roadway at t = 0: on a crossing or a lane that
    /// carries vehicles, not on sidewalks or walking areas (issue #16;
    /// those are the people SUMO's vehicles yield to).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub pedestrian_neighbors_on_roadway: bool,
    /// Most lane vectors per agent inside r (ranked by `lane_selection`).
    pub max_lane_segments: usize,
    /// Lane centre lines are cut into vectors at most this long, metres.
    pub lane_segment_m: f64,
    /// Which lane vectors within r are kept when there are more than
    /// `max_lane_segments`.
    #[serde(default = "default_lane_selection")]
    pub lane_selection: LaneSelection,
    /// Leave out the sidewalks and walking areas (`LaneType::Pedestrian`),
    /// which a closed-loop scene holds and a harvested map archive does not.
    #[serde(default)]
    pub lanes_drivable_only: bool,
    /// Show the model the pedestrian crossings
    /// ([`crate::LaneType::Crossing`]), where vehicles yield to people
    /// (issue #16). Off, as every model before it was trained, they are left
    /// out.
    #[serde(default)]
    pub lanes_keep_crossings: bool,
    /// Extra lane features (topology, signals).
    #[serde(default)]
    pub lane_features: LaneFeatureConfig,
    /// Show the network every agent's kind and size as an Argoverse 2
    /// archive holds them (trucks as vehicles, every vehicle 4.5 x 2.0 m,
    /// see [`crate::dataset::convert::default_size_m`]): what harvested
    /// training windows show, so that the closed loop's trucks and real
    /// sizes are not inputs the model never saw. Off: as the scene says.
    #[serde(default)]
    pub canonical_agent_attributes: bool,
    /// Drop probability applied, in training only, to the encoder's outputs
    /// h_l and h_g `[A, C]` (inverted dropout, seeded per optimizer step);
    /// 0 disables it (the shipped model).
    #[serde(default = "default_dropout")]
    pub dropout: f64,
    /// Temporal transformer layers of the local encoder.
    pub temporal_layers: usize,
    /// Global interaction layers.
    pub global_layers: usize,
    /// Layers of the coarse and of the fine decoder, each.
    pub decoder_layers: usize,
    /// Width D of the features that the dynamic goal filters act on.
    pub goal_filter_dim: usize,
    /// Goal predictor variant.
    pub goal: GoalVariant,
    /// Waypoint (coarse) rate, Hz: 0 (no coarse decoder), 1, 2 or 3 (paper: 1).
    pub waypoint_rate_hz: usize,
    /// Temporal transductive alignment.
    pub tta: TtaConfig,
    /// Loss mixing weights alpha (goal), gamma (waypoints), beta (trajectory).
    pub loss_goal_weight: f64,
    pub loss_waypoint_weight: f64,
    pub loss_traj_weight: f64,
}

/// A config that cannot build a model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("unknown preset {0:?} (expected paper, cpu, cpu2 or mid)")]
    UnknownPreset(String),
    #[error("unknown variant {0:?} (expected traj, goal, goal+wp, full, learned-goal or an ablation name such as goal=learned4, wp=2hz, tta=nomask1)")]
    UnknownVariant(String),
    #[error("invalid config field {field}: {reason}")]
    Invalid { field: &'static str, reason: String },
}

impl Default for PredictorConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl PredictorConfig {
    /// The paper's model (section IV-A): C = 128, 4 layers, 8 heads, r = 50 m,
    /// K = 6, 20 + 30 steps at 10 Hz, waypoints at 1 Hz, dynamic goal queries
    /// with 4 layers, one masked TTA layer with tw = 2 s.
    pub fn paper() -> Self {
        Self {
            preset: "paper".into(),
            hidden_dim: 128,
            num_heads: 8,
            ffn_dim: 512,
            num_modes: 6,
            obs_steps: T_OBS,
            pred_steps: T_PRED,
            local_radius_m: 50.0,
            max_neighbors: 32,
            pedestrian_neighbor_radius_m: None,
            pedestrian_neighbors_on_roadway: false,
            max_lane_segments: 64,
            lane_segment_m: 5.0,
            lane_selection: LaneSelection::Nearest,
            lanes_drivable_only: false,
            lanes_keep_crossings: false,
            lane_features: LaneFeatureConfig::default(),
            canonical_agent_attributes: false,
            dropout: 0.0,
            temporal_layers: 4,
            global_layers: 4,
            decoder_layers: 4,
            goal_filter_dim: 32,
            goal: GoalVariant::Dynamic { layers: 4 },
            waypoint_rate_hz: 1,
            tta: TtaConfig {
                mode: TtaMode::Masked,
                layers: 1,
                window_steps: 20,
                hidden_dim: 64,
                num_heads: 8,
            },
            loss_goal_weight: 1.0,
            loss_waypoint_weight: 1.0,
            loss_traj_weight: 1.0,
        }
    }

    /// A small model for closed-loop use on a 2-core CPU: every agent of a
    /// busy scene at every 100 ms step. Same structure as `paper`, narrower
    /// and shallower.
    pub fn cpu() -> Self {
        Self {
            preset: "cpu".into(),
            hidden_dim: 32,
            num_heads: 4,
            ffn_dim: 64,
            max_neighbors: 8,
            max_lane_segments: 16,
            temporal_layers: 1,
            global_layers: 1,
            decoder_layers: 1,
            goal_filter_dim: 16,
            goal: GoalVariant::Dynamic { layers: 2 },
            tta: TtaConfig {
                mode: TtaMode::Masked,
                layers: 1,
                window_steps: 20,
                hidden_dim: 16,
                num_heads: 1,
            },
            ..Self::paper()
        }
    }

    /// The `cpu` model with the input fixes of issue #13: up to 128 lane
    /// vectors chosen ahead of the agent ([`LaneSelection::AHEAD`]), only
    /// lanes that carry vehicles, the topology features, agents' kinds and
    /// sizes as the training archives hold them, and dropout 0.1 on the
    /// encoder outputs. Its
    /// training recipe is [`crate::train::TrainConfig::for_preset`]`("cpu2")`.
    pub fn cpu2() -> Self {
        Self {
            preset: "cpu2".into(),
            max_lane_segments: 128,
            lane_selection: LaneSelection::AHEAD,
            lanes_drivable_only: true,
            lane_features: LaneFeatureConfig {
                topology: true,
                signals: false,
                speed_limits: false,
            },
            canonical_agent_attributes: true,
            dropout: 0.1,
            ..Self::cpu()
        }
    }

    /// Between `cpu2` and `paper` (issue #13's size study): `cpu2`'s inputs
    /// and recipe, 1.5x as wide (C = 48, FFN 96) with two temporal layers.
    pub fn mid() -> Self {
        Self {
            preset: "mid".into(),
            hidden_dim: 48,
            ffn_dim: 96,
            temporal_layers: 2,
            ..Self::cpu2()
        }
    }

    /// Every preset name, in the order of [`Self::preset`].
    pub const PRESETS: [&'static str; 4] = ["paper", "cpu", "cpu2", "mid"];

    /// A preset by name (`paper`, `cpu`, `cpu2` or `mid`).
    pub fn preset(name: &str) -> Result<Self, ConfigError> {
        match name {
            "paper" => Ok(Self::paper()),
            "cpu" => Ok(Self::cpu()),
            "cpu2" => Ok(Self::cpu2()),
            "mid" => Ok(Self::mid()),
            other => Err(ConfigError::UnknownPreset(other.to_string())),
        }
    }

    /// Number of coarse waypoints: 3 s times the waypoint rate.
    pub fn num_waypoints(&self) -> usize {
        3 * self.waypoint_rate_hz
    }

    /// `[W]` future step indices (1-based, 1..=30) of the coarse waypoints:
    /// t = j / rate seconds rounded to the 10 Hz grid, e.g. 10, 20, 30 at 1 Hz.
    pub fn waypoint_steps(&self) -> Vec<usize> {
        let rate = self.waypoint_rate_hz;
        (1..=self.num_waypoints())
            .map(|j| ((10 * j) as f64 / rate as f64).round() as usize)
            .collect()
    }

    /// Checks every field; a model is only ever built from a valid config.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |field: &'static str, reason: String| Err(ConfigError::Invalid { field, reason });
        if self.obs_steps != T_OBS {
            return bad(
                "obs_steps",
                format!("{} != T_OBS = {T_OBS}", self.obs_steps),
            );
        }
        if self.pred_steps != T_PRED {
            return bad(
                "pred_steps",
                format!("{} != T_PRED = {T_PRED}", self.pred_steps),
            );
        }
        if self.hidden_dim == 0
            || self.num_heads == 0
            || !self.hidden_dim.is_multiple_of(self.num_heads)
        {
            return bad(
                "hidden_dim",
                format!(
                    "{} must be a positive multiple of num_heads = {}",
                    self.hidden_dim, self.num_heads
                ),
            );
        }
        if self.tta.num_heads == 0
            || self.tta.hidden_dim == 0
            || !self.tta.hidden_dim.is_multiple_of(self.tta.num_heads)
        {
            return bad(
                "tta.hidden_dim",
                format!(
                    "{} must be a positive multiple of tta.num_heads = {}",
                    self.tta.hidden_dim, self.tta.num_heads
                ),
            );
        }
        for (field, v) in [
            ("ffn_dim", self.ffn_dim),
            ("num_modes", self.num_modes),
            ("max_neighbors", self.max_neighbors),
            ("max_lane_segments", self.max_lane_segments),
            ("temporal_layers", self.temporal_layers),
            ("global_layers", self.global_layers),
            ("decoder_layers", self.decoder_layers),
            ("goal_filter_dim", self.goal_filter_dim),
        ] {
            if v == 0 {
                return bad(field, "must be positive".into());
            }
        }
        if !(self.local_radius_m.is_finite() && self.local_radius_m > 0.0) {
            return bad("local_radius_m", format!("{}", self.local_radius_m));
        }
        if let Some(r) = self.pedestrian_neighbor_radius_m {
            if !(r.is_finite() && r > 0.0) {
                return bad("pedestrian_neighbor_radius_m", format!("{r}"));
            }
        }
        if !(self.lane_segment_m.is_finite() && self.lane_segment_m > 0.0) {
            return bad("lane_segment_m", format!("{}", self.lane_segment_m));
        }
        if let LaneSelection::Ahead {
            lead_s,
            min_lead_m,
            max_lead_m,
        } = self.lane_selection
        {
            let ok = lead_s.is_finite()
                && lead_s >= 0.0
                && min_lead_m.is_finite()
                && min_lead_m >= 0.0
                && max_lead_m.is_finite()
                && max_lead_m >= min_lead_m;
            if !ok {
                return bad(
                    "lane_selection",
                    format!(
                        "ahead: lead_s {lead_s} must be >= 0 and 0 <= min_lead_m {min_lead_m} <= max_lead_m {max_lead_m}"
                    ),
                );
            }
        }
        if !(self.dropout.is_finite() && (0.0..1.0).contains(&self.dropout)) {
            return bad("dropout", format!("{} not in [0, 1)", self.dropout));
        }
        match self.goal {
            GoalVariant::None => {}
            GoalVariant::LearnedMlp { layers } if [2, 4, 6].contains(&layers) => {}
            GoalVariant::Dynamic { layers } if [2, 4].contains(&layers) => {}
            GoalVariant::LearnedMlp { layers } => {
                return bad("goal", format!("learned MLP layers {layers} not in 2/4/6"));
            }
            GoalVariant::Dynamic { layers } => {
                return bad("goal", format!("dynamic layers {layers} not in 2/4"));
            }
        }
        if self.waypoint_rate_hz > 3 {
            return bad(
                "waypoint_rate_hz",
                format!("{} not in 0..=3", self.waypoint_rate_hz),
            );
        }
        if self.tta.mode != TtaMode::Off && !(1..=2).contains(&self.tta.layers) {
            return bad("tta.layers", format!("{} not in 1..=2", self.tta.layers));
        }
        if self.tta.window_steps == 0 {
            return bad("tta.window_steps", "must be positive".into());
        }
        Ok(())
    }

    /// The module ablation of the paper's Table III, stacked on this config
    /// (`traj`: trajectory only, no goal, no waypoints, no TTA; `goal`: +
    /// dynamic goal; `goal+wp`: + 1 Hz waypoints; `full`: + TTA, this config
    /// itself), and Table IV's `learned-goal` (`full` with a learned 2-layer
    /// MLP goal instead of the dynamic one). Any name of
    /// [`Self::ablation_variants`] is accepted too.
    pub fn module_variant(&self, name: &str) -> Result<Self, ConfigError> {
        let mut c = self.clone();
        match name {
            "full" => {}
            "traj" | "goal" | "goal+wp" => {
                c.tta.mode = TtaMode::Off;
                if name != "goal+wp" {
                    c.waypoint_rate_hz = 0;
                }
                if name == "traj" {
                    c.goal = GoalVariant::None;
                }
            }
            "learned-goal" => c.goal = GoalVariant::LearnedMlp { layers: 2 },
            other => {
                return self
                    .ablation_variants()
                    .into_iter()
                    .find(|(n, _)| n == other)
                    .map(|(_, v)| v)
                    .ok_or_else(|| ConfigError::UnknownVariant(other.to_string()))
            }
        }
        c.validate()?;
        Ok(c)
    }

    /// Every ablation variant of the paper's tables III-VI, applied to `self`,
    /// with a short label (`goal=dynamic4`, `wp=2hz`, `tta=masked_hist1`, ...).
    pub fn ablation_variants(&self) -> Vec<(String, PredictorConfig)> {
        let mut out = Vec::new();
        let with = |f: &dyn Fn(&mut PredictorConfig)| {
            let mut c = self.clone();
            f(&mut c);
            c
        };
        out.push((
            "goal=none".to_string(),
            with(&|c| c.goal = GoalVariant::None),
        ));
        for layers in [2, 4, 6] {
            out.push((
                format!("goal=learned{layers}"),
                with(&|c| c.goal = GoalVariant::LearnedMlp { layers }),
            ));
        }
        for layers in [2, 4] {
            out.push((
                format!("goal=dynamic{layers}"),
                with(&|c| c.goal = GoalVariant::Dynamic { layers }),
            ));
        }
        for rate in 0..=3 {
            out.push((format!("wp={rate}hz"), with(&|c| c.waypoint_rate_hz = rate)));
        }
        out.push(("tta=off".to_string(), with(&|c| c.tta.mode = TtaMode::Off)));
        for (name, mode) in [
            ("nomask", TtaMode::NoMask),
            ("masked", TtaMode::Masked),
            ("masked_hist", TtaMode::MaskedWithHistory),
        ] {
            for layers in [1, 2] {
                out.push((
                    format!("tta={name}{layers}"),
                    with(&|c| {
                        c.tta.mode = mode;
                        c.tta.layers = layers;
                    }),
                ));
            }
        }
        out
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// The shipped weights' config, as written beside them before the
    /// issue-13 switches existed, reads with every switch off.
    #[test]
    fn shipped_config_reads_with_every_new_switch_off() {
        let text = include_str!("../weights/destine_cpu.config.json");
        let raw: serde_json::Value = serde_json::from_str(text).unwrap();
        for key in [
            "lane_selection",
            "lanes_drivable_only",
            "lane_features",
            "dropout",
        ] {
            assert!(raw.get(key).is_none(), "the shipped config predates {key}");
        }
        let c: PredictorConfig = serde_json::from_str(text).unwrap();
        assert_eq!(c, PredictorConfig::cpu());
        assert_eq!(c.lane_selection, LaneSelection::Nearest);
        assert!(!c.lanes_drivable_only);
        assert_eq!(c.lane_features, LaneFeatureConfig::default());
        assert_eq!(c.dropout, 0.0);
        assert!(!c.canonical_agent_attributes);
        assert_eq!(c.max_lane_segments, 16);
    }

    #[test]
    fn cpu2_is_cpu_with_the_fixes() {
        let (cpu, cpu2) = (PredictorConfig::cpu(), PredictorConfig::cpu2());
        cpu2.validate().unwrap();
        assert_eq!(PredictorConfig::preset("cpu2").unwrap(), cpu2);
        assert_eq!(cpu2.max_lane_segments, 128);
        assert_eq!(cpu2.lane_selection, LaneSelection::AHEAD);
        assert!(cpu2.lanes_drivable_only && cpu2.lane_features.topology);
        assert!(!cpu2.lane_features.signals);
        assert!(cpu2.canonical_agent_attributes);
        // The rest of the architecture is cpu's.
        let back = PredictorConfig {
            preset: cpu.preset.clone(),
            max_lane_segments: cpu.max_lane_segments,
            lane_selection: cpu.lane_selection,
            lanes_drivable_only: cpu.lanes_drivable_only,
            lane_features: cpu.lane_features,
            canonical_agent_attributes: cpu.canonical_agent_attributes,
            dropout: cpu.dropout,
            ..cpu2.clone()
        };
        assert_eq!(back, cpu);
        for name in PredictorConfig::PRESETS {
            assert_eq!(PredictorConfig::preset(name).unwrap().preset, name);
        }
        let bad = |f: &dyn Fn(&mut PredictorConfig)| {
            let mut c = cpu2.clone();
            f(&mut c);
            c.validate().is_err()
        };
        assert!(bad(&|c| c.dropout = 1.0));
        assert!(bad(&|c| c.dropout = -0.1));
        assert!(bad(&|c| {
            c.lane_selection = LaneSelection::Ahead {
                lead_s: 1.0,
                min_lead_m: 10.0,
                max_lead_m: 5.0,
            }
        }));
    }

    #[test]
    fn presets_are_valid_and_roundtrip() {
        for c in [
            PredictorConfig::paper(),
            PredictorConfig::cpu(),
            PredictorConfig::cpu2(),
            PredictorConfig::mid(),
        ] {
            c.validate().unwrap();
            let s = serde_json::to_string(&c).unwrap();
            let back: PredictorConfig = serde_json::from_str(&s).unwrap();
            assert_eq!(back, c);
            for (_, v) in c.ablation_variants() {
                v.validate().unwrap();
            }
        }
        assert_eq!(PredictorConfig::paper().waypoint_steps(), vec![10, 20, 30]);
        let mut c = PredictorConfig::paper();
        c.waypoint_rate_hz = 3;
        assert_eq!(c.waypoint_steps(), vec![3, 7, 10, 13, 17, 20, 23, 27, 30]);
        c.goal = GoalVariant::Dynamic { layers: 3 };
        assert!(c.validate().is_err());
        assert!(PredictorConfig::preset("gpu").is_err());
        let cpu = PredictorConfig::cpu();
        let traj = cpu.module_variant("traj").unwrap();
        assert_eq!(
            (traj.goal, traj.waypoint_rate_hz, traj.tta.mode),
            (GoalVariant::None, 0, TtaMode::Off)
        );
        let wp = cpu.module_variant("goal+wp").unwrap();
        assert_eq!(
            (wp.goal, wp.waypoint_rate_hz),
            (cpu.goal, cpu.waypoint_rate_hz)
        );
        assert_eq!(wp.tta.mode, TtaMode::Off);
        assert_eq!(cpu.module_variant("full").unwrap(), cpu);
        assert_eq!(
            cpu.module_variant("learned-goal").unwrap().goal,
            GoalVariant::LearnedMlp { layers: 2 }
        );
        assert_eq!(cpu.module_variant("wp=2hz").unwrap().waypoint_rate_hz, 2);
        assert!(cpu.module_variant("everything").is_err());
    }
}
