"""Running forcerl commands in the test process, as a user types them."""

from typer.testing import CliRunner

from forcerl_cli.cli.main import app

runner = CliRunner()


def invoke(*args):
    """``forcerl ARGS...`` (each argument turned into text); a click ``Result``."""
    return runner.invoke(app, [str(a) for a in args])
