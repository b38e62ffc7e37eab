//! The training objective (paper section III-G):
//! `L = alpha L_goal + gamma L_wp + beta L_traj`, with
//! L_goal = Gaussian NLL + Huber, L_wp = Huber, L_traj = Laplace NLL + Huber +
//! cross-entropy on the mode confidences. NLL and Huber use only the best
//! mode by FDE (error at the last observed future step); with
//! [`GoalWta::Goal`] the goal loss uses the mode whose goal is nearest the
//! true one instead (see [`LossOptions`]).

use candle_core::{Result, Tensor, D};
use serde::{Deserialize, Serialize};

use crate::config::PredictorConfig;
use crate::features::TargetBatch;
use crate::model::ModelOutput;
use crate::T_PRED;

/// Which mode the goal loss (and, under teacher forcing, the confidence
/// target) trains: the winner-take-all choice of the goal predictor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GoalWta {
    /// The mode with the lowest trajectory FDE (the shipped model). Under
    /// teacher forcing every mode's decoders see the same true goal, so this
    /// choice says nothing about the goals: they regress to their mean.
    #[default]
    Trajectory,
    /// The mode whose predicted goal is nearest the true goal (where the
    /// last future step is observed; the trajectory's choice elsewhere).
    /// In teacher-forced batches it is also the confidence target, since
    /// the trajectories then differ only by mode index.
    Goal,
}

/// Training options of the loss; the default is the shipped model's loss.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LossOptions {
    pub goal_wta: GoalWta,
    /// Label smoothing epsilon of the mode classification: the target is
    /// `(1 - eps)` on the chosen mode plus `eps / K` on every mode; 0 is a
    /// hard target.
    pub label_smoothing: f64,
    /// Whether the batch ran with ground-truth goals (see [`GoalWta::Goal`]).
    pub teacher_forced: bool,
}

/// `[A]` per agent, the mode whose goal `goal_m` `[A, K, 2]` is nearest the
/// true goal `truth_m` `[A, 2]`, where `valid` `[A]`; `None` elsewhere (ties:
/// the lower index).
pub fn nearest_goal_modes(
    goal_m: &Tensor,
    truth_m: &Tensor,
    valid: &Tensor,
) -> Result<Vec<Option<usize>>> {
    let (a, k, _) = goal_m.dims3()?;
    let g: Vec<f32> = goal_m.detach().flatten_all()?.to_vec1()?;
    let t: Vec<f32> = truth_m.detach().flatten_all()?.to_vec1()?;
    let v: Vec<f32> = valid.detach().flatten_all()?.to_vec1()?;
    Ok((0..a)
        .map(|i| {
            if v[i] <= 0.0 {
                return None;
            }
            let mut best = (0usize, f64::INFINITY);
            for m in 0..k {
                let o = (i * k + m) * 2;
                let dx = f64::from(g[o]) - f64::from(t[i * 2]);
                let dy = f64::from(g[o + 1]) - f64::from(t[i * 2 + 1]);
                let d = dx.hypot(dy);
                if d < best.1 {
                    best = (m, d);
                }
            }
            Some(best.0)
        })
        .collect())
}

/// The loss and its parts for one batch.
#[derive(Debug, Clone)]
pub struct LossParts {
    /// The scalar to minimize.
    pub total: Tensor,
    pub goal: f64,
    pub waypoint: f64,
    pub traj_nll: f64,
    pub traj_huber: f64,
    pub confidence_ce: f64,
    /// Scored agents with at least one observed future step.
    pub num_agents: usize,
    /// Sums over those agents (divide by `num_agents`) of the best mode's
    /// ADE and FDE, metres.
    pub sum_min_ade_m: f64,
    pub sum_min_fde_m: f64,
}

/// Smooth L1 (Huber, delta = 1), elementwise.
pub fn huber(x: &Tensor) -> Result<Tensor> {
    let a = x.abs()?;
    let q = a.clamp(0.0f32, 1.0f32)?;
    (q.sqr()? * 0.5)? + (a - q)?
}

/// `[A, K]` per-mode values -> `[A]` the best mode's value.
fn pick(per_mode: &Tensor, best_onehot: &Tensor) -> Result<Tensor> {
    (per_mode * best_onehot)?.sum(1)
}

/// Computes the loss of the shipped model (`LossOptions::default()`).
/// Agents whose future is entirely unobserved (or that are not scored)
/// contribute nothing.
pub fn destine_loss(
    cfg: &PredictorConfig,
    out: &ModelOutput,
    tgt: &TargetBatch,
) -> Result<LossParts> {
    destine_loss_with(cfg, out, tgt, &LossOptions::default())
}

/// Computes the loss under `opts`.
pub fn destine_loss_with(
    cfg: &PredictorConfig,
    out: &ModelOutput,
    tgt: &TargetBatch,
    opts: &LossOptions,
) -> Result<LossParts> {
    let dev = out.traj_m.device();
    let (a, k, t, _) = out.traj_m.dims4()?;
    // Host side: best mode by FDE at the last valid step, per-agent weights.
    let traj_host: Vec<f32> = out.traj_m.detach().flatten_all()?.to_vec1()?;
    let mut best_onehot = vec![0f32; a * k];
    let mut agent_w = vec![0f32; a];
    let mut step_w = vec![0f32; a * t];
    let (mut n, mut sum_ade, mut sum_fde) = (0usize, 0.0f64, 0.0f64);
    // The loss is the agents' weighted mean (their count when all weigh 1).
    let mut weight_sum = 0.0f64;
    for i in 0..a {
        let valid = &tgt.valid_host[i];
        let nv = valid.iter().filter(|v| **v).count();
        let Some(last) = valid.iter().rposition(|v| *v) else {
            continue;
        };
        n += 1;
        agent_w[i] = tgt.agent_weight_host.get(i).copied().unwrap_or(1.0);
        weight_sum += f64::from(agent_w[i]);
        for (s, v) in valid.iter().enumerate() {
            if *v {
                step_w[i * t + s] = 1.0 / nv as f32;
            }
        }
        let err = |m: usize, s: usize| {
            let o = ((i * k + m) * t + s) * 2;
            let g = tgt.future_host[i][s];
            let dx = f64::from(traj_host[o]) - g[0];
            let dy = f64::from(traj_host[o + 1]) - g[1];
            (dx * dx + dy * dy).sqrt()
        };
        let mut best = (0usize, f64::INFINITY);
        for m in 0..k {
            let fde = err(m, last);
            if fde < best.1 {
                best = (m, fde);
            }
        }
        best_onehot[i * k + best.0] = 1.0;
        sum_fde += best.1;
        sum_ade += (0..t)
            .filter(|s| valid[*s])
            .map(|s| err(best.0, s))
            .sum::<f64>()
            / nv as f64;
    }
    let denom = if weight_sum > 0.0 { weight_sum } else { 1.0 };
    // The goal's mode: by goal distance under GoalWta::Goal (where the goal
    // is observed), else the trajectory's.
    let goal_modes = match (&out.goal, opts.goal_wta) {
        (Some(goal), GoalWta::Goal) => Some(nearest_goal_modes(
            &goal.mean_m,
            &tgt.goal_m,
            &tgt.goal_valid,
        )?),
        _ => None,
    };
    let goal_onehot = match &goal_modes {
        Some(modes) => {
            let mut v = best_onehot.clone();
            for (i, m) in modes.iter().enumerate() {
                if let Some(m) = m {
                    v[i * k..(i + 1) * k].fill(0.0);
                    v[i * k + m] = 1.0;
                }
            }
            Some(Tensor::from_vec(v, (a, k), dev)?)
        }
        None => None,
    };
    let best_onehot = Tensor::from_vec(best_onehot, (a, k), dev)?;
    let goal_onehot = goal_onehot.unwrap_or_else(|| best_onehot.clone());
    // The confidence target: the goal's mode in teacher-forced batches under
    // GoalWta::Goal, else the trajectory's; smoothed by label_smoothing.
    let class_onehot = if opts.teacher_forced && opts.goal_wta == GoalWta::Goal {
        &goal_onehot
    } else {
        &best_onehot
    };
    let eps = opts.label_smoothing;
    let class_target = if eps > 0.0 {
        ((class_onehot * (1.0 - eps))? + eps / k as f64)?
    } else {
        class_onehot.clone()
    };
    let agent_w = (Tensor::from_vec(agent_w, a, dev)? / denom)?;
    // [A, 1, T]
    let step_w = Tensor::from_vec(step_w, (a, 1, t), dev)?;

    // Trajectory: Laplace NLL and Huber per mode, [A, K].
    let fut = tgt.future_m.unsqueeze(1)?;
    let diff = out.traj_m.broadcast_sub(&fut)?;
    let b = &out.traj_scale_m;
    let nll = ((b * 2.0)?.log()? + diff.abs()?.div(b)?)?.sum(D::Minus1)?;
    let nll = nll.broadcast_mul(&step_w)?.sum(D::Minus1)?;
    let hub = huber(&diff)?
        .sum(D::Minus1)?
        .broadcast_mul(&step_w)?
        .sum(D::Minus1)?;
    let traj_nll = (pick(&nll, &best_onehot)? * &agent_w)?.sum_all()?;
    let traj_huber = (pick(&hub, &best_onehot)? * &agent_w)?.sum_all()?;
    // Cross-entropy on the confidences.
    let logp = candle_nn::ops::log_softmax(&out.logits, D::Minus1)?;
    let ce = (pick(&logp, &class_target)?.neg()? * &agent_w)?.sum_all()?;
    let mut total = ((&traj_nll + &traj_huber)? + &ce)?.affine(cfg.loss_traj_weight, 0.0)?;

    let mut goal_v = 0.0;
    if let Some(goal) = &out.goal {
        // Gaussian NLL + Huber at the last step, only where it is observed.
        let gw = (&tgt.goal_valid * &agent_w)?;
        let g = tgt.goal_m.unsqueeze(1)?;
        let d = goal.mean_m.broadcast_sub(&g)?;
        let s = &goal.scale_m;
        let gnll = (s.log()? + (d.div(s)?.sqr()? * 0.5)?)?.sum(D::Minus1)?;
        let ghub = huber(&d)?.sum(D::Minus1)?;
        let lg = (pick(&(gnll + ghub)?, &goal_onehot)? * gw)?.sum_all()?;
        goal_v = f64::from(lg.to_scalar::<f32>()?);
        total = (total + lg.affine(cfg.loss_goal_weight, 0.0)?)?;
    }
    let mut wp_v = 0.0;
    if let Some(wp) = &out.waypoints_m {
        let steps: Vec<u32> = cfg
            .waypoint_steps()
            .iter()
            .map(|s| (s.clamp(&1, &T_PRED) - 1) as u32)
            .collect();
        let nw = steps.len();
        let idx = Tensor::from_vec(steps, nw, dev)?;
        // [A, W, 2] and [A, W]
        let gt = tgt.future_m.index_select(&idx, 1)?;
        let vw = tgt.valid.index_select(&idx, 1)?;
        let cnt = vw.sum_keepdim(1)?.clamp(1.0f32, f32::MAX)?;
        let vw = vw.broadcast_div(&cnt)?.unsqueeze(1)?;
        let d = wp.broadcast_sub(&gt.unsqueeze(1)?)?;
        let h = huber(&d)?
            .sum(D::Minus1)?
            .broadcast_mul(&vw)?
            .sum(D::Minus1)?;
        let lw = (pick(&h, &best_onehot)? * &agent_w)?.sum_all()?;
        wp_v = f64::from(lw.to_scalar::<f32>()?);
        total = (total + lw.affine(cfg.loss_waypoint_weight, 0.0)?)?;
    }
    let scalar = |x: &Tensor| -> Result<f64> { Ok(f64::from(x.to_scalar::<f32>()?)) };
    Ok(LossParts {
        goal: goal_v,
        waypoint: wp_v,
        traj_nll: scalar(&traj_nll)?,
        traj_huber: scalar(&traj_huber)?,
        confidence_ce: scalar(&ce)?,
        total,
        num_agents: n,
        sum_min_ade_m: sum_ade,
        sum_min_fde_m: sum_fde,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::features::{build_targets, AgentFrame};
    use crate::goal::GoalOutput;
    use crate::AgentState;
    use candle_core::{DType, Device, Var};

    const K: usize = 3;

    /// One agent driving straight to (30, 0) in 3 s; mode 0's trajectory
    /// ends nearest the truth, mode 2's goal is nearest the true goal.
    struct Case {
        goal_mean: Var,
        logits: Var,
        out: ModelOutput,
        tgt: TargetBatch,
    }

    /// `[T_PRED]` truth along `heading_rad` from the origin, 1 m a step.
    fn future_along(heading_rad: f64) -> Vec<AgentState> {
        (1..=T_PRED)
            .map(|t| AgentState {
                x_m: t as f64 * heading_rad.cos(),
                y_m: t as f64 * heading_rad.sin(),
                heading_rad,
                speed_mps: 10.0,
                valid: true,
            })
            .collect()
    }

    fn case() -> Case {
        let dev = Device::Cpu;
        let frame = AgentFrame::new(0.0, 0.0, 0.0);
        let future = future_along(0.0);
        let tgt = build_targets(&[frame], &[&future], &[true], &dev).unwrap();
        // Trajectories: straight lines to these endpoints.
        let ends = [[29.0, 0.0], [0.0, 30.0], [10.0, 0.0]];
        let mut traj = Vec::new();
        for e in ends {
            for t in 1..=T_PRED {
                let f = t as f32 / T_PRED as f32;
                traj.push(e[0] as f32 * f);
                traj.push(e[1] as f32 * f);
            }
        }
        let traj_m = Tensor::from_vec(traj, (1, K, T_PRED, 2), &dev).unwrap();
        let goal_mean = Var::from_tensor(
            &Tensor::from_vec(vec![0.0f32, -30.0, -5.0, 5.0, 30.5, 0.0], (1, K, 2), &dev).unwrap(),
        )
        .unwrap();
        let logits =
            Var::from_tensor(&Tensor::from_vec(vec![2.0f32, 0.0, 0.0], (1, K), &dev).unwrap())
                .unwrap();
        let out = ModelOutput {
            goal: Some(GoalOutput {
                mean_m: goal_mean.as_tensor().clone(),
                scale_m: Tensor::ones((1, K, 2), DType::F32, &dev).unwrap(),
                logit: Tensor::zeros((1, K), DType::F32, &dev).unwrap(),
            }),
            waypoints_m: None,
            traj_scale_m: Tensor::ones((1, K, T_PRED, 2), DType::F32, &dev).unwrap(),
            traj_m,
            logits: logits.as_tensor().clone(),
        };
        Case {
            goal_mean,
            logits,
            out,
            tgt,
        }
    }

    fn loss(c: &Case, opts: LossOptions) -> (LossParts, Vec<f32>, Vec<f32>) {
        let cfg = PredictorConfig::cpu();
        let parts = destine_loss_with(&cfg, &c.out, &c.tgt, &opts).unwrap();
        let grads = parts.total.backward().unwrap();
        let g = |v: &Var| -> Vec<f32> {
            grads
                .get(v.as_tensor())
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap()
        };
        let (gg, gl) = (g(&c.goal_mean), g(&c.logits));
        (parts, gg, gl)
    }

    /// The modes whose goal mean gets a gradient.
    fn trained_goals(grad: &[f32]) -> Vec<usize> {
        (0..K)
            .filter(|m| grad[m * 2] != 0.0 || grad[m * 2 + 1] != 0.0)
            .collect()
    }

    /// The mode the confidence loss pulls up (the most negative gradient).
    fn class_target(grad: &[f32]) -> usize {
        (0..K).min_by(|a, b| grad[*a].total_cmp(&grad[*b])).unwrap()
    }

    #[test]
    fn goal_wta_trains_the_goal_nearest_the_truth() {
        let c = case();
        let goal = nearest_goal_modes(
            &c.out.goal.as_ref().unwrap().mean_m,
            &c.tgt.goal_m,
            &c.tgt.goal_valid,
        )
        .unwrap();
        assert_eq!(goal, vec![Some(2)]);
        let (_, gg, gl) = loss(&c, LossOptions::default());
        assert_eq!(trained_goals(&gg), vec![0], "trajectory WTA: mode 0's goal");
        assert_eq!(class_target(&gl), 0);
        for teacher_forced in [false, true] {
            let opts = LossOptions {
                goal_wta: GoalWta::Goal,
                teacher_forced,
                ..LossOptions::default()
            };
            let (_, gg, gl) = loss(&c, opts);
            assert_eq!(trained_goals(&gg), vec![2], "goal WTA: mode 2's goal");
            // The confidence target follows the goal only under teacher forcing.
            assert_eq!(class_target(&gl), if teacher_forced { 2 } else { 0 });
        }
        // Without an observed goal, the goal's mode is the trajectory's.
        let mut c = case();
        c.tgt.goal_valid = Tensor::zeros(1, DType::F32, &Device::Cpu).unwrap();
        let none = nearest_goal_modes(
            &c.out.goal.as_ref().unwrap().mean_m,
            &c.tgt.goal_m,
            &c.tgt.goal_valid,
        )
        .unwrap();
        assert_eq!(none, vec![None]);
    }

    #[test]
    fn label_smoothing_spreads_the_target() {
        let c = case();
        let (hard, _, gl_hard) = loss(&c, LossOptions::default());
        let eps = 0.3;
        let (soft, _, gl_soft) = loss(
            &c,
            LossOptions {
                label_smoothing: eps,
                ..LossOptions::default()
            },
        );
        // logits [2, 0, 0]: log p = [2 - z, -z, -z], z = ln(e^2 + 2).
        let z = (2f64.exp() + 2.0).ln();
        let logp = [2.0 - z, -z, -z];
        let q0 = 1.0 - eps + eps / K as f64;
        let expect = -(q0 * logp[0] + eps / K as f64 * (logp[1] + logp[2]));
        assert!((hard.confidence_ce + logp[0]).abs() < 1e-5);
        assert!(
            (soft.confidence_ce - expect).abs() < 1e-5,
            "{}",
            soft.confidence_ce
        );
        // The gradient on the other modes' logits: p_m - q_m, smaller with smoothing.
        assert!(gl_soft[1] < gl_hard[1]);
        // Everything but the confidence term is unchanged.
        assert_eq!(hard.traj_nll, soft.traj_nll);
        assert_eq!(hard.goal, soft.goal);
    }

    #[test]
    fn default_options_are_the_shipped_loss() {
        let c = case();
        let cfg = PredictorConfig::cpu();
        let a = destine_loss(&cfg, &c.out, &c.tgt).unwrap();
        let b = destine_loss_with(&cfg, &c.out, &c.tgt, &LossOptions::default()).unwrap();
        assert_eq!(
            a.total.to_scalar::<f32>().unwrap(),
            b.total.to_scalar::<f32>().unwrap()
        );
    }

    /// The loss is the agents' weighted mean: two agents with losses l0 and
    /// l1 alone give (l0 + w l1) / (1 + w) together.
    #[test]
    fn agent_weights_give_a_weighted_mean() {
        let dev = Device::Cpu;
        let cfg = PredictorConfig::cpu();
        let frame = AgentFrame::new(0.0, 0.0, 0.0);
        let total = |c: &Case| {
            let parts = destine_loss_with(&cfg, &c.out, &c.tgt, &LossOptions::default()).unwrap();
            f64::from(parts.total.to_scalar::<f32>().unwrap())
        };
        let straight = case();
        let mut left = case();
        let (f0, f1) = (future_along(0.0), future_along(1.2));
        left.tgt = build_targets(&[frame], &[&f1], &[true], &dev).unwrap();
        let (l0, l1) = (total(&straight), total(&left));
        assert!((l0 - l1).abs() > 1.0, "{l0} {l1}");
        let o = &straight.out;
        let g = o.goal.as_ref().unwrap();
        let twice = |t: &Tensor| Tensor::cat(&[t, t], 0).unwrap();
        let mut both = case();
        both.out = ModelOutput {
            goal: Some(GoalOutput {
                mean_m: twice(&g.mean_m),
                scale_m: twice(&g.scale_m),
                logit: twice(&g.logit),
            }),
            waypoints_m: None,
            traj_scale_m: twice(&o.traj_scale_m),
            traj_m: twice(&o.traj_m),
            logits: twice(&o.logits),
        };
        both.tgt = build_targets(&[frame, frame], &[&f0, &f1], &[true, true], &dev).unwrap();
        assert_eq!(both.tgt.agent_weight_host, vec![1.0, 1.0]);
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-5 * b.abs().max(1.0);
        assert!(close(total(&both), (l0 + l1) / 2.0), "{}", total(&both));
        both.tgt.agent_weight_host = vec![1.0, 3.0];
        let weighted = total(&both);
        assert!(
            close(weighted, (l0 + 3.0 * l1) / 4.0),
            "{weighted} {l0} {l1}"
        );
    }
}
