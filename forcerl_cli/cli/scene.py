"""``forcerl scene``: the experiment's task as a MuJoCo scene (MJCF), for MuJoCo's viewer."""

from __future__ import annotations

from pathlib import Path

import typer

from .common import EXPERIMENT_HELP, load_from_args, plain_path, user_errors


@user_errors
def scene(
    args: list[str] = typer.Argument(None, help=EXPERIMENT_HELP, show_default=False,
                                    metavar="EXPERIMENT"),
    out: Path = typer.Option(None, "--out", "-o", help="Write the MJCF to this file "
                             "(default: print it).", show_default=False,
                             callback=plain_path),
) -> None:
    """Write the experiment's arm, tool actuators and two-stage wall as a MuJoCo scene (MJCF),
    the one the mujoco engine simulates (docs/engines.md); for a spatial experiment, its
    robot, tool, plate and sensors (docs/spatial.md). Open it with: python -m mujoco.viewer
    --mjcf scene.xml"""
    from forcerl_cli.config import is_spatial
    from forcerl_cli.io import storage

    cfg = load_from_args(args)
    if is_spatial(cfg):  # the robot, the tool, the plate and the sensors (docs/spatial.md)
        from forcerl_cli.sim.spatial_scene import scene_xml as spatial_xml

        text = spatial_xml(cfg)
    else:
        from forcerl_cli.sim.mujoco_scene import scene_xml

        text = scene_xml(cfg, cfg.perturbation.wall_tilt.lo)
    if out is None:
        typer.echo(text.rstrip())
        return
    storage.write_text_atomic(out, text)
    typer.echo(f"wrote {out} (MuJoCo scene of {cfg.name})", err=True)
