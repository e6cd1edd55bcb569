"""A long resumable job stopped by SIGTERM or Ctrl-C: its workers go, what it wrote stays, it says how to resume."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from drivers.errors import JobInterrupted
from robot_app.long_jobs import stops_cleanly

ROOT = Path(__file__).resolve().parents[1]


def _children(pid: int) -> set[int]:
    kids: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            kids |= {int(k) for k in (task / "children").read_text().split()}
        except OSError:
            pass
    return kids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split()[2]
    except OSError:
        return False
    return state != "Z"


def test_ctrl_c_becomes_one_error_with_the_way_to_resume():
    with pytest.raises(JobInterrupted) as caught:
        with stops_cleanly("the same command resumes"):
            raise KeyboardInterrupt
    assert caught.value.exit_code == 130
    assert str(caught.value) == "Ctrl-C; the same command resumes"


def test_sigterm_becomes_the_same_error_and_the_handler_is_put_back():
    # In a child process of its own: a handler that failed would kill it, not the test worker.
    code = """
import os, signal, time
from drivers.errors import JobInterrupted
from robot_app.long_jobs import stops_cleanly
try:
    with stops_cleanly("the same command resumes"):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5.0)  # the handler raises here, in the main thread
    print("ran on")
except JobInterrupted as exc:
    print(f"stopped {exc.exit_code}: {exc}")
print("handler restored" if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL else "handler left")
"""
    child = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert child.returncode == 0, child.stderr
    assert child.stdout.splitlines() == ["stopped 143: SIGTERM; the same command resumes", "handler restored"]


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads the process tree from /proc")
def test_sigterm_stops_data_generation_with_its_workers_and_keeps_what_it_wrote(tmp_path):
    from policies.store import DataStore

    out = tmp_path / "store"
    proc = subprocess.Popen(
        [sys.executable, "-m", "robot_app.cli", "data", "generate", "--out", str(out), "--scenes", "40",
         "--workers", "2", "--pulls-per-scene", "2", "--vertices", "120", "--hard-fraction", "0"],
        cwd=ROOT, env={**os.environ, "MUJOCO_GL": "egl"}, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / "zarr.json").exists() and DataStore.open(out).n_scenes >= 1:
                break
            time.sleep(0.5)
        assert proc.poll() is None, proc.communicate()[1]
        workers = _children(proc.pid)
        assert len(workers) >= 2  # the pool's two workers (and the resource tracker)
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, stderr
    assert "stopped by SIGTERM" in stderr and "the same command resumes" in stderr
    assert "Traceback" not in stderr
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.2)
    assert not any(_alive(p) for p in workers), "a worker ran on after the job stopped"
    kept = DataStore.open(out).n_scenes
    assert 1 <= kept < 40


@pytest.mark.parametrize("command", ["shape-loss", "learning-curve"])
def test_an_ablation_stopped_midway_says_how_to_resume(command, tmp_path, monkeypatch):
    from typer.testing import CliRunner

    import policies.train
    from robot_app.cli import app

    def stopped(*args, **kwargs):
        raise KeyboardInterrupt  # the user stops the first training run

    monkeypatch.setattr(policies.train, "train", stopped)
    store = ROOT / "data" / "long_sleeve_expert"
    with pytest.raises(JobInterrupted) as caught:
        CliRunner().invoke(app, ["ablation", command, "--data", str(store), "--runs", str(tmp_path / "runs"),
                                 "--evals", str(tmp_path / "evals"), "--out", str(tmp_path / "table")])
    assert caught.value.exit_code == 130
    assert "--runs and --evals folders; the same command resumes" in str(caught.value)
