"""Operating-system failures: a full disk, a read-only folder, a path that is a file, a name
too long, permission denied.  Each is one line naming the path and the cause, exit 2, the
last checkpoint untouched, ``run.json`` saying failed where it can be written, no temporary
file left.  The disk-full and read-only cases mount a small tmpfs (CI runs as root) and are
skipped, with the reason, where that is not possible."""

import contextlib
import hashlib
import json
import os
import subprocess
from pathlib import Path

import pytest
from clirun import cli, one_error_line


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def temporaries(folder: Path) -> list[str]:
    return [p.name for p in folder.rglob("*") if p.name.endswith(".tmp")]


@contextlib.contextmanager
def tmpfs(path: Path, size: str):
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root (CI runs as root)")
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                         capture_output=True, text=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {res.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def train_small(cwd: Path, runs: Path, n: int = 20) -> Path:
    res = cli("train", "thesis", "-n", n, "--json", "--runs-dir", runs, cwd=cwd)
    assert res.returncode == 0, res.stderr
    return Path(json.loads(res.stdout)["run_dir"])


@pytest.mark.slow
def test_disk_full_keeps_the_last_checkpoint(tmp_path):
    with tmpfs(tmp_path / "disk", "3m") as disk:
        run = train_small(tmp_path, disk / "runs")
        before = digest(run / "qtable.npz")
        free = os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize
        (disk / "filler").write_bytes(b"\0" * max(free - 48 * 1024, 0))  # room for run.json
        res = cli("resume", run, "-n", "50", "--no-trace", "-q", cwd=tmp_path)
        line = one_error_line(res)
        assert "No space left on device" in line and str(run) in line
        assert digest(run / "qtable.npz") == before  # the last checkpoint is untouched
        info = json.loads((run / "run.json").read_text())
        assert info["status"] == "failed" and "No space left" in info["error"]
        assert not temporaries(disk)
        (disk / "filler").unlink()  # space again: the run resumes from that checkpoint
        ok = cli("resume", run, "-n", "5", "--json", "--no-trace", cwd=tmp_path)
        assert ok.returncode == 0, ok.stderr
        assert json.loads(ok.stdout)["episodes_done"] == 25


@pytest.mark.slow
def test_disk_full_while_creating_a_run(tmp_path):
    with tmpfs(tmp_path / "disk", "256k") as disk:
        line = one_error_line(cli("train", "thesis", "-n", "5", "-q", "--runs-dir", disk / "runs",
                                  cwd=tmp_path))
        assert "No space left on device" in line
        assert not temporaries(disk)
        assert not list((disk / "runs").glob("*/*-s0"))  # no run folder without a checkpoint


@pytest.mark.slow
def test_read_only_runs_folder(tmp_path):
    with tmpfs(tmp_path / "ro", "8m") as ro:
        run = train_small(tmp_path, ro / "runs")
        before = digest(run / "qtable.npz")
        res = subprocess.run(["mount", "-o", "remount,ro", str(ro)], capture_output=True)
        if res.returncode != 0:
            pytest.skip("cannot remount the tmpfs read-only")
        line = one_error_line(cli("resume", run, "-n", "5", "-q", cwd=tmp_path))
        assert "Read-only file system" in line and str(run) in line
        line = one_error_line(cli("train", "thesis", "-n", "5", "-q", "--runs-dir", ro / "runs",
                                  cwd=tmp_path))
        assert "Read-only file system" in line
        ev = cli("evaluate", run, "--starts", "2", cwd=tmp_path)
        assert "Read-only file system" in one_error_line(ev)
        assert digest(run / "qtable.npz") == before


@pytest.mark.slow
def test_a_path_that_is_a_file_and_a_name_too_long(tmp_path):
    (tmp_path / "afile").write_text("x")
    line = one_error_line(cli("train", "thesis", "-n", "2", "--runs-dir", tmp_path / "afile",
                              cwd=tmp_path))
    assert "afile" in line and "Not a directory" in line
    long = tmp_path / ("n" * 300)
    line = one_error_line(cli("train", "thesis", "-n", "2", "--runs-dir", long, cwd=tmp_path))
    assert "File name too long" in line
    line = one_error_line(cli("resume", tmp_path / "afile", cwd=tmp_path))
    assert "afile" in line


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores file permissions; the read-only "
                    "tmpfs case covers the refusal as root")
def test_permission_denied(tmp_path):
    run = train_small(tmp_path, tmp_path / "runs")
    os.chmod(run, 0o500)
    try:
        line = one_error_line(cli("resume", run, "-n", "3", cwd=tmp_path))
        assert "Permission denied" in line
    finally:
        os.chmod(run, 0o700)
