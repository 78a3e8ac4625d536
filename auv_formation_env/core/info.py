"""The one schema of the info fields, shared by the PettingZoo env, the vector env, the SB3 adapter and the
baselines.

Every field is flat (an array or a scalar per agent, never a nested dict), so RL libraries that build
specs from the infos (TorchRL's ``PettingZooWrapper``, BenchMARL) take them unchanged. Privileged ground
truth (payload, current, the leader's true path parameter) is present only when the env is built with
``privileged_info=True``: evaluation code opts in, a policy never sees it by accident.

The task layer's last unit, :func:`info_copy`, writes every per-agent field into one packed row of
``COLUMNS`` (float64; counts and flags as 0/1) per agent; the message table is its own (N, 10) block. The
vector env slices those arrays into ``(B, N, ...)`` fields (:func:`batched_infos`); the PettingZoo env
copies one copy's rows, and each agent's dict (:class:`AgentInfo`) is built from that copy when it is first used
(:func:`agent_infos`).
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from .jit import njit, njit_unit
from .task import REWARD_TERMS

__all__ = ["COLUMNS", "END_COLLISION", "END_DIVERGED", "END_NONE", "END_NONFINITE", "INFO_FIELDS", "N_COLUMNS",
           "PRIVILEGED_FIELDS", "PUBLIC_FIELDS", "AgentInfo", "InfoField",
           "agent_infos", "batched_infos", "copy_infos", "info_copy"]


class InfoField(NamedTuple):
    name: str
    width: int  # columns per agent (1: a scalar); 0: the (N, 10) message block
    kind: type  # float, int or bool (the type handed out)
    meaning: str
    privileged: bool = False


INFO_FIELDS: tuple[InfoField, ...] = (
    InfoField("eta", 3, float, "pose x, y (m), psi (rad) in the earth frame"),
    InfoField("nu", 3, float, "body velocity u, v (m/s), r (rad/s)"),
    InfoField("eta_d", 3, float, "desired pose of the agent's formation slot (m, m, rad)"),
    InfoField("eta_d_dot", 3, float, "its time derivative (m/s, m/s, rad/s)"),
    InfoField("eta_d_ddot", 3, float, "its second derivative (m/s^2, m/s^2, rad/s^2)"),
    InfoField("tau", 3, float, "applied force after saturation X, Y (N), N (N m)"),
    InfoField("action", 3, float, "applied normalised action (X, Y, N); Y = 0 in thrust_yaw"),
    InfoField("formation_offset", 3, float, "designation vector l_i (m, m, rad) in the path frame"),
    InfoField("theta", 1, float, "own path parameter theta_i (theta units)"),
    InfoField("theta_dot", 1, float, "its rate (1/s), the consensus law Eq. 16"),
    InfoField("theta_ddot", 1, float, "its feed-forward acceleration (1/s^2)"),
    InfoField("pos_error", 1, float, "distance to the slot |p - p_d| (m)"),
    InfoField("heading_error", 1, float, "wrapped psi - psi_d (rad)"),
    InfoField("formation_error", 1, float, "mean_j |e_i - e_j| (m)"),
    InfoField("consensus_error", 1, float, "xi_i of Eq. 16 (theta units)"),
    InfoField("n_heard", 1, int, "acoustic messages received this step"),
    InfoField("collision", 1, bool, "nearest vehicle closer than safety_radius"),
    InfoField("min_distance", 1, float, "distance to the nearest vehicle (m; inf alone)"),
    InfoField("leader_access", 1, bool, "a_i0: the agent hears the virtual leader this step"),
    InfoField("leader_theta", 1, float, "theta_0 as the agent knows it (0 without leader access)"),
    InfoField("leader_theta_dot", 1, float, "U_0 / |p'(theta_0)| as the agent knows it (1/s; 0 without access)"),
    InfoField("t", 1, float, "time (s)"),
    InfoField("end_reason", 1, int, "why the fleet's episode ended at this step: 0 it did not (or truncation), "
              "1 collision, 2 divergence (position error above divergence_bound), 3 non-finite plant (a plant "
              "step that left PLANT_BOUND, undone: the outputs hold the last state within it)"),
    *(InfoField(f"reward_{k}", 1, float, f"weighted reward term -w c of '{k}'") for k in REWARD_TERMS),
    InfoField("messages", 0, float, "last message from every vehicle (N, 10): valid, age s, theta, theta_dot, "
              "x, y, psi, u, v, r"),
    InfoField("truth_payload_mass", 1, float, "true payload (kg)", privileged=True),
    InfoField("truth_current", 2, float, "true earth-frame current (m/s)", privileged=True),
    InfoField("truth_theta_leader", 1, float, "true theta_0 of the virtual leader", privileged=True),
)
PUBLIC_FIELDS = tuple(f.name for f in INFO_FIELDS if not f.privileged)
PRIVILEGED_FIELDS = tuple(f.name for f in INFO_FIELDS if f.privileged)


def _columns() -> dict[str, slice]:
    cols, at = {}, 0
    for f in INFO_FIELDS:
        if f.width:
            cols[f.name] = slice(at, at + f.width)
            at += f.width
    return cols


COLUMNS = _columns()
N_COLUMNS = max(s.stop for s in COLUMNS.values())
_C = {name: s.start for name, s in COLUMNS.items()}
C_ETA, C_NU, C_REF, C_TAU, C_ACTION, C_OFFSET = _C["eta"], _C["nu"], _C["eta_d"], _C["tau"], _C["action"], \
    _C["formation_offset"]
C_THETA, C_THETA_DOT, C_THETA_DDOT = _C["theta"], _C["theta_dot"], _C["theta_ddot"]
C_POS, C_HEADING, C_FORMATION, C_XI = _C["pos_error"], _C["heading_error"], _C["formation_error"], \
    _C["consensus_error"]
C_HEARD, C_COLLISION, C_MIN_DIST = _C["n_heard"], _C["collision"], _C["min_distance"]
C_ACCESS, C_LEADER, C_LEADER_DOT, C_T = _C["leader_access"], _C["leader_theta"], _C["leader_theta_dot"], _C["t"]
C_REWARD, C_PAYLOAD, C_CURRENT, C_TRUTH_LEADER = _C["reward_tracking"], _C["truth_payload_mass"], \
    _C["truth_current"], _C["truth_theta_leader"]
C_END = _C["end_reason"]
END_NONE, END_COLLISION, END_DIVERGED, END_NONFINITE = 0, 1, 2, 3  # the values of infos["end_reason"]


@njit
def info_rows(x, tau, act, offsets, ref, theta, theta_dot, theta_ddot, xi, n_heard, cons, dm, errors: tuple,
              terms, leader: tuple, current: tuple, end_reason: int, info) -> None:
    """Every per-agent info field of one copy into its packed rows info (N, N_COLUMNS).

    ``errors`` = (pos_error, heading_error, formation_error, min_distance, collision) (N,) each; ``leader`` =
    (t, theta_0, theta_0_dot); ``current`` = the true earth-frame current (2 floats, zero without one);
    ``end_reason`` the fleet's (:func:`end_reason_of`).
    """
    pos_error, heading_error, formation_error, min_distance, collision = errors
    t, theta0, theta0_dot = leader
    for i in range(info.shape[0]):
        for k in range(3):
            info[i, C_ETA + k] = x[6 * i + k]
            info[i, C_NU + k] = x[6 * i + 3 + k]
            info[i, C_TAU + k] = tau[i, k]
            info[i, C_ACTION + k] = act[i, k]
            info[i, C_OFFSET + k] = offsets[i, k]
        for k in range(9):
            info[i, C_REF + k] = ref[i, k]
        info[i, C_THETA] = theta[i]
        info[i, C_THETA_DOT] = theta_dot[i]
        info[i, C_THETA_DDOT] = theta_ddot[i]
        info[i, C_POS] = pos_error[i]
        info[i, C_HEADING] = heading_error[i]
        info[i, C_FORMATION] = formation_error[i]
        info[i, C_XI] = xi[i]
        info[i, C_HEARD] = n_heard[i]
        info[i, C_COLLISION] = 1.0 if collision[i] else 0.0
        info[i, C_MIN_DIST] = min_distance[i]
        access = cons[i, 0] > 0.0
        info[i, C_ACCESS] = 1.0 if access else 0.0
        info[i, C_LEADER] = theta0 if access else 0.0
        info[i, C_LEADER_DOT] = theta0_dot if access else 0.0
        info[i, C_T] = t
        info[i, C_END] = end_reason
        for k in range(6):
            info[i, C_REWARD + k] = terms[i, k]
        info[i, C_PAYLOAD] = dm[i]
        info[i, C_CURRENT] = current[0]
        info[i, C_CURRENT + 1] = current[1]
        info[i, C_TRUTH_LEADER] = theta0


@njit
def end_reason_of(terminated: bool, nonfinite: bool, diverged: bool) -> int:
    """``infos["end_reason"]`` from the fleet's flags (``core.task.termination``): the first of non-finite plant,
    divergence and (with ``terminate_on_collision``, the only other way to terminate) collision."""
    if not terminated:
        return END_NONE
    if nonfinite:
        return END_NONFINITE
    return END_DIVERGED if diverged else END_COLLISION


@njit_unit
def info_copy(P, S, O, b: int) -> None:
    """Every per-agent info field of copy b into its packed rows O.info[b] (N, N_COLUMNS)."""
    cx = S.cur_mean[b, 0] + S.cur_w[b, 0] if P.has_current else 0.0
    cy = S.cur_mean[b, 1] + S.cur_w[b, 1] if P.has_current else 0.0
    info_rows(S.x[b], S.tau[b], S.action[b], P.offsets, O.ref[b], S.theta[b], S.theta_dot[b], S.theta_ddot[b],
              S.xi[b], S.n_heard[b], S.cons[b], S.dm[b],
              (O.pos_error[b], O.heading_error[b], O.formation_error[b], O.min_distance[b], O.collision[b]),
              O.terms[b], (S.t[b], S.theta0[b], S.theta0_dot[b]), (cx, cy),
              end_reason_of(O.terminated[b], O.nonfinite[b], O.diverged[b]), O.info[b])


_FIELDS = {p: tuple(f for f in INFO_FIELDS if p or not f.privileged) for p in (False, True)}


def _fields(privileged: bool) -> tuple[InfoField, ...]:
    """The info fields handed out (the privileged ones only with ``privileged_info``), built once."""
    return _FIELDS[bool(privileged)]


def batched_infos(info: np.ndarray, messages: np.ndarray, privileged: bool, copy: bool = True,
                  typed: dict[str, np.ndarray] | None = None) -> dict:
    """The vector env's infos from the packed rows (B, N, N_COLUMNS) and messages (B, N, N, 10): (B, N, ...)
    arrays per field (``t`` and ``truth_current`` per copy: (B,) and (B, 2)); fresh arrays, or with
    ``copy=False`` views of ``info``/``messages`` where the type allows. ``typed``: arrays of the right
    type that the caller already holds for some fields, taken as they are instead of their columns."""
    rows = info.copy() if copy else info
    out: dict[str, np.ndarray] = {}
    for f in _fields(privileged):
        if not f.width:
            out[f.name] = messages.copy() if copy else messages
            continue
        if typed is not None and f.name in typed:
            out[f.name] = typed[f.name]
            continue
        cols = rows[..., COLUMNS[f.name]]
        value = cols[..., 0] if f.width == 1 else cols
        out[f.name] = value if f.kind is float else value.astype(f.kind)
    out["t"] = out["t"][:, 0]
    if privileged:
        out["truth_current"] = out["truth_current"][:, 0]
    return out


class _Plan(NamedTuple):
    """How an agent's dict is built from its packed row (:class:`_PendingAgentInfo`)."""

    names: tuple[str, ...]  # the scalar fields, in schema order ...
    columns: Callable[[list], tuple]  # ... and their values from the row's list
    typed: tuple[tuple[str, type], ...]  # the scalar fields handed out as int or bool
    vectors: tuple[tuple[str, slice], ...]  # the (3,)/(2,) fields


def _plan(privileged: bool) -> _Plan:
    fields = _fields(privileged)
    scalars = [f for f in fields if f.width == 1]
    return _Plan(
        tuple(f.name for f in scalars),
        operator.itemgetter(*(COLUMNS[f.name].start for f in scalars)),
        tuple((f.name, f.kind) for f in scalars if f.kind is not float),
        tuple((f.name, COLUMNS[f.name]) for f in fields if f.width > 1),
    )


_PLANS = {p: _plan(p) for p in (False, True)}


class AgentInfo(dict):
    """One agent's infos: a ``dict`` (this subclass only adds the slot that :class:`_PendingAgentInfo` uses)."""

    __slots__ = ("_source",)

    def __reduce__(self) -> tuple:
        return AgentInfo, (dict(self),)


class _PendingAgentInfo(AgentInfo):
    """An agent's infos before their first use: built from the step's snapshot of the packed rows at the first
    call of any dict method (reading, writing, ``len``, iteration, comparison, ``repr``, pickling, copying),
    which then turns the object into a plain :class:`AgentInfo`. A step whose infos nobody reads builds none.

    Until then its storage holds the first field only (``theta``; the fill keeps its place): C code that reads
    a dict's storage without calling a method sees that much. The stdlib's does so only to test for an empty
    dict (``json``), hence the one field; orjson and pybind11 read it all.
    """

    __slots__ = ()

    def _fill(self) -> None:
        """Agent i's fields from the snapshot's rows (N, N_COLUMNS) and messages (N, N, 10): scalars as Python
        floats, ints and bools, vectors (3,)/(2,) and ``messages`` (N, 10) as views of the snapshot."""
        rows, messages, i, privileged = self._source
        plan = _PLANS[privileged]
        row = rows[i]
        values = row.tolist()
        self.__class__ = AgentInfo  # from here on its own methods are dict's
        self.update(zip(plan.names, plan.columns(values), strict=True))  # the first field keeps its place
        for name, kind in plan.typed:
            self[name] = kind(self[name])
        for name, sl in plan.vectors:
            self[name] = row[sl]
        self["messages"] = messages[i]
        self._source = None

    def __eq__(self, other: object) -> bool:
        self._fill()
        if isinstance(other, _PendingAgentInfo):  # dict.__eq__ reads its storage, which holds one field so far
            other._fill()
        return dict.__eq__(self, other)

    def __ne__(self, other: object) -> bool:
        eq = self.__eq__(other)
        return eq if eq is NotImplemented else not eq

    __hash__ = None  # type: ignore[assignment]

    def __reduce__(self) -> tuple:
        self._fill()
        return self.__reduce__()  # AgentInfo's, now


def _filled(name: str) -> Any:
    method = getattr(dict, name)

    def call(self: _PendingAgentInfo, *args: Any, **kwargs: Any) -> Any:
        self._fill()
        return method(self, *args, **kwargs)

    call.__name__ = call.__qualname__ = name
    call.__doc__ = method.__doc__
    return call


for _name in ("__getitem__", "__setitem__", "__delitem__", "__contains__", "__iter__", "__reversed__", "__len__",
              "__repr__", "__or__", "__ror__", "__ior__", "__sizeof__", "keys", "values", "items", "get", "copy",
              "pop", "popitem", "setdefault", "update", "clear"):
    setattr(_PendingAgentInfo, _name, _filled(_name))


_FIRST = _PLANS[False].names[0]  # the field an unused agent's dict already holds (the same with privileged info)
_FIRST_COLUMN = COLUMNS[_FIRST].start
assert _PLANS[True].names[0] == _FIRST
_set = dict.__setitem__


def agent_infos(info: np.ndarray, messages: np.ndarray, agents: list[str], privileged: bool) -> dict[str, dict]:
    """PettingZoo per-agent infos of one copy from its packed rows (N, N_COLUMNS) and messages (N, N, 10).

    Each value is an :class:`AgentInfo` (a ``dict``) of scalars (Python floats, ints and bools), fresh (3,)/(2,)
    arrays and ``messages`` (N, 10). The rows are copied now; each agent's dict is built from that copy when it
    is first used (:class:`_PendingAgentInfo`), so that a step pays for no infos that nobody reads.
    """
    rows, msgs = info.copy(), messages.copy()
    firsts = rows[:, _FIRST_COLUMN].tolist()
    infos: dict[str, dict[str, Any]] = {}
    i = 0  # counted by hand: on Python 3.11 the cheapest form of this loop (enumerate or a zip cost more)
    for agent in agents:
        infos[agent] = d = _PendingAgentInfo()
        d._source = (rows, msgs, i, privileged)
        _set(d, _FIRST, firsts[i])  # never empty: C code such as json's takes an empty dict's size as is
        i += 1
    return infos


def copy_infos(batched: dict[str, Any], agents: list[str], b: int) -> dict[str, dict[str, Any]]:
    """PettingZoo per-agent infos of copy ``b`` from the vector env's infos (or its ``final_info``)."""
    infos: dict[str, dict[str, Any]] = {a: {} for a in agents}
    for f in INFO_FIELDS:
        if f.name not in batched:
            continue
        value = np.asarray(batched[f.name])[b]
        if f.name in ("t", "truth_current"):  # per copy
            shared = float(value) if f.name == "t" else value.copy()
            for d in infos.values():
                d[f.name] = shared
        elif f.width == 1:
            for d, v in zip(infos.values(), value.tolist(), strict=True):
                d[f.name] = f.kind(v)
        else:
            for d, v in zip(infos.values(), value.copy(), strict=True):
                d[f.name] = v
    return infos
