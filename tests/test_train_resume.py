"""The project's trainer (``auv-formation train``, :mod:`agents.train`): a run killed with SIGKILL resumes from
its last checkpoint to the step count the uninterrupted run ends at, and training runs on every env preset.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from auv_formation_env.agents import load  # noqa: E402
from auv_formation_env.agents.train import latest_checkpoint, main, resume_file  # noqa: E402

from auv_formation_env.config import SCENARIOS as PRESETS  # noqa: E402
from auv_formation_env.errors import UserError  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
COPIES, AGENTS, N_STEPS = 2, 3, 32
ROLLOUT = COPIES * AGENTS * N_STEPS  # agent-steps per PPO rollout (each (copy, agent) pair is one SB3 env)
TOTAL = 40 * ROLLOUT + 7  # not a whole number of rollouts: both runs must round up the same way
FLAGS = ["--algo", "ppo", "--copies", str(COPIES), "--n-steps", str(N_STEPS), "--batch-size", "64", "--n-epochs", "1",
         "--max-cycles", "50", "--eval-freq", "0", "--checkpoint-freq", str(ROLLOUT), "--net-arch", "16",
         "--progress-bar", "false", "--threads", "1", "--total-steps", str(TOTAL)]


def _train_process(out: Path, name: str, *extra: str) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    argv = [sys.executable, "-m", "auv_formation_env.agents.train", *FLAGS, "--out", str(out), "--run-name", name,
            *extra]
    return subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _kill_after_checkpoints(proc: subprocess.Popen, run_dir: Path, n: int, timeout: float = 900.0) -> Path:
    """SIGKILL ``proc`` once ``run_dir`` holds ``n`` checkpoints; the last one then."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = list((run_dir / "checkpoints").glob("step_*.zip"))
        if len(found) >= n:
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=30)
            return latest_checkpoint(run_dir)
        if proc.poll() is not None:
            pytest.fail(f"the run ended (status {proc.returncode}) before {n} checkpoints: "
                        f"{proc.stderr.read().decode()[-2000:]}")
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"no {n} checkpoints within {timeout:.0f} s")


def test_a_run_killed_with_sigkill_resumes_to_the_same_final_step_count(tmp_path):
    run = tmp_path / "killed"
    last = _kill_after_checkpoints(_train_process(tmp_path, "killed"), run, n=2)
    assert not (run / "final.zip").exists()  # killed, not finished
    steps_at_kill = int(last.stem.split("_")[1])
    assert steps_at_kill % ROLLOUT == 0 and 0 < steps_at_kill < TOTAL  # a whole number of rollouts
    assert load(last)  # the checkpoint a SIGKILL left is complete (saves are atomic)
    resumed = _train_process(tmp_path, "resumed", "--resume", str(run))  # a run folder: its last checkpoint
    _, err = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, err.decode()[-3000:]
    summary = json.loads((tmp_path / "resumed" / "summary.json").read_text())
    expected = math.ceil(TOTAL / ROLLOUT) * ROLLOUT  # where the uninterrupted run ends: whole rollouts
    assert summary["steps"] == expected and not summary["interrupted"]
    assert load(tmp_path / "resumed" / "final.zip")


def test_the_uninterrupted_run_ends_at_the_same_step_count(tmp_path):
    """The reference for the test above: a run that is never killed ends at whole rollouts past TOTAL."""
    assert main([*FLAGS, "--out", str(tmp_path), "--run-name", "whole", "--total-steps", str(4 * ROLLOUT + 7)]) == 0
    summary = json.loads((tmp_path / "whole" / "summary.json").read_text())
    assert summary["steps"] == 5 * ROLLOUT
    steps = sorted(int(p.stem.split("_")[1]) for p in (tmp_path / "whole" / "checkpoints").glob("step_*.zip"))
    assert steps and all(s % ROLLOUT == 0 for s in steps)  # PPO checkpoints fall on rollout boundaries


def test_resume_names_a_folder_without_checkpoints(tmp_path):
    with pytest.raises(UserError, match=r"--resume .* is a folder without checkpoints/step_<n>\.zip"):
        resume_file(tmp_path)
    (tmp_path / "checkpoints").mkdir()
    for n in (96, 1024, 512):
        (tmp_path / "checkpoints" / f"step_{n}.zip").write_bytes(b"")
    (tmp_path / "checkpoints" / "step_4096.zip.tmp77").write_bytes(b"")  # a save that was killed: ignored
    assert resume_file(tmp_path).name == "step_1024.zip"


# The paper presets' unlimited actuators (one action unit is 1e6 N) used to send non-finite observations into
# PPO ("Expected parameter loc ... invalid values", 0.2.5); the env is finite by construction since 0.3.0.
@pytest.mark.parametrize("preset", list(PRESETS))
def test_the_trainer_runs_on_every_env_preset(preset, tmp_path):
    flags = ["--scenario", preset, "--copies", "1", "--n-steps", "64", "--batch-size", "64", "--n-epochs", "1",
             "--max-cycles", "64", "--total-steps", "384", "--eval-freq", "0", "--net-arch", "16", "--progress-bar",
             "false", "--out", str(tmp_path), "--run-name", preset]
    assert main(flags) == 0
    summary = json.loads((tmp_path / preset / "summary.json").read_text())
    assert summary["steps"] >= 384
    curve = json.loads((tmp_path / preset / "curve.json").read_text())
    assert all(np.isfinite(c["reward_per_step"]) for c in curve)
    assert load(tmp_path / preset / "final.zip")
