//! The training objective (paper section III-G):
//! `L = alpha L_goal + gamma L_wp + beta L_traj`, with
//! L_goal = Gaussian NLL + Huber, L_wp = Huber, L_traj = Laplace NLL + Huber +
//! cross-entropy on the mode confidences. NLL and Huber use only the best
//! mode by FDE (error at the last observed future step).

use candle_core::{Result, Tensor, D};

use crate::config::PredictorConfig;
use crate::features::TargetBatch;
use crate::model::ModelOutput;
use crate::T_PRED;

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

/// Computes the loss. Agents whose future is entirely unobserved (or that
/// are not scored) contribute nothing.
pub fn destine_loss(
    cfg: &PredictorConfig,
    out: &ModelOutput,
    tgt: &TargetBatch,
) -> Result<LossParts> {
    let dev = out.traj_m.device();
    let (a, k, t, _) = out.traj_m.dims4()?;
    // Host side: best mode by FDE at the last valid step, per-agent weights.
    let traj_host: Vec<f32> = out.traj_m.detach().flatten_all()?.to_vec1()?;
    let mut best_onehot = vec![0f32; a * k];
    let mut agent_w = vec![0f32; a];
    let mut step_w = vec![0f32; a * t];
    let (mut n, mut sum_ade, mut sum_fde) = (0usize, 0.0f64, 0.0f64);
    for i in 0..a {
        let valid = &tgt.valid_host[i];
        let nv = valid.iter().filter(|v| **v).count();
        let Some(last) = valid.iter().rposition(|v| *v) else {
            continue;
        };
        n += 1;
        agent_w[i] = 1.0;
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
    let denom = n.max(1) as f64;
    let best_onehot = Tensor::from_vec(best_onehot, (a, k), dev)?;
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
    let ce = (pick(&logp, &best_onehot)?.neg()? * &agent_w)?.sum_all()?;
    let mut total = ((&traj_nll + &traj_huber)? + &ce)?.affine(cfg.loss_traj_weight, 0.0)?;

    let mut goal_v = 0.0;
    if let Some(goal) = &out.goal {
        // Gaussian NLL + Huber at the last step, only where it is observed.
        let gw = (&tgt.goal_valid / denom)?;
        let g = tgt.goal_m.unsqueeze(1)?;
        let d = goal.mean_m.broadcast_sub(&g)?;
        let s = &goal.scale_m;
        let gnll = (s.log()? + (d.div(s)?.sqr()? * 0.5)?)?.sum(D::Minus1)?;
        let ghub = huber(&d)?.sum(D::Minus1)?;
        let lg = (pick(&(gnll + ghub)?, &best_onehot)? * gw)?.sum_all()?;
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
