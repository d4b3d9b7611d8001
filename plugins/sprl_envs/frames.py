"""RGB frames of the 2-D envs (point-mass, maze), drawn with matplotlib's Agg canvas.

``render_mode="rgb_array"`` of :class:`~sprl_envs.point_mass.PointMassEnv` and
:class:`~sprl_envs.maze.MazeEnv` returns these frames. Both envs are planar, so a top-down
drawing shows everything the dynamics know, needs no GL library, and looks the same on every
machine. A painter builds its figure once and then only moves its artists, so one frame costs
one Agg draw (milliseconds), not a new figure.

Frames are ``FRAME_PX`` x ``FRAME_PX`` pixels, a multiple of 16, so video encoders take them
without rescaling.
"""

from __future__ import annotations

from typing import Any

import numpy as np

FRAME_PX = 480
_DPI = 96


def _figure():
    """A (figure, axis) pair on a private Agg canvas (no pyplot: no global backend switch)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(FRAME_PX / _DPI, FRAME_PX / _DPI), dpi=_DPI)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.08, 0.08, 0.88, 0.84))
    return fig, ax


def figure_rgb(fig) -> np.ndarray:
    """The figure as an (H, W, 3) uint8 array (a copy: the canvas buffer is reused)."""
    fig.canvas.draw()
    return np.array(fig.canvas.buffer_rgba())[..., :3]


class PaintedFrames:
    """``render()`` of a planar gymnasium env drawn by one of this module's painters.

    The painter is built at the first frame (so matplotlib loads only when frames are asked
    for) and told the context of every new episode: the env sets ``_new_episode`` at reset and
    says how to build its painter, what context it plays and where its body is.
    """

    render_mode: str | None
    _painter: Any = None
    _new_episode: bool = True
    _t: int

    def make_painter(self) -> Any:
        """The env's painter (called once, at the first frame)."""
        raise NotImplementedError

    def painted_context(self) -> np.ndarray:
        """The context of the episode in progress, drawn once per episode."""
        raise NotImplementedError

    def painted_position(self) -> tuple[float, float]:
        """The (x, y) of the moving body now."""
        raise NotImplementedError

    def render(self) -> np.ndarray | None:
        """The current frame, (FRAME_PX, FRAME_PX, 3) uint8, when ``render_mode="rgb_array"``."""
        if self.render_mode is None:
            return None
        if self._painter is None:
            self._painter = self.make_painter()
        if self._new_episode:
            self._painter.new_episode(self.painted_context())
            self._new_episode = False
        return self._painter.frame(*self.painted_position(), self._t)


class PointMassPainter:
    """The gate wall (black) at y = 0, the goal disc (green), the point (red) and its trail.

    ``context`` = (gate position, gate width); the wall spans x in [-4, 4] minus the gate.
    """

    def __init__(self, goal: np.ndarray, success_radius: float) -> None:
        from matplotlib.patches import Circle

        self.fig, ax = _figure()
        ax.set_xlim(-4.0, 4.0)
        ax.set_ylim(-4.0, 4.0)
        ax.set_aspect("equal")
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.add_patch(Circle(tuple(goal), success_radius, color="tab:green", alpha=0.6))
        (self.left,) = ax.plot([], [], color="black", lw=4, solid_capstyle="butt")
        (self.right,) = ax.plot([], [], color="black", lw=4, solid_capstyle="butt")
        (self.trail,) = ax.plot([], [], color="tab:red", lw=1, alpha=0.5)
        (self.point,) = ax.plot([], [], "o", color="tab:red", ms=8)
        self.title = ax.set_title("")
        self._xs: list[float] = []
        self._ys: list[float] = []

    def new_episode(self, context: np.ndarray) -> None:
        pos, width = float(context[0]), float(context[1])
        self.left.set_data([-4.0, pos - width / 2], [0.0, 0.0])
        self.right.set_data([pos + width / 2, 4.0], [0.0, 0.0])
        self._context = (pos, width)
        self._xs, self._ys = [], []

    def frame(self, x: float, y: float, t: int) -> np.ndarray:
        self._xs.append(x)
        self._ys.append(y)
        self.trail.set_data(self._xs, self._ys)
        self.point.set_data([x], [y])
        pos, width = self._context
        self.title.set_text(f"point-mass, gate at {pos:.2f} width {width:.2f}, step {t}")
        return figure_rgb(self.fig)


class MazePainter:
    """The maze from above: walls (black), start region (red tint), goal (green), ball (red)."""

    def __init__(
        self,
        wall_lo: np.ndarray,
        wall_hi: np.ndarray,
        start: tuple[np.ndarray, np.ndarray],
        view: tuple[np.ndarray, np.ndarray],
        radius: float,
        goal_radius: float,
    ) -> None:
        from matplotlib.patches import Circle, Rectangle

        self.fig, ax = _figure()
        for a, b in zip(wall_lo, wall_hi, strict=True):
            ax.add_patch(Rectangle(tuple(a), *(b - a), facecolor="black", edgecolor="none"))
        lo, hi = start
        ax.add_patch(Rectangle(tuple(lo), *(hi - lo), facecolor="tab:red", alpha=0.15))
        ax.set_xlim(view[0][0], view[1][0])
        ax.set_ylim(view[0][1], view[1][1])
        ax.set_aspect("equal")
        self.goal = ax.add_patch(Circle((0.0, 0.0), goal_radius, color="tab:green", alpha=0.8))
        self.ball = ax.add_patch(Circle((0.0, 0.0), radius, color="tab:red"))
        (self.trail,) = ax.plot([], [], color="tab:red", lw=1, alpha=0.5)
        self.title = ax.set_title("")
        self._xs: list[float] = []
        self._ys: list[float] = []

    def new_episode(self, goal: np.ndarray) -> None:
        self.goal.set_center((float(goal[0]), float(goal[1])))
        self._goal = (float(goal[0]), float(goal[1]))
        self._xs, self._ys = [], []

    def frame(self, x: float, y: float, t: int) -> np.ndarray:
        self._xs.append(x)
        self._ys.append(y)
        self.trail.set_data(self._xs, self._ys)
        self.ball.set_center((x, y))
        gx, gy = self._goal
        self.title.set_text(f"maze, goal ({gx:.2f}, {gy:.2f}), step {t}")
        return figure_rgb(self.fig)
