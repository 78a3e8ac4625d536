"""Top-down matplotlib renderer of ``auv_formation_v0`` (``render_mode="rgb_array"`` or ``"human"``).

One frame shows, in the horizontal plane (x right, y up, metres; heading psi from +x towards +y):

* the reference path (a full lap of closed paths, else a window of theta around the fleet),
* the virtual leader p(theta_0) (black star),
* each vehicle as a pentagon hull of length L and beam L/4 at (x, y, psi), one colour per agent,
  enlarged when the view is wide (the legend then says by how much),
* each vehicle's desired slot eta_d (x marker) and a dotted line from the vehicle to it,
* the recent trail of each vehicle,
* the active acoustic links: a full line between vehicles i and j whenever one of them holds a message
  from the other younger than 2 comm periods, coloured by the younger message's age; solid when both
  directions are heard, dashed when only one is (the legend says so),
* a title with the time, the mean position error and the step.

The camera (``camera=`` of :class:`Renderer`, else the config's ``render_camera`` if it has one, else
:data:`DEFAULT_CAMERA`) is one of :data:`CAMERAS`: ``"path"`` (default) fits the vehicles, slots and
leader *and* the reference path (the whole lap of a closed path, else a stretch of it around the leader)
so the path never leaves the view; ``"fleet"`` fits only the vehicles, slots and leader (a close-up of
the formation). Either way the margin is at least ``MIN_MARGIN`` and the aspect is equal.
``rgb_array`` draws on an off-screen Agg canvas (``matplotlib.figure.Figure``; pyplot is not touched);
``human`` shows the frame in a pyplot window, or warns once and draws nothing when no interactive
backend is available. The figure and its artists are built once and updated in place each frame.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium
import matplotlib
import numpy as np
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.colors import LinearSegmentedColormap, to_rgba_array
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Polygon
from matplotlib.ticker import MaxNLocator

from ..config import RENDER_CAMERAS
from ..core.channel import T_SEND
from ..core.paths import Circle, Lemniscate

__all__ = ["CAMERAS", "DEFAULT_CAMERA", "Renderer", "agent_colors", "check_camera"]

FIG_INCHES = 5.12  # the layout is fixed in inches; dpi = render_size / FIG_INCHES scales it to the frame
AX_RECT = (0.115, 0.165, 0.855, 0.755)  # left, bottom, width, height (figure fraction)
AX_RECT_COMPACT = (0.14, 0.075, 0.83, 0.835)  # below COMPACT_BELOW px: no legend, larger text
COMPACT_BELOW = 384
MIN_HALF_SPAN = 20.0  # m: the view is never narrower than 40 m
MARGIN_FRAC = 0.15  # margin around the fitted points, fraction of their extent ...
MIN_MARGIN = 8.0  # ... but at least this (m)
MIN_HULL_FRAC = 0.035  # hull drawn at least this fraction of the view width long (N <= 10; less for more)
PATH_SAMPLES = 600
MAX_INDEX_LABELS = 8  # agent indices written next to the hulls up to this many agents
MAX_FULL_LINKS = 16  # above this many agents only each receiver's nearest links are drawn
LINK_FRESH, LINK_OLD = "#1a1a8c", "#c9b8e8"  # link colour at age 0 and at age 2 comm periods
LINK_CMAP = LinearSegmentedColormap.from_list("auv_link_age", [LINK_FRESH, LINK_OLD])
PATH_COLOR = "#8a8a8a"
LEADER_COLOR = "black"
PROXY_COLOR = "#6f6f6f"  # legend entries of per-agent artists (their colour differs per agent)
BG_COLOR = "#f4f8fb"
CAMERAS = RENDER_CAMERAS
DEFAULT_CAMERA = "path"
PATH_AHEAD, PATH_BEHIND = 60.0, 20.0  # m of an open path kept in the "path" view ahead of / behind the leader
ONE_WAY_DASH = (0, (3.0, 2.0))


def check_camera(camera: str) -> str:
    """``camera`` if it is one of :data:`CAMERAS`; else a ValueError naming the allowed and the closest."""
    if camera in CAMERAS:
        return camera
    from ..errors import did_you_mean

    hint = did_you_mean(str(camera), CAMERAS, cutoff=0.6)
    raise ValueError(f"camera must be one of {', '.join(map(repr, CAMERAS))}, got {camera!r}{hint}")


def agent_colors(n: int) -> np.ndarray:
    """(n, 4) RGBA: tab10 for up to 10 agents, else evenly spaced hues of ``turbo``."""
    if n <= 10:
        return to_rgba_array(matplotlib.colormaps["tab10"].colors[:n])
    return matplotlib.colormaps["turbo"](np.linspace(0.05, 0.95, n))


def hull_outline(length: float) -> np.ndarray:
    """(5, 2) body-frame pentagon (m): blunt stern, pointed bow along +x, beam length / 4."""
    h, w = 0.5 * length, 0.125 * length
    return np.array([[h, 0.0], [0.3 * length, w], [-h, w], [-h, -w], [0.3 * length, -w]])


class Renderer:
    """Draws the state of ``env`` (an ``AUVFormationParallelEnv``) on a reusable matplotlib figure."""

    def __init__(self, env: Any, mode: str, camera: str | None = None) -> None:
        if mode not in ("human", "rgb_array"):
            raise ValueError(f"render mode must be 'human' or 'rgb_array', got {mode!r}")
        self.env = env
        self.mode = mode
        cfg = env.config
        self.camera = camera if camera is not None else (getattr(cfg, "render_camera", None) or DEFAULT_CAMERA)
        self.size = int(cfg.render_size)
        self.fps = int(cfg.render_fps)
        self.n = int(cfg.n_agents)
        self.hull_length = float(cfg.vehicle.L)
        self.compact = self.size < COMPACT_BELOW
        self._font = 1.0 if not self.compact else min(1.7, COMPACT_BELOW / self.size * 1.15)
        self._hull = hull_outline(self.hull_length)
        self._colors = agent_colors(self.n)
        self._min_hull_frac = MIN_HULL_FRAC * min(1.0, math.sqrt(10.0 / self.n))
        self._links_per_agent = max(3, int(cfg.n_neighbors))
        self._closed_path: np.ndarray | None = None
        self._closed = isinstance(env._sim.path, (Circle, Lemniscate))
        self._hull_scale: float | None = None
        self._strip: tuple[slice, slice, np.ndarray] | None = None  # cached pixels of the static legend
        self._human_ok: bool | None = None  # None: not tried yet
        self._plt = None
        self.fig: Figure | None = None
        self.canvas = None
        self.legend = None
        if mode == "rgb_array":
            from matplotlib.backends.backend_agg import FigureCanvasAgg

            self.fig = Figure(figsize=(FIG_INCHES, FIG_INCHES), dpi=self.size / FIG_INCHES)
            self.canvas = FigureCanvasAgg(self.fig)
            self._build()

    @property
    def camera(self) -> str:
        """The camera, one of :data:`CAMERAS` (settable; checked)."""
        return self._camera

    @camera.setter
    def camera(self, value: str) -> None:
        self._camera = check_camera(value)

    # ------------------------------------------------------------------ figure
    def _build(self) -> None:
        fig = self.fig
        fs = self._font
        n = self.n
        colors = self._colors
        fig.patch.set_facecolor("white")
        ax = fig.add_axes(AX_RECT_COMPACT if self.compact else AX_RECT)
        self.ax = ax
        ax.set_facecolor(BG_COLOR)
        ax.tick_params(labelsize=7 * fs, length=2.5, pad=1.5)
        ax.xaxis.set_major_locator(MaxNLocator(6, steps=[1, 2, 2.5, 5, 10]))
        ax.yaxis.set_major_locator(MaxNLocator(6, steps=[1, 2, 2.5, 5, 10]))
        if not self.compact:
            ax.set_xlabel("x [m]", fontsize=7)
            ax.set_ylabel("y [m]", fontsize=7)
            # fixed label positions: matplotlib then skips measuring the tick labels every frame
            ax.xaxis.set_label_coords(0.5, -0.05)
            ax.yaxis.set_label_coords(-0.085, 0.5)
        ax.grid(True, color="white", lw=0.8)
        ax.set_axisbelow(True)
        many = n > 16
        (self.path_line,) = ax.plot([], [], "-", color=PATH_COLOR, lw=1.3, zorder=1)
        self.trails = LineCollection([], colors=colors, linewidths=0.6 if many else 1.2, alpha=0.55, zorder=2)
        ax.add_collection(self.trails)
        self.errors = LineCollection([], colors=colors, linewidths=0.8, linestyles=":", zorder=3)
        ax.add_collection(self.errors)
        link_lw = 1.6 * min(1.0, math.sqrt(6.0 / n)) if n > 1 else 1.6
        self.links = LineCollection(
            [], cmap=LINK_CMAP, linewidths=max(link_lw, 0.7), alpha=0.9 if n <= 6 else 0.65, zorder=4
        )
        self.links.set_clim(0.0, 1.0)
        ax.add_collection(self.links)
        ms = 7 if not many else 4
        self.slots = ax.scatter(np.zeros(n), np.zeros(n), s=ms**2, marker="x", c=colors, linewidths=1.5, zorder=5)
        self.hulls = PolyCollection(
            [], facecolors=colors, edgecolors="black", linewidths=0.6 if not many else 0.15, zorder=6
        )
        ax.add_collection(self.hulls)
        (self.leader,) = ax.plot([], [], "*", color=LEADER_COLOR, ms=11, mec="white", mew=0.6, zorder=7)
        self.labels = []
        if n <= MAX_INDEX_LABELS:
            for i in range(n):
                txt = ax.text(
                    0.0,
                    0.0,
                    str(i),
                    fontsize=7 * fs,
                    color=colors[i],
                    fontweight="bold",
                    zorder=8,
                    ha="center",
                    va="center",
                    clip_on=True,
                )
                self.labels.append(txt)
        self.title = fig.text(0.5, 0.96, "", ha="center", va="center", fontsize=8.5 * fs)
        self.legend = None
        self._hull_legend_text = None
        if not self.compact:
            self._build_legend()

    def _build_legend(self) -> None:
        period = self._comm_period()
        hull_proxy = Polygon(self._hull, closed=True, facecolor=PROXY_COLOR, edgecolor="black", lw=0.6)
        handles = [
            Line2D([], [], color=PATH_COLOR, lw=1.3),
            Line2D([], [], ls="", marker="*", color=LEADER_COLOR, ms=9),
            hull_proxy,
            Line2D([], [], ls="", marker="x", color=PROXY_COLOR, ms=6, mew=1.5),
            Line2D([], [], color=PROXY_COLOR, lw=1.2, alpha=0.55),
            Line2D([], [], color=PROXY_COLOR, lw=0.8, ls=":"),
            Line2D([], [], color=LINK_FRESH, lw=1.6),
            Line2D([], [], color=LINK_OLD, lw=1.6),
            Line2D([], [], color=LINK_FRESH, lw=1.6, ls=ONE_WAY_DASH),
        ]
        labels = [
            "path",
            "virtual leader",
            "AUV hull",
            "desired slot",
            "trail",
            "error to slot",
            "link, msg age 0 s",
            f"link, age {2 * period:g} s",
            "one-way link",
        ]
        self.legend = self.fig.legend(
            handles,
            labels,
            loc="lower center",
            bbox_to_anchor=(0.5, 0.028),
            ncol=5,
            fontsize=6.5,
            frameon=False,
            handlelength=1.6,
            columnspacing=1.0,
            handletextpad=0.5,
            borderaxespad=0.0,
        )
        self._hull_legend_text = self.legend.get_texts()[2]
        caption = "colours: one per agent;  link: a message heard in the last 2 comm periods (dashed: one way only)"
        if self.n > MAX_FULL_LINKS:
            caption += f" (its {self._links_per_agent} nearest)"
        self.caption = self.fig.text(
            0.5,
            0.012,
            caption,
            ha="center",
            va="bottom",
            fontsize=5.5,
            color="#555555",
        )

    def _comm_period(self) -> float:
        return float(self.env._sim.channel.p.period)

    # ------------------------------------------------------------------ data
    def _path_points(self, theta: np.ndarray, half_span: float) -> np.ndarray:
        path = self.env._sim.path
        if self._closed:
            if self._closed_path is None:
                lam = float(path.wavelength)
                ts = np.linspace(0.0, lam, 4 * PATH_SAMPLES // 3 + 1)
                self._closed_path = path.derivatives(ts)[0]
            return self._closed_path
        th = theta[np.isfinite(theta)]
        if th.size == 0:
            return np.empty((0, 2))
        speed = float(np.hypot(*path.derivatives(np.array([th.mean()]))[1][0]))
        window = 3.0 * half_span / max(speed, 1e-3)
        ts = np.linspace(th.min() - window, th.max() + window, PATH_SAMPLES)
        return path.derivatives(ts)[0]

    def _path_in_view(self, theta0: float) -> np.ndarray:
        """Points of the path the "path" camera keeps in view: a closed path's lap, else the stretch from
        ``PATH_BEHIND`` m behind to ``PATH_AHEAD`` m ahead of the leader."""
        path = self.env._sim.path
        if self._closed:
            return self._path_points(np.array([theta0]), MIN_HALF_SPAN)
        if not math.isfinite(theta0):
            return np.empty((0, 2))
        speed = float(np.hypot(*path.derivatives(np.array([theta0]))[1][0]))
        speed = max(speed, 1e-3)
        ts = np.linspace(theta0 - PATH_BEHIND / speed, theta0 + PATH_AHEAD / speed, 41)
        return path.derivatives(ts)[0]

    def _view(self, pts: np.ndarray) -> tuple[float, float, float, float]:
        """Square-in-pixels limits (x0, x1, y0, y1) fitting ``pts`` (M, 2) with a margin."""
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if pts.size == 0:
            return (-MIN_HALF_SPAN, MIN_HALF_SPAN, -MIN_HALF_SPAN, MIN_HALF_SPAN)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        centre = 0.5 * (lo + hi)
        half = 0.5 * (hi - lo) + np.maximum(MARGIN_FRAC * (hi - lo).max(), MIN_MARGIN)
        rect = AX_RECT_COMPACT if self.compact else AX_RECT
        ratio = rect[3] / rect[2]  # the figure is square: axes height / width in pixels
        hx = max(half[0], half[1] / ratio, MIN_HALF_SPAN)
        hy = hx * ratio
        return (centre[0] - hx, centre[0] + hx, centre[1] - hy, centre[1] + hy)

    def _link_segments(self, pos: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Full segments between every pair with a message younger than 2 periods in either direction, the
        younger message's age (fraction of 2 periods) and whether the pair hears each other both ways."""
        table = self.env._sim.channel.table[:, 0]  # (F, receiver, sender)
        age = t - table[T_SEND]
        limit = 2.0 * self._comm_period()
        ok = (age < limit) & ~np.eye(self.n, dtype=bool)
        ok &= np.all(np.isfinite(pos), axis=1)[:, None] & np.all(np.isfinite(pos), axis=1)[None, :]
        if self.n > MAX_FULL_LINKS:  # readability (and speed): each receiver's nearest few links only
            d = np.hypot(*(pos[:, None, :] - pos[None, :, :]).transpose(2, 0, 1))
            d = np.where(ok, d, np.inf)
            k = min(self._links_per_agent, self.n - 1)
            nearest = np.argpartition(d, k - 1, axis=1)[:, :k]
            keep = np.zeros_like(ok)
            np.put_along_axis(keep, nearest, True, axis=1)
            ok &= keep
        any_way = ok | ok.T
        i, j = np.nonzero(np.triu(any_way, 1))
        if i.size == 0:
            return np.empty((0, 2, 2)), np.empty(0), np.empty(0, dtype=bool)
        seg = np.stack([pos[i], pos[j]], axis=1)
        youngest = np.minimum(np.where(ok, age, np.inf)[i, j], np.where(ok.T, age.T, np.inf)[i, j])
        return seg, youngest / limit, ok[i, j] & ok[j, i]

    # ------------------------------------------------------------------ draw
    def _update(self) -> None:
        env = self.env
        out = env._out
        sim = env._sim
        eta = np.asarray(out["eta"][0], dtype=float)
        eta_d = np.asarray(out["eta_d"][0], dtype=float)
        pos = eta[:, :2]
        t = float(out["t"][0])
        theta0 = float(sim.theta0[0])
        leader = sim.path.derivatives(np.array([theta0]))[0][0]

        fit = [pos, eta_d[:, :2], leader[None]]
        if self._camera == "path":
            fit.append(self._path_in_view(theta0))
        x0, x1, y0, y1 = self._view(np.concatenate(fit))
        self.ax.set_xlim(x0, x1)
        self.ax.set_ylim(y0, y1)
        half_span = 0.5 * (x1 - x0)

        theta = np.concatenate([np.asarray(out["theta"][0], dtype=float).ravel(), [theta0]])
        p = self._path_points(theta, half_span)
        self.path_line.set_data(p[:, 0], p[:, 1])
        self.leader.set_data([leader[0]], [leader[1]])

        trails = np.stack(list(env._trails), axis=1) if len(env._trails) else pos[:, None]
        self.trails.set_segments(list(trails))
        self.errors.set_segments(list(np.stack([pos, eta_d[:, :2]], axis=1)))
        self.slots.set_offsets(eta_d[:, :2])

        scale = max(1.0, self._min_hull_frac * (x1 - x0) / self.hull_length)
        scale = float(np.ceil(scale * 2.0) / 2.0) if scale > 1.0 else 1.0  # steps of 0.5: a stable legend
        c, s = np.cos(eta[:, 2]), np.sin(eta[:, 2])
        hull = self._hull * scale  # (5, 2)
        hx = pos[:, None, 0] + c[:, None] * hull[None, :, 0] - s[:, None] * hull[None, :, 1]
        hy = pos[:, None, 1] + s[:, None] * hull[None, :, 0] + c[:, None] * hull[None, :, 1]
        self.hulls.set_verts(np.stack([hx, hy], axis=-1))
        if scale != self._hull_scale:
            self._hull_scale = scale
            self._strip = None  # the legend changes: draw it again
            if self._hull_legend_text is not None:
                text = "AUV hull" if scale == 1.0 else f"AUV hull (\u00d7{scale:g} size)"
                self._hull_legend_text.set_text(text)
        offset = 0.45 * scale * self.hull_length + 0.022 * (x1 - x0)  # agent index just above the hull
        for i, txt in enumerate(self.labels):
            txt.set_position((pos[i, 0], pos[i, 1] + offset))

        seg, age, both = self._link_segments(pos, t)
        self.links.set_segments(list(seg))
        self.links.set_array(age)
        self.links.set_linestyles(["solid" if b else ONE_WAY_DASH for b in both] or ["solid"])

        err = np.asarray(out["pos_error"][0], dtype=float)
        mean_err = float(np.mean(err)) if np.all(np.isfinite(err)) else math.nan
        step = int(sim.step_count[0])
        if self.compact:
            hulls = "" if self._hull_scale == 1.0 else f"  (hulls \u00d7{self._hull_scale:g})"
            self.title.set_text(f"t = {t:.1f} s | mean error {mean_err:.2f} m{hulls}")
        else:
            self.title.set_text(f"t = {t:.1f} s  |  step {step}  |  mean position error {mean_err:.2f} m")

    def draw(self) -> np.ndarray | None:
        """Render the current state: an (H, W, 3) uint8 array for "rgb_array", None for "human"."""
        if self.mode != "rgb_array":
            self._draw_human()
            return None
        if self.fig is None:
            raise RuntimeError("render() after close(): the renderer's figure was released")
        self._update()
        if self.legend is None:
            self.canvas.draw()
            return np.array(np.asarray(self.canvas.buffer_rgba())[..., :3])
        # The legend strip is static and costs ~40 % of a draw: render it once, then paste its pixels.
        if self._strip is None:
            self.legend.set_visible(True)
            self.caption.set_visible(True)
            self.canvas.draw()
            frame = np.array(np.asarray(self.canvas.buffer_rgba())[..., :3])
            renderer = self.canvas.get_renderer()
            top = max(self.legend.get_window_extent(renderer).y1, self.caption.get_window_extent(renderer).y1)
            h = frame.shape[0]
            rows = slice(max(0, h - int(math.ceil(top)) - 2), h)
            self._strip = (rows, slice(None), frame[rows].copy())
            self.legend.set_visible(False)
            self.caption.set_visible(False)
            return frame
        self.canvas.draw()
        frame = np.array(np.asarray(self.canvas.buffer_rgba())[..., :3])
        rows, cols, pixels = self._strip
        frame[rows, cols] = pixels
        return frame

    # ------------------------------------------------------------------ human
    def _draw_human(self) -> None:
        if self._human_ok is False:
            return
        if self._human_ok is None:
            self._human_ok = self._open_window()
            if not self._human_ok:
                return
        plt = self._plt
        if not plt.fignum_exists(self.fig.number):  # the user closed the window: open a new one
            self._human_ok = self._open_window()
            if not self._human_ok:
                return
        self._update()
        self.fig.canvas.draw_idle()
        plt.pause(1.0 / self.fps)

    def _open_window(self) -> bool:
        try:
            import matplotlib.pyplot as plt
            from matplotlib.backends import BackendFilter, backend_registry

            backend = matplotlib.get_backend().lower()
            non_interactive = {b.lower() for b in backend_registry.list_builtin(BackendFilter.NON_INTERACTIVE)}
            if backend in non_interactive:
                raise RuntimeError(f"matplotlib backend {backend!r} is non-interactive")
            plt.ion()
            self.fig = plt.figure(figsize=(FIG_INCHES, FIG_INCHES), dpi=self.size / FIG_INCHES)
            self.fig.canvas.manager.set_window_title("auv_formation_v0")
            self._plt = plt
            self._hull_scale = None
            self._build()
            plt.show(block=False)
            return True
        except Exception as exc:  # no display, no GUI toolkit, ...
            gymnasium.logger.warn(
                f"render_mode='human' needs an interactive matplotlib backend and a display ({exc}); "
                "nothing is shown. Use render_mode='rgb_array' to get frames."
            )
            if self.fig is not None and self._plt is not None:
                self._plt.close(self.fig)
            self.fig = None
            return False

    # ------------------------------------------------------------------ close
    def close(self) -> None:
        """Release the figure (and close the window in human mode)."""
        if self.fig is not None:
            if self._plt is not None:
                self._plt.close(self.fig)
            else:
                self.fig.clear()
        self.fig = None
        self.canvas = None
        self._human_ok = False
