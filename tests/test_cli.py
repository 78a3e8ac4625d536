"""The ``auv-formation`` command line: program names, help, and one-line user errors (exit status 2).

Every case fails in argument handling, before any simulation or training starts, so the file runs in
seconds. ``main([...])`` is called in-process; one test runs the installed console script.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from auv_formation_env import cli
from auv_formation_env.errors import DEBUG_ENV, UserError, check_writable_dir, closest

SUBCOMMANDS = list(cli.SUBCOMMANDS)


@pytest.fixture
def a_file(tmp_path: Path) -> Path:
    """A plain file: a folder path below it can never be created."""
    path = tmp_path / "plain.txt"
    path.write_text("not a folder")
    return path


def run_user_error(capsys, argv: list[str]) -> str:
    """Run ``auv-formation argv`` in-process; assert exit 2 and one stderr line; return that line."""
    code = cli.main(argv)
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 2, (code, out, err)
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("auv-formation")
    assert ": error: " in lines[0]
    return lines[0]


# (argv, prefix of the error line, hint texts the line must contain)
USER_ERRORS = [
    (["train", "--algo", "ppo2"], "auv-formation train", ["--algo", "ppo, sac, td3", "did you mean 'ppo'"]),
    (["train", "--algo", "PPO2"], "auv-formation train", ["did you mean 'ppo'"]),
    (["train", "--scenario", "lossy_acoustic"], "auv-formation train",
     ["--scenario", "lossy_acoustics", "did you mean 'lossy_acoustics'"]),
    (["train", "--residual", "asm"], "auv-formation train", ["--residual", "did you mean 'asmc'"]),
    (["train", "--eval-baseline", "rnd"], "auv-formation train", ["--eval-baseline", "did you mean 'random'"]),
    (["train", "--copies", "0"], "auv-formation train", ["--copies", ">= 1"]),
    (["train", "--gamma", "2"], "auv-formation train", ["--gamma", "(0, 1]"]),
    (["train", "--net-arch", "64,x"], "auv-formation train", ["--net-arch", "'64,64'"]),
    (["train", "--total-steps"], "auv-formation train", ["--total-steps", "expected one argument", "--help"]),
    (["train", "--resume", "no_such_model.zip"], "auv-formation train", ["--resume", "does not exist"]),
    (["demo", "--controller", "pdd"], "auv-formation demo", ["--controller", "zero", "did you mean 'pd'"]),
    (["demo", "--controller", "pd:tund"], "auv-formation demo", ["preset", "did you mean 'tuned'"]),
    (["demo", "--gif", "x.avi"], "auv-formation demo", ["--gif", "'.avi'", ".gif, .mp4"]),
    (["demo", "--steps", "0"], "auv-formation demo", ["--steps", ">= 1"]),
    (["demo", "--bogus"], "auv-formation demo", ["unrecognized arguments: --bogus", "auv-formation demo --help"]),
    (["trian"], "auv-formation:", ["command 'trian'", "reward-report", "did you mean 'train'"]),
    (["reward_report"], "auv-formation:", ["did you mean 'reward-report'"]),
    (["--dbug", "demo"], "auv-formation:", ["did you mean '--debug'"]),
    ([], "auv-formation:", ["missing command", "demo, benchmark"]),
    (["reward-report", "--scenario", "lossy"], "auv-formation reward-report",
     ["--scenario", "did you mean 'lossy_acoustics'"]),
    (["reward-report", "--weights", "trackin=2"], "auv-formation reward-report",
     ["--weights", "did you mean 'tracking'"]),
    (["reward-report", "--policy", "pdd:tuned"], "auv-formation reward-report",
     ["--policy", "did you mean 'pd:tuned'"]),
    (["reward-report", "--horizon", "0"], "auv-formation reward-report", ["--horizon", ">= 1"]),
    (["reproduce", "--workers", "0"], "auv-formation reproduce", ["--workers", ">= 1"]),
    (["reproduce", "--horizon", "-5"], "auv-formation reproduce", ["--horizon", "positive"]),
    (["train", "--algoo", "ppo"], "auv-formation train", ["unrecognized arguments: --algoo", "did you mean '--algo'"]),
    (["train", "--mixture", "generalst"], "auv-formation train", ["--mixture", "did you mean 'generalist'"]),
    (["train", "--features", "fin"], "auv-formation train", ["--features", "none, fine", "did you mean 'fine'"]),
    (["train", "--backend", "rlib"], "auv-formation train", ["--backend", "sb3, rllib", "did you mean 'rllib'"]),
    (["leaderboard", "--polices", "pd:tuned"], "auv-formation leaderboard",
     ["unrecognized arguments: --polices", "did you mean '--policies'"]),
    (["leaderboard", "--workers", "x"], "auv-formation leaderboard", ["--workers", "invalid int value"]),
]


@pytest.mark.parametrize(("argv", "prefix", "hints"), USER_ERRORS,
                         ids=[" ".join(c[0]) or "(none)" for c in USER_ERRORS])
def test_user_error_is_one_line_with_a_hint(capsys, argv, prefix, hints):
    line = run_user_error(capsys, argv)
    assert line.startswith(prefix.rstrip(":") + ": error: "), line
    for hint in hints:
        assert hint in line, (hint, line)


@pytest.mark.parametrize("argv", [["train", "--out"], ["reproduce", "--out"], ["reward-report", "--out"],
                                  ["demo", "--gif"]], ids=lambda a: " ".join(a))
def test_output_path_below_a_file_is_refused(capsys, a_file, argv):
    target = a_file / "sub" / ("x.gif" if argv[0] == "demo" else "o")
    line = run_user_error(capsys, [*argv, str(target)])
    assert argv[-1] in line and "is a file, not a folder" in line, line
    assert not target.exists()


def test_unwritable_out_folder(capsys, tmp_path):
    """Permissions where they apply (not root), else a pseudo file system where nothing can be created."""
    if os.name == "posix" and os.geteuid() != 0:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        target = locked / "runs"
    elif Path("/proc").is_dir():
        target = Path("/proc/auv_formation_cli_test")
    else:  # pragma: no cover
        pytest.skip("no unwritable folder available")
    line = run_user_error(capsys, ["train", "--out", str(target)])
    assert "--out" in line and "not writable" in line, line


def test_check_writable_dir_creates_nothing(tmp_path):
    target = tmp_path / "a" / "b"
    assert check_writable_dir("--out", target) == target
    assert not (tmp_path / "a").exists()


def test_closest():
    assert closest("pdd", ["pd", "smc", "asmc"]) == "pd"
    assert closest("PPO", ["ppo", "sac"]) == "ppo"
    assert closest("xyz", ["ppo", "sac"]) is None


@pytest.mark.parametrize("how", ["flag", "env"])
def test_debug_shows_the_exception(monkeypatch, how):
    argv = ["train", "--algo", "ppo2"]
    if how == "flag":
        argv = ["--debug", *argv]
    else:
        monkeypatch.setenv(DEBUG_ENV, "1")
    with pytest.raises(UserError, match="did you mean 'ppo'"):
        cli.main(argv)


def test_debug_env_zero_means_off(monkeypatch, capsys):
    monkeypatch.setenv(DEBUG_ENV, "0")
    run_user_error(capsys, ["train", "--algo", "ppo2"])


def test_train_accepts_leaderboard_scenarios(capsys, a_file):
    """A leaderboard scenario name trains on that scenario's env keywords and its horizon."""
    from auv_formation_env.agents.train import TrainConfig, parse_args

    from auv_formation_env.config import make_config
    from auv_formation_env.leaderboard.scenarios import get_scenario

    scen = get_scenario("lossy_acoustics")
    cfg = parse_args(["--scenario", "lossy_acoustics"])
    assert cfg.env_kwargs(training=False) == {**scen.env_kwargs, "max_cycles": scen.horizon}
    assert make_config(**cfg.env_kwargs(training=True)) == scen.config()
    assert TrainConfig(scenario="lossy_acoustics", max_cycles=50).env_kwargs(training=True)["max_cycles"] == 50
    assert TrainConfig(scenario="fleet_wedge_10").env_kwargs(training=True)["n_agents"] == 10
    assert TrainConfig(scenario="fleet_wedge_10", n_agents=4).env_kwargs(training=True)["n_agents"] == 4
    assert TrainConfig(scenario="paper_circle").env_kwargs(training=False) == {"scenario": "paper_circle"}
    # through the CLI the scenario passes and the run stops at the next mistake (before any training)
    line = run_user_error(capsys, ["train", "--scenario", "lossy_acoustics", "--out", str(a_file / "o")])
    assert "--out" in line and "--scenario" not in line


def test_help_lists_every_command_in_plain_text(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: auv-formation")
    assert "`" not in out and "::" not in out
    for cmd, (_, description) in cli.SUBCOMMANDS.items():
        assert f"  {cmd} " in out and description in out
    assert "--debug" in out


@pytest.mark.parametrize("cmd", SUBCOMMANDS)
def test_every_subcommand_help_names_its_program(capsys, cmd):
    assert cli.main([cmd, "--help"]) == 0
    out, err = capsys.readouterr()
    assert out.startswith(f"usage: auv-formation {cmd}"), out[:200]
    assert "Traceback" not in err


def test_demo_gif_keeps_the_summary(capsys, tmp_path):
    assert cli.main(["demo", "--steps", "3"]) == 0
    plain = capsys.readouterr().out.splitlines()
    gif = tmp_path / "episode.gif"
    assert cli.main(["demo", "--steps", "3", "--gif", str(gif)]) == 0
    with_gif = capsys.readouterr().out.splitlines()
    assert plain[0].startswith("controller=pd steps=3")
    assert with_gif[: len(plain)] == plain  # the same table, then the file
    assert with_gif[-1] == f"wrote {gif}"
    assert gif.stat().st_size > 0


def test_console_script_user_error():
    exe = shutil.which("auv-formation", path=os.pathsep.join([str(Path(sys.executable).parent),
                                                               os.environ.get("PATH", "")]))
    if exe is None:
        pytest.skip("the auv-formation console script is not installed")
    proc = subprocess.run([exe, "train", "--algo", "ppo2"], capture_output=True, text=True, timeout=120,
                          env={**os.environ, DEBUG_ENV: ""})
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines == [lines[0]] and "Traceback" not in proc.stderr
    assert lines[0].startswith("auv-formation train: error: --algo 'ppo2'")
    assert "did you mean 'ppo'" in lines[0]
    assert proc.stdout == ""
