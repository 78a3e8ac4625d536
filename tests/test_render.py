"""Rendering (rgb_array / human fallback) and episode recording to GIF / MP4."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from auv_formation_env import auv_formation_v0
from auv_formation_env.video import record_episode


def _zero(env):
    return {a: np.zeros(env.action_space(a).shape, dtype=np.float32) for a in env.agents}


def _frames(seed: int, steps: int = 3, **kwargs) -> list[np.ndarray]:
    env = auv_formation_v0.parallel_env(render_mode="rgb_array", **kwargs)
    env.reset(seed=seed)
    frames = [env.render()]
    for _ in range(steps):
        env.step(_zero(env))
        frames.append(env.render())
    env.close()
    return frames


@pytest.fixture(scope="module")
def seed0_frames() -> list[np.ndarray]:
    return _frames(0)


def test_rgb_array_shape_dtype_and_content(seed0_frames):
    for f in seed0_frames:
        assert isinstance(f, np.ndarray)
        assert f.shape == (512, 512, 3)
        assert f.dtype == np.uint8
        colours = np.unique(f.reshape(-1, 3), axis=0)
        assert len(colours) > 50, "frame looks blank"
        # several clearly distinct hues: the agents' tab10 colours must appear
        for rgb in [(31, 119, 180), (255, 127, 14), (44, 160, 44)]:
            close = np.abs(f.astype(int) - np.array(rgb)).sum(-1) < 30
            assert close.sum() > 20, f"agent colour {rgb} missing"


def test_frames_change_between_steps(seed0_frames):
    for a, b in zip(seed0_frames[:-1], seed0_frames[1:], strict=True):
        assert (a != b).any(axis=-1).sum() > 100


def test_frames_deterministic_for_same_seed(seed0_frames):
    again = _frames(0)
    for a, b in zip(seed0_frames, again, strict=True):
        np.testing.assert_array_equal(a, b)
    other = _frames(1, steps=0)
    assert (other[0] != seed0_frames[0]).any()


def test_repeated_render_is_stable_and_returns_copies():
    env = auv_formation_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=3)
    a = env.render()
    b = env.render()  # the second frame pastes the cached legend strip: must match the full draw
    np.testing.assert_array_equal(a, b)
    a[:] = 0
    assert env.render().any()
    env.close()


@pytest.mark.parametrize("size", [128, 300, 640])
def test_render_size(size):
    env = auv_formation_v0.parallel_env(render_mode="rgb_array", render_size=size)
    env.reset(seed=0)
    assert env.render().shape == (size, size, 3)
    env.close()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"path": "sinusoid"},
        {"path": "line", "n_agents": 1, "formation": "none"},
        {"path": "lemniscate", "comms": "perfect"},
        {"n_agents": 20, "formation": "circle", "formation_spacing": 8.0},
    ],
)
def test_render_variants(kwargs):
    frames = _frames(0, steps=2, **kwargs)
    assert all(f.shape == (512, 512, 3) and f.dtype == np.uint8 for f in frames)
    assert len(np.unique(frames[-1].reshape(-1, 3), axis=0)) > 20


def test_render_after_episode_end_and_reset():
    env = auv_formation_v0.parallel_env(render_mode="rgb_array", max_cycles=2)
    env.reset(seed=0)
    while env.agents:
        env.step(_zero(env))
    assert env.render().shape == (512, 512, 3)
    env.reset(seed=0)
    first = env.render()
    env.close()
    np.testing.assert_array_equal(first, _frames(0, steps=0)[0])


def test_close_then_render_again():
    env = auv_formation_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    a = env.render()
    env.close()
    env.close()  # idempotent
    np.testing.assert_array_equal(env.render(), a)  # a fresh renderer draws the same frame
    env.close()


def test_human_mode_headless_warns_once_and_returns_none():
    env = auv_formation_v0.parallel_env(render_mode="human")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env.reset(seed=0)  # renders (human mode) and must not raise
        env.step(_zero(env))
        assert env.render() is None
    env.close()
    about_human = [str(w.message) for w in caught if "render_mode='human'" in str(w.message)]
    assert len(about_human) == 1, f"expected one warning for three frames, got {about_human}"
    assert "rgb_array" in about_human[0]  # it tells the user what to use instead


def test_human_mode_window_path(monkeypatch):
    """The interactive branch, exercised on Agg by pretending the backend is interactive."""
    import matplotlib
    import matplotlib.pyplot as plt

    monkeypatch.setattr(matplotlib, "get_backend", lambda: "tkagg")
    was_interactive = plt.isinteractive()
    env = auv_formation_v0.parallel_env(render_mode="human", render_fps=240)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env.reset(seed=0)
            fig = env._renderer.fig
            assert plt.fignum_exists(fig.number)
            env.step(_zero(env))
            assert env.render() is None
            assert "t = 0.5 s" in env._renderer.title.get_text()
            plt.close(fig)  # the user closes the window: the next frame opens a new one
            assert env.render() is None
            fig2 = env._renderer.fig
            assert fig2 is not fig and plt.fignum_exists(fig2.number)
        env.close()
        assert not plt.fignum_exists(fig2.number)
    finally:
        plt.close("all")
        plt.interactive(was_interactive)


def test_pettingzoo_render_test():
    from pettingzoo.test import render_test

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        render_test(lambda render_mode=None: auv_formation_v0.env(render_mode=render_mode, render_size=128))


# ---------------------------------------------------------------------------------------------- video
def _read_frames(path) -> np.ndarray:
    import imageio.v3 as iio

    plugin = "pillow" if str(path).lower().endswith(".gif") else "FFMPEG"
    frames = iio.imread(path, index=None, plugin=plugin)
    return frames if plugin == "pillow" else np.stack(list(iio.imiter(path, plugin=plugin)))


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_record_episode_writes_readable_file(tmp_path, suffix):
    env = auv_formation_v0.parallel_env(render_mode="rgb_array", max_cycles=5, render_size=128)
    out = record_episode(env, path=tmp_path / f"sub/ep{suffix}", seed=0)
    assert out == tmp_path / f"sub/ep{suffix}"
    assert out.exists() and out.stat().st_size > 0
    frames = _read_frames(out)
    assert frames.shape[0] == 6  # reset frame + 5 steps
    assert frames.shape[1:3] == (128, 128)
    env.close()


def test_record_episode_policy_and_max_steps(tmp_path):
    env = auv_formation_v0.parallel_env(render_mode="rgb_array", max_cycles=50, render_size=128)
    calls = []

    def policy(observations, infos):
        calls.append(sorted(observations))
        assert set(infos) == set(observations)
        return {a: np.full(env.action_space(a).shape, 0.5, dtype=np.float32) for a in observations}

    out = record_episode(env, policy=policy, path=tmp_path / "ep.GIF", max_steps=3, fps=5, seed=1)
    assert len(calls) == 3 and calls[0] == env.possible_agents
    assert _read_frames(out).shape[0] == 4
    env.close()


def test_record_episode_interrupted_leaves_valid_file(tmp_path):
    env = auv_formation_v0.parallel_env(render_mode="rgb_array", max_cycles=50, render_size=128)
    n = 0

    def policy(observations, infos):
        nonlocal n
        n += 1
        if n == 4:
            raise KeyboardInterrupt
        return {a: np.zeros(3, dtype=np.float32) for a in observations}

    for suffix in (".mp4", ".gif"):
        n = 0
        with pytest.raises(KeyboardInterrupt):
            record_episode(env, policy=policy, path=tmp_path / f"cut{suffix}", seed=0)
        assert _read_frames(tmp_path / f"cut{suffix}").shape[0] == 4
    env.close()


def test_record_episode_bad_suffix(tmp_path):
    env = auv_formation_v0.parallel_env(render_mode="rgb_array")
    with pytest.raises(ValueError, match=r"\.gif.*\.mp4"):
        record_episode(env, path=tmp_path / "ep.avi")
    with pytest.raises(ValueError, match="suffix"):
        record_episode(env, path=tmp_path / "episode")
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("mode", [None, "human"])
def test_record_episode_needs_rgb_array(tmp_path, mode):
    env = auv_formation_v0.parallel_env(render_mode=mode)
    with pytest.raises(ValueError, match="rgb_array"):
        record_episode(env, path=tmp_path / "ep.gif")


def test_record_episode_rejects_aec_env(tmp_path):
    env = auv_formation_v0.env(render_mode="rgb_array")
    with pytest.raises(ValueError, match="parallel"):
        record_episode(env, path=tmp_path / "ep.gif")


def test_rgb_array_does_not_touch_pyplot():
    import subprocess
    import sys

    code = (
        "import sys, numpy as np\n"
        "from auv_formation_env import auv_formation_v0\n"
        "env = auv_formation_v0.parallel_env(render_mode='rgb_array', render_size=128)\n"
        "env.reset(seed=0); env.render(); env.close()\n"
        "assert 'matplotlib.pyplot' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_render_survives_non_finite_state():
    env = auv_formation_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    env._out["eta"][0, 0, :] = np.nan
    assert env.render().shape == (512, 512, 3)
    env._out["eta"][0] = np.nan
    env._out["eta_d"][0] = np.nan
    assert env.render().shape == (512, 512, 3)
    env.close()


# --------------------------------------------------------------------------------------------- camera
def _view_and_path(camera: str, **kwargs):
    env = auv_formation_v0.parallel_env(render_mode="rgb_array", **kwargs)
    env.reset(seed=0)
    env.render()
    r = env._renderer
    r.camera = camera
    frame = env.render()
    x, y = r.path_line.get_data()
    view = (*r.ax.get_xlim(), *r.ax.get_ylim())
    env.close()
    return frame, view, np.asarray(x), np.asarray(y)


def _inside(view, x, y) -> np.ndarray:
    x0, x1, y0, y1 = view
    return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)


def test_default_camera_keeps_the_whole_closed_path_in_view():
    from auv_formation_env.auv_formation.rendering import DEFAULT_CAMERA

    assert DEFAULT_CAMERA == "path"
    _, view, x, y = _view_and_path("path", path="circle")
    assert _inside(view, x, y).all()
    _, fleet_view, x, y = _view_and_path("fleet", path="circle")
    assert not _inside(fleet_view, x, y).all()  # the close-up crops the lap
    assert fleet_view[1] - fleet_view[0] < view[1] - view[0]


def test_path_camera_shows_path_ahead_of_the_leader_on_open_paths():
    frame, view, x, y = _view_and_path("path", path="line", n_agents=5)
    assert frame.shape == (512, 512, 3)
    inside = _inside(view, x, y)
    assert inside.sum() > 10 and np.ptp(x[inside]) >= 60.0  # at least the 60 m ahead + 20 m behind stretch


def test_bad_camera_names_the_allowed_and_the_closest():
    env = auv_formation_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    env.render()
    with pytest.raises(ValueError, match=r"camera must be one of 'path', 'fleet', got 'fleat'; did you mean 'fleet'"):
        env._renderer.camera = "fleat"
    env.close()


def test_links_are_drawn_in_full_between_vehicles():
    env = auv_formation_v0.parallel_env(render_mode="rgb_array", comms="perfect")
    env.reset(seed=0)
    for _ in range(4):
        env.step(_zero(env))
    env.render()
    pos = np.asarray(env._out["eta"][0, :, :2], dtype=float)
    segs = env._renderer.links.get_segments()
    assert segs, "no link drawn under perfect comms"
    for seg in segs:  # both ends on a vehicle: no half lines ending in open water
        for end in seg:
            assert np.min(np.hypot(*(pos - end).T)) < 1e-6
    env.close()


def test_record_episode_camera(tmp_path):
    env = auv_formation_v0.parallel_env(render_mode="rgb_array", max_cycles=3, render_size=128)
    with pytest.raises(ValueError, match="did you mean 'path'"):
        record_episode(env, path=tmp_path / "bad.gif", camera="paht")
    assert not (tmp_path / "bad.gif").exists()
    out = record_episode(env, path=tmp_path / "fleet.gif", seed=0, camera="fleet")
    assert env._renderer.camera == "fleet" and _read_frames(out).shape[0] == 4
    env.close()
