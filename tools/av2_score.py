#!/usr/bin/env python3
"""An independent scorer of Argoverse 2 motion-forecasting submissions.

Written from the av2-api conventions (``av2.datasets.motion_forecasting.eval``:
``metrics.py`` and ``submission.py``), not from destine's Rust code, so that
``destine eval --predictions`` can be checked against it.

    av2_score.py --data DIR --predictions SUB.parquet [--horizon-steps N] [--json OUT]

What it does, per scenario folder under DIR (``scenario_<id>.parquet``):

- t = 0 is the focal track's last observed timestep (AV2: 49); the future
  is the ``N`` timesteps after it, by default every timestep the file has
  after it (AV2: 60, the official 6 s).
- Scored tracks are those of category SCORED_TRACK (2) or FOCAL_TRACK (3)
  that have a state at t = 0. Their future must be complete (it is in AV2):
  a missing timestep is an error.
- Submission rows (one per scenario, track and mode) are grouped by
  (scenario, track); modes are sorted by descending probability (ties: file
  order). Probabilities must lie in [0, 1] and sum to 1 per track
  (numpy.isclose), trajectories must be finite and at least N points long
  (the first N are scored).
- K = 1 is the most probable mode; K = 6 the six most probable. Over the K
  modes kept, probabilities are renormalized to sum to 1
  (``compute_brier_fde(..., normalize=True)``); the best mode is the one with
  the lowest FDE (ties: the more probable); minADE is that mode's ADE (the
  mean L2 error over the N steps), minFDE its L2 error at step N, a miss a
  minFDE above 2 m, brier-minFDE = minFDE + (1 - p_best)^2, minDE@ts its
  error at step 10 t (for every whole second t <= N / 10).
- Every metric is averaged over the scored tracks that have a prediction;
  tracks without one are counted in ``agents_missing``.

Only pyarrow is needed (plain Python arithmetic, no numpy). The JSON it
writes has ``horizon_steps``, ``scenarios``, ``agents``, ``agents_missing``
and ``k1``/``k6`` with ``count, min_ade_m, min_fde_m, miss_rate,
brier_min_fde_m, min_de_<t>s_m``.
"""

import argparse
import json
import math
import os
import sys

import pyarrow.parquet as pq

MISS_THRESHOLD_M = 2.0
SCORED_CATEGORIES = (2, 3)  # SCORED_TRACK, FOCAL_TRACK
KS = (1, 6)


class ScoreError(Exception):
    pass


def find_scenario_files(root):
    out = []
    for dirpath, _dirs, files in os.walk(root):
        for name in files:
            if name.startswith("scenario_") and name.endswith(".parquet"):
                out.append(os.path.join(dirpath, name))
    return sorted(out)


def read_scenario(path):
    """-> (scenario_id, {track_id: (category, {timestep: (x, y)})}, t0, num_timestamps)."""
    t = pq.read_table(path).to_pydict()
    n = len(t["track_id"])
    if n == 0:
        raise ScoreError(f"{path}: no rows")
    scenario_id = t["scenario_id"][0]
    focal = t["focal_track_id"][0]
    num_timestamps = int(t["num_timestamps"][0])
    tracks = {}
    focal_observed = []
    for i in range(n):
        tid = t["track_id"][i]
        cat = int(t["object_category"][i])
        ts = int(t["timestep"][i])
        entry = tracks.setdefault(tid, (cat, {}))
        entry[1][ts] = (float(t["position_x"][i]), float(t["position_y"][i]))
        if tid == focal and t["observed"][i]:
            focal_observed.append(ts)
    if not focal_observed:
        raise ScoreError(f"{path}: focal track {focal} has no observed state")
    return scenario_id, tracks, max(focal_observed), num_timestamps


def read_submission(path):
    """-> {(scenario_id, track_id): [(probability, [(x, y)]), ...]} sorted by probability."""
    t = pq.read_table(path).to_pydict()
    for col in ("scenario_id", "track_id", "probability", "predicted_trajectory_x",
                "predicted_trajectory_y"):
        if col not in t:
            raise ScoreError(f"{path}: missing column {col}")
    groups = {}
    for row in range(len(t["scenario_id"])):
        p = t["probability"][row]
        xs = t["predicted_trajectory_x"][row]
        ys = t["predicted_trajectory_y"][row]
        if not isinstance(p, (int, float)) or isinstance(p, bool) or not (0.0 <= p <= 1.0):
            raise ScoreError(f"{path}: row {row}: probability {p!r} is not in [0, 1]")
        if xs is None or ys is None or len(xs) != len(ys) or len(xs) == 0:
            raise ScoreError(f"{path}: row {row}: bad trajectory lengths")
        traj = []
        for x, y in zip(xs, ys):
            if x is None or y is None or not (math.isfinite(x) and math.isfinite(y)):
                raise ScoreError(f"{path}: row {row}: null or non-finite point")
            traj.append((float(x), float(y)))
        key = (t["scenario_id"][row], t["track_id"][row])
        groups.setdefault(key, []).append((float(p), row, traj))
    out = {}
    for key, modes in groups.items():
        total = sum(m[0] for m in modes)
        if not math.isclose(total, 1.0, rel_tol=1e-5, abs_tol=1e-8):
            raise ScoreError(f"{path}: scenario {key[0]} track {key[1]}: "
                             f"probabilities sum to {total}")
        modes.sort(key=lambda m: (-m[0], m[1]))
        out[key] = [(m[0], m[2]) for m in modes]
    return out


def l2(a, b):
    return math.hypot(a[0] - b[0], a[1] - b[1])


def score_track(modes, gt, k):
    """One track at one K: (minADE, minFDE, miss, brier-minFDE, [minDE@ts])."""
    kept = modes[:k]
    p_sum = sum(p for p, _ in kept)
    n = len(gt)
    fdes = [l2(traj[n - 1], gt[n - 1]) for _, traj in kept]
    best = min(range(len(kept)), key=lambda j: (fdes[j], j))
    p_best, traj = kept[best]
    p_best = p_best / p_sum if p_sum > 0 else 0.0
    errors = [l2(traj[i], gt[i]) for i in range(n)]
    min_fde = fdes[best]
    min_ade = sum(errors) / n
    de = [errors[10 * s - 1] for s in range(1, n // 10 + 1)]
    return min_ade, min_fde, float(min_fde > MISS_THRESHOLD_M), min_fde + (1 - p_best) ** 2, de


def score(data, predictions, horizon_steps=None):
    sub = read_submission(predictions)
    files = find_scenario_files(data)
    if not files:
        raise ScoreError(f"{data}: no scenario_*.parquet")
    sums = {k: None for k in KS}
    agents = 0
    missing = 0
    horizon = horizon_steps
    for path in files:
        scenario_id, tracks, t0, num_timestamps = read_scenario(path)
        in_file = num_timestamps - 1 - t0
        if horizon is None:
            horizon = in_file
        if in_file < horizon:
            raise ScoreError(f"{path}: {in_file} future steps, horizon {horizon}")
        for track_id in sorted(tracks):
            cat, states = tracks[track_id]
            if cat not in SCORED_CATEGORIES or t0 not in states:
                continue
            modes = sub.get((scenario_id, track_id))
            if modes is None:
                missing += 1
                continue
            gt = []
            for ts in range(t0 + 1, t0 + 1 + horizon):
                if ts not in states:
                    raise ScoreError(f"{path}: scored track {track_id} has no state at {ts}")
                gt.append(states[ts])
            for p, traj in modes:
                if len(traj) < horizon:
                    raise ScoreError(f"{predictions}: scenario {scenario_id} track "
                                     f"{track_id}: {len(traj)} points < horizon {horizon}")
            modes = [(p, traj[:horizon]) for p, traj in modes]
            agents += 1
            for k in KS:
                ade_m, fde_m, miss, brier, de = score_track(modes, gt, k)
                row = [ade_m, fde_m, miss, brier] + de
                sums[k] = row if sums[k] is None else [a + b for a, b in zip(sums[k], row)]
    report = {
        "horizon_steps": horizon,
        "scenarios": len(files),
        "agents": agents,
        "agents_missing": missing,
    }
    for k in KS:
        entry = {"count": agents}
        if agents > 0:
            means = [v / agents for v in sums[k]]
            entry.update({
                "min_ade_m": means[0],
                "min_fde_m": means[1],
                "miss_rate": means[2],
                "brier_min_fde_m": means[3],
            })
            for s, v in enumerate(means[4:], start=1):
                entry[f"min_de_{s}s_m"] = v
        report[f"k{k}"] = entry
    return report


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="folder of AV2 scenario folders")
    ap.add_argument("--predictions", required=True, help="AV2 submission parquet")
    ap.add_argument("--horizon-steps", type=int, default=None,
                    help="score the first N future steps (default: all the files have)")
    ap.add_argument("--json", default=None, help="write the report here")
    args = ap.parse_args(argv)
    try:
        report = score(args.data, args.predictions, args.horizon_steps)
    except ScoreError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    text = json.dumps(report, indent=2)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
