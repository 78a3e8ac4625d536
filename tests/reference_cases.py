"""Reference trajectories of the physics: the configurations, how they are driven and what is recorded.

``python -m tests.reference_cases --write`` records them into ``tests/data/reference_trajectories.npz``
(done once, from the NumPy core of version 0.1.0, before the compiled core replaced it);
``tests/test_reference_trajectories.py`` replays the stored actions open-loop through the current env and
requires the recorded quantities to agree to 1e-9 (float32 observations to their rounding).

Actions come from the PD baseline in closed loop, plus seeded noise to excite every mode, rounded to
float32 so the stored actions are exactly the applied ones. Every ``EVERY``-th step is kept, with the
per-agent cumulative reward up to it (a sum over all steps, so no step goes unchecked).
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

DATA = pathlib.Path(__file__).parent / "data" / "reference_trajectories.npz"
N_STEPS = 2000
EVERY = 20
NOISE = 0.15

#: name -> env keywords; together: N = 1/3/5/10, every path, lossy and perfect comms, Gauss-Markov and
#: constant current, payload events and random payloads, thrust_yaw, both paper presets, ring/chain graphs,
#: partial leader access, the theta range rule, substeps, no actuator limits.
CASES: dict[str, dict] = {
    "default": {},
    "n1_line_perfect": {"n_agents": 1, "path": "line", "line_heading": 0.3, "comms": "perfect"},
    "n10_sinusoid_lossy": {
        "n_agents": 10, "path": "sinusoid", "packet_loss": 0.3, "packet_loss_model": "distance",
        "comm_range": 400.0, "formation": "line_abreast", "formation_spacing": 12.0,
        "terminate_on_collision": False,
    },
    "lemniscate_gauss_markov": {
        "path": "lemniscate", "current": "gauss_markov", "current_speed": 0.3, "current_sigma": 0.1,
        "current_tau": 50.0, "terminate_on_collision": False,
    },
    "sinusoid_sin_payload": {
        "path": "sinusoid_sin", "payload_events": ((100.0, 0, 40.0), (300.0, 2, -30.0)),
        "payload_random_mass": 60.0, "vehicle_gyration": 0.8,
    },
    "thrust_yaw_constant_current": {
        "action_mode": "thrust_yaw", "current": "constant", "current_speed": 0.25, "current_direction": 1.0,
        "formation": "column",
    },
    "paper_circle": {"scenario": "paper_circle"},
    "paper_sinusoid": {"scenario": "paper_sinusoid"},
    "n10_ring_first_theta_rule": {
        "n_agents": 10, "comm_graph": "ring", "leader_access": "first", "theta_init": "zero",
        "comm_range_rule": "theta", "consensus_range": 40.0, "formation": "circle", "formation_spacing": 10.0,
        "terminate_on_collision": False,
    },
    "chain_slow_acoustic": {
        "comm_graph": "chain", "comm_stagger": False, "comm_period": 2.0, "modem_latency": 0.5,
        "message_timeout": 6.0, "sound_speed": 1450.0,
    },
    "n5_line_diamond_unlimited": {
        "n_agents": 5, "path": "line", "line_heading": -0.7, "formation": "diamond", "actuator_limits": False,
        "substeps": 2, "terminate_on_collision": False,
    },
    "dt1_circle_no_collision_end": {
        "dt": 1.0, "substeps": 2, "terminate_on_collision": False, "n_neighbors": 1, "safety_radius": 4.0,
        "reward_weights": {"tracking": 2.0, "effort": 0.2},
    },
    "n3_lemniscate_perfect_gm": {
        "path": "lemniscate", "comms": "perfect", "current": "gauss_markov", "current_direction": 2.0,
        "formation": "line_abreast",
    },
}

SEEDS = {name: 1000 + k for k, name in enumerate(CASES)}

#: per-agent info fields recorded (documented infos keys at version 0.1.0)
AGENT_FIELDS = (
    "eta", "nu", "eta_d", "eta_d_dot", "eta_d_ddot", "theta", "theta_dot", "theta_ddot", "tau", "action",
    "pos_error", "heading_error", "formation_error", "consensus_error", "n_heard", "min_distance",
)
TRUTH_FIELDS = ("payload_mass", "current", "theta_leader")


def env_kwargs(case: str) -> dict:
    """Env keywords of a case (``vehicle_gyration`` becomes a VehicleParams), horizon N_STEPS."""
    from auv_formation_env import VehicleParams

    kw = dict(CASES[case])
    gyration = kw.pop("vehicle_gyration", None)
    if gyration is not None:
        kw["vehicle"] = VehicleParams(payload_gyration_radius=gyration)
    kw["max_cycles"] = N_STEPS
    return kw


# Table-6 rigid-body + added mass (kg, kg, kg m^2) and surge drag (kg/m) of the default vehicle
M11, M22, M33, XUU = 2234.5 + 141.9, 2234.5 + 1715.4, 2234.5 * (4.215 / 4) ** 2 + 1349.0, 35.4


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * a))


def feedback(infos: dict, agents: list[str], cfg, case: str, step: int) -> np.ndarray:
    """Normalised actions (N, A): guidance + PD with feed-forward (as baselines' "pd"), plus seeded noise.

    Continuous in the state (no quantisation), so round-off differences stay round-off.
    """
    eta = np.stack([np.asarray(infos[a]["eta"], float) for a in agents])
    nu = np.stack([np.asarray(infos[a]["nu"], float) for a in agents])
    eta_d = np.stack([np.asarray(infos[a]["eta_d"], float) for a in agents])
    vd = np.stack([np.asarray(infos[a]["eta_d_dot"], float) for a in agents])
    ad = np.stack([np.asarray(infos[a]["eta_d_ddot"], float) for a in agents])
    e = eta[:, :2] - eta_d[:, :2]
    v_cmd = vd[:, :2] - 0.8 * e / np.sqrt(np.sum(e * e, axis=1) + 64.0)[:, None]
    psi, u, v, r = eta[:, 2], nu[:, 0], nu[:, 1], nu[:, 2]
    c, s = np.cos(psi), np.sin(psi)
    psi_cmd = np.arctan2(v_cmd[:, 1], v_cmd[:, 0]) - np.arctan2(v, np.maximum(u, 0.1))
    r_cmd = np.clip(vd[:, 2] - 0.4 * _wrap(psi - psi_cmd), -0.3, 0.3)
    tau = np.empty((len(agents), 3))
    tau[:, 0] = M11 * (ad[:, 0] * c + ad[:, 1] * s - 0.3 * (u - (v_cmd[:, 0] * c + v_cmd[:, 1] * s))) + XUU * u * abs(u)
    tau[:, 1] = M22 * (-0.3 * (v - (-v_cmd[:, 0] * s + v_cmd[:, 1] * c)))
    tau[:, 2] = M33 * (ad[:, 2] - 0.6 * (r - r_cmd))
    noise = np.random.default_rng([SEEDS[case], step]).standard_normal(tau.shape)
    tau += NOISE * np.array([250.0, 250.0, 500.0]) * noise
    pos, neg = cfg.tau_scale()
    a = tau / np.where(tau >= 0.0, pos, neg)
    return a if cfg.action_dim == 3 else a[:, [0, 2]]


def record(case: str) -> dict[str, np.ndarray]:
    """Run one case with the PD baseline plus noise; return the arrays to store (keys ``case/field``)."""
    from auv_formation_env import auv_formation_v0

    env = auv_formation_v0.parallel_env(**env_kwargs(case), **privileged_kwargs())
    obs, infos = env.reset(seed=SEEDS[case])
    agents = env.possible_agents
    actions, rewards, kept = [], [], [row(obs, infos, agents)]
    while env.agents:
        step = len(actions)
        a = feedback(infos, agents, env.config, case, step)
        obs, rew, _, _, infos = env.step({ag: a[i] for i, ag in enumerate(agents)})
        actions.append(a)
        rewards.append([rew[ag] for ag in agents])
        if (step + 1) % EVERY == 0 or not env.agents:
            kept.append(row(obs, infos, agents))
    steps = len(actions)
    kept_steps = [0] + [k for k in range(1, steps + 1) if k % EVERY == 0 or k == steps]
    cum_reward = np.concatenate([np.zeros((1, len(agents))), np.cumsum(rewards, axis=0)])
    out = {"n_steps": np.array(steps), "cum_reward": cum_reward[kept_steps], "kept_steps": np.array(kept_steps)}
    for key in kept[0]:
        out[key] = np.stack([row[key] for row in kept])
    return {f"{case}/{k}": v for k, v in out.items()}


def row(obs: dict, infos: dict, agents: list[str]) -> dict[str, np.ndarray]:
    row = {"obs": np.stack([obs[a] for a in agents])}
    for f in AGENT_FIELDS:
        row[f] = np.stack([np.asarray(infos[a][f], dtype=float) for a in agents])
    truth = [truth_of(infos[a]) for a in agents]
    row["payload_mass"] = np.array([t["payload_mass"] for t in truth])
    row["current"] = np.asarray(truth[0]["current"], dtype=float)
    row["theta_leader"] = np.array(truth[0]["theta_leader"])
    return row


def privileged_kwargs() -> dict:
    """Env keywords that put the privileged truth into the infos (0.1.0 always had them: none then)."""
    from auv_formation_env import config

    return {"privileged_info": True} if "privileged_info" in config.EnvConfig.__dataclass_fields__ else {}


def truth_of(info: dict) -> dict:
    """The privileged truth of one agent's info, whichever layout the env uses."""
    if "truth" in info:
        return info["truth"]
    return {k: info[f"truth_{k}"] for k in TRUTH_FIELDS}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--write", action="store_true", help=f"record every case into {DATA}")
    args = parser.parse_args()
    if not args.write:
        parser.error("pass --write to (re)record the reference; this overwrites the stored physics reference")
    arrays: dict[str, np.ndarray] = {}
    for case in CASES:
        arrays.update(record(case))
        n = int(arrays[f"{case}/n_steps"])
        err = np.round(arrays[f"{case}/pos_error"][-1], 2)
        print(f"{case}: {n} steps, final |e| = {err}, min distance {arrays[f'{case}/min_distance'].min():.2f} m")
    DATA.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(DATA, **arrays)
    print(f"wrote {DATA} ({DATA.stat().st_size / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
