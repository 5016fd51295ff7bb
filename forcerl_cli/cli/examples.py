"""The examples at the end of each command's ``--help`` (its epilog).

Each is a command a user can type as it stands, apart from ``RUN`` (a run folder that
``forcerl train`` printed) and ``GROUP`` (a seed group that ``forcerl train --seeds`` printed).
"""

from __future__ import annotations

EXAMPLES: dict[str, tuple[tuple[str, str], ...]] = {
    "train": (
        ("forcerl train fast", "the fast preset, a few seconds"),
        ("forcerl train thesis -n 3000 learning.alpha=0.2", "the thesis, an override"),
        ("forcerl train fast --seeds 0-4", "a seed group of five runs on all cores"),
        ("forcerl train fast --rerun-save fast.rrd", "also record the Rerun views"),
    ),
    "resume": (
        ("forcerl resume RUN -n 500", "500 more episodes"),
        ("forcerl resume RUN --trace-episodes last", "trace the last episode's simulation"),
    ),
    "addrun": (
        ("forcerl addrun RUN -n 500", "500 more episodes (the same as resume)"),
    ),
    "scene": (
        ("forcerl scene thesis --out scene.xml", "the thesis task as a MuJoCo scene"),
        ("forcerl scene recommended wall.side_walls=true", "print the MJCF, side walls"),
    ),
    "validate": (
        ("forcerl validate fast", "the resolved preset with every default"),
        ("forcerl validate experiments/thesis.yaml learning.alpha=0.2", "a file, an override"),
        ("forcerl validate --explain", "what every key means"),
    ),
    "evaluate": (
        ("forcerl evaluate RUN", "the greedy policy on the evaluation starts"),
        ("forcerl evaluate RUN --start 1,1 --trace 0", "one start, traced into eval.mcap"),
        ("forcerl evaluate GROUP", "a seed group: the spread over seeds"),
        ("forcerl evaluate --experiment fast --policy random", "a baseline, no run"),
        ("forcerl evaluate --experiment panda --policy constant:down", "spatial: push down"),
    ),
    "report": (
        ("forcerl report RUN", "the figures into RUN/figures/"),
        ("forcerl report RUN --start 0.5,1 --hold-force 5", "another start, force regulation"),
    ),
    "replay": (
        ("forcerl replay RUN", "the run's train.mcap into RUN/train.replay.rrd"),
        ("forcerl replay RUN/train.mcap --spawn", "into a new Rerun viewer"),
        ("forcerl replay RUN/eval/NAME/eval.mcap --rrd eval.rrd", "an evaluation's trace"),
    ),
    "study": (
        ("forcerl study fast thesis --seeds 0-4", "two presets over five seeds"),
        ("forcerl study fast fast:learning.velocity_bins=0 -n 300", "an ablation"),
    ),
    "robustness": (
        ("forcerl robustness RUN", "the shipped suite of perturbations"),
        ("forcerl robustness GROUP RUN --suite experiments/suites/default.yaml",
         "two columns, a given suite"),
        ("forcerl robustness GROUP --starts 50 --eval-seed 7",
         "a quick check on held-out starts, the worst seed per condition"),
        ("forcerl robustness SPATIAL_RUN --starts 50", "a spatial run: suites/spatial.yaml"),
    ),
    "sweep": (
        ("forcerl sweep fast --space experiments/spaces/fast-learning.yaml --trials 20",
         "search the space over seeds 0-4"),
        ("forcerl sweep show fast-fast-learning", "best trials, importances, figures"),
        ("forcerl sweep best fast-fast-learning --out best.yaml", "the best as a file"),
    ),
    "watch": (
        ("forcerl watch RUN", "three greedy episodes, live in a running Rerun viewer"),
        ("forcerl watch RUN --start 1,1 --speed 0.5 --spawn", "one start, half speed, "
         "a new viewer"),
        ("forcerl watch RUN --starts 10 --rrd watch.rrd", "ten episodes into a file"),
        ("forcerl watch runs/panda/RUN -n 5 --rrd watch.rrd --trace watch.mcap",
         "a spatial run, in 3-D"),
    ),
    # a new command adds its examples here, under its name
}


def epilog(command: str) -> str:
    """The ``Examples:`` block of ``command``'s help, laid out as written (click's ``\\b``
    keeps a paragraph from being rewrapped)."""
    rows = EXAMPLES[command]
    width = max(len(cmd) for cmd, _ in rows)
    lines = [f"  {cmd:<{width}}  # {what}" for cmd, what in rows]
    return "Examples:\n\n\b\n" + "\n".join(lines)


def commands(command: str) -> list[str]:
    """The example command lines of ``command``."""
    return [cmd for cmd, _ in EXAMPLES[command]]
