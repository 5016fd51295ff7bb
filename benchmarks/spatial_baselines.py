"""What untrained and scripted policies reach on the spatial plate task: the floor an agent
starts from and a ceiling a simple rule shows reachable within the horizon.

    python benchmarks/spatial_baselines.py [--experiment panda] [--overrides KEY=VALUE ...]

Each policy runs the spatial test protocol (``evaluation.spatial.evaluate_spatial_policy``:
the experiment's ``evaluation.starts`` starts from ``evaluation.seed``, its horizon) and
prints its success and outcome counts:

- ``random``: a uniformly random direction each step (seeded);
- ``down``: the force straight down, always;
- ``scripted``: towards a point 3 cm above the opening's centre (the direction nearest to
  it, never upwards once below that height) until the tool is within 6 mm of the opening's
  axis, then straight down; it knows where the opening is, which a learner must find out.
  On the surface task (``panda-surface``): straight down until the tool rests on the plate
  (its centre within 3 mm of the top plus the tool's radius), then the direction whose
  push into the plate is nearest ``scene.target_force``, to the end.
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np

from forcerl_cli import load_experiment
from forcerl_cli.evaluation.spatial import evaluate_spatial_policy
from forcerl_cli.sim.layouts import SPO_TOOL
from forcerl_cli.sim.spatial import SpatialArm


def scripted(cfg, directions: np.ndarray, n_joints: int):
    sc = cfg.scene
    goal = np.array([sc.plate_x + sc.opening_u, sc.plate_y + sc.opening_v, sc.plate_z + 0.03])
    down = len(directions) - 1  # the last direction is -z

    def act(obs: np.ndarray) -> np.ndarray:
        tool = obs[:, 2 * n_joints + SPO_TOOL:2 * n_joints + SPO_TOOL + 3]
        out = np.full(len(obs), down, dtype=np.int64)
        for i, p in enumerate(tool):
            e = goal - p
            if np.hypot(e[0], e[1]) >= 0.006:
                if p[2] < goal[2]:
                    e[2] = max(e[2], 0.0)
                out[i] = int(np.argmax(directions @ (e / np.linalg.norm(e))))
        return out
    return act


def press_then_slide(cfg, directions: np.ndarray, n_joints: int):
    sc = cfg.scene
    down = len(directions) - 1
    slide = int(np.argmin(np.abs(-directions[:, 2] * cfg.control.force - sc.target_force)))
    contact_z = sc.plate_z + sc.tool_radius + 0.003
    z = 2 * n_joints + SPO_TOOL + 2

    def act(obs: np.ndarray) -> np.ndarray:
        return np.where(obs[:, z] <= contact_z, slide, down).astype(np.int64)
    return act


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--experiment", default="panda")
    ap.add_argument("--overrides", nargs="*", default=[], help="key=value on the experiment")
    args = ap.parse_args()
    cfg = load_experiment(args.experiment, args.overrides)
    arm = SpatialArm(cfg, n_copies=1)
    rng = np.random.default_rng(0)
    n = cfg.control.n_actions
    policies = {
        "random": lambda obs: rng.integers(0, n, len(obs)),
        "down": lambda obs: np.full(len(obs), n - 1, dtype=np.int64),
        "scripted": (press_then_slide if cfg.scene.task == "surface" else scripted)(
            cfg, arm.directions, arm.n_joints),
    }
    print(f"experiment {cfg.name}, overrides {' '.join(args.overrides) or 'none'}; "
          f"{cfg.evaluation.starts} starts from evaluation.seed {cfg.evaluation.seed}, "
          f"{cfg.evaluation.duration:g} s each")
    for name, act in policies.items():
        result = evaluate_spatial_policy(cfg, act)
        counts = Counter(r.outcome for r in result.starts)
        times = [r.success_s for r in result.starts if r.success_s is not None]
        when = (f"  after {np.median(times):.2f} s median, {max(times):.2f} s at worst"
                if times else "")
        print(f"  {name:9s} success {result.success_rate:6.1%}  "
              + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) + when)


if __name__ == "__main__":
    main()
