"""BenchMARL task family ``auv_formation`` on the native batched env (:mod:`auv_formation_env.torchrl`).

Python API::

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment
    from benchmarl.models.mlp import MlpConfig
    from auv_formation_env.benchmarl import AUVFormationTask, experiment_config

    task = AUVFormationTask.DEFAULT.get_from_yaml()          # conf/task/auv_formation/default.yaml
    experiment = Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
                            model_config=MlpConfig.get_from_yaml(), critic_model_config=MlpConfig.get_from_yaml(),
                            seed=0, config=experiment_config(max_n_frames=60_000), callbacks=callbacks())
    experiment.run()

Hydra (BenchMARL's own config tree plus this package's task YAMLs)::

    python -m auv_formation_env.benchmarl algorithm=mappo task=auv_formation/default experiment.loggers=[csv]

Tasks: ``default`` (the default RL scenario), ``currents_lossy`` (the ladder's mid rung: a Gauss-Markov current
and a lossy acoustic channel) and the nine leaderboard scenarios by name (``fleet_wedge_10``, ...), each with
the leaderboard's horizon as ``max_cycles``. The generalist mixture (``agents.mixture``) is not a task: it
redraws the fleet size and the whole configuration every episode, and a BenchMARL task has one fixed group of
fixed specs.

Evaluation renders copy 0 (``render_mode="rgb_array"``, the default here). BenchMARL's CSV logger writes its
videos through ``torchvision.io.write_video``, which torchvision 0.28 no longer ships (and the PyPI build of
torchvision does not load beside the CPU torch pin); :class:`CsvVideo`, in :func:`callbacks`, writes them as
MP4 through imageio-ffmpeg instead (GIF through Pillow without it).
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from benchmarl.environments.common import Task, TaskClass
from benchmarl.experiment import ExperimentConfig
from benchmarl.experiment.callback import Callback
from benchmarl.utils import _read_yaml_config
from tensordict import TensorDictBase
from torchrl.data import Composite
from torchrl.envs import EnvBase

from ..config import make_config
from ..torchrl import AUVFormationTorchRLEnv

__all__ = ["CONF_DIR", "ENV_NAME", "AUVFormationClass", "AUVFormationTask", "CsvVideo", "callbacks",
           "experiment_config", "register"]

ENV_NAME = "auv_formation"
CONF_DIR = Path(__file__).resolve().parent / "conf"


class AUVFormationClass(TaskClass):
    """BenchMARL's task logic on :class:`AUVFormationTorchRLEnv` (``config``: ``auv_formation_v0`` keywords)."""

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Callable[[], EnvBase]:
        config = {"render_mode": "rgb_array", **copy.deepcopy(dict(self.config))}
        make_config(**config)  # a bad keyword fails here, naming the field, not inside a worker
        return lambda: AUVFormationTorchRLEnv(num_envs=num_envs, device=device, seed=seed, state=True, **config)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env: EnvBase) -> bool:
        return getattr(env, "render_mode", None) == "rgb_array"

    def max_steps(self, env: EnvBase) -> int:
        return int(env.config.max_cycles)

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return env.group_map

    def observation_spec(self, env: EnvBase) -> Composite:
        spec = env.full_observation_spec_unbatched.clone()
        del spec["state"]
        for group in self.group_map(env):
            if "info" in spec[group].keys():
                del spec[(group, "info")]
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        spec = env.full_observation_spec_unbatched.clone()
        groups = [g for g in self.group_map(env) if "info" in spec[g].keys()]
        if not groups:
            return None
        return Composite({g: Composite({"info": spec[g, "info"]}, shape=spec[g].shape) for g in groups})

    def state_spec(self, env: EnvBase) -> Composite | None:
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    @staticmethod
    def env_name() -> str:
        return ENV_NAME

    @staticmethod
    def log_info(batch: TensorDictBase) -> dict[str, float]:
        return {}


class AUVFormationTask(Task):
    """The ``auv_formation`` tasks (YAMLs in ``auv_formation_env/benchmarl/conf/task/auv_formation``)."""

    DEFAULT = None
    CURRENTS_LOSSY = None
    PAPER_CIRCLE = None
    PAPER_SINUSOID = None
    PAYLOAD_STEP = None
    CURRENT_CONSTANT = None
    CURRENT_TURBULENT = None
    LOSSY_ACOUSTICS = None
    SPARSE_RANGE_LIMITED = None
    FLEET_WEDGE_10 = None
    UNDERACTUATED = None

    @staticmethod
    def associated_class() -> type[TaskClass]:
        return AUVFormationClass

    def get_from_yaml(self, path: str | None = None) -> TaskClass:
        """The task with its config from this package's YAML (or ``path``)."""
        file = CONF_DIR / "task" / ENV_NAME / f"{self.name.lower()}.yaml" if path is None else Path(path)
        return self.get_task(config=_read_yaml_config(str(file)))


def register() -> None:
    """Add the tasks to BenchMARL's registry (``task=auv_formation/<name>`` in its hydra configs)."""
    from benchmarl.environments import task_config_registry

    for task in AUVFormationTask:
        task_config_registry[f"{ENV_NAME}/{task.name.lower()}"] = task


def experiment_config(**overrides: Any) -> ExperimentConfig:
    """BenchMARL's yaml ``ExperimentConfig`` on CPU with the CSV logger only (no wandb), and ``overrides``."""
    base = dict(sampling_device="cpu", train_device="cpu", buffer_device="cpu", loggers=["csv"])
    return dataclasses.replace(ExperimentConfig.get_from_yaml(), **{**base, **overrides})


def write_video(path: Path, frames: np.ndarray, fps: float) -> Path:
    """Write (T, H, W, 3) uint8 frames as MP4 (imageio-ffmpeg) or, without ffmpeg, as GIF; returns the path."""
    from ..video import _GifWriter, _Mp4Writer

    try:
        import imageio_ffmpeg  # noqa: F401

        path, writer = path.with_suffix(".mp4"), _Mp4Writer
    except ImportError:
        path, writer = path.with_suffix(".gif"), _GifWriter
    out = writer(path, fps)
    try:
        for frame in frames:
            out.append(np.ascontiguousarray(frame))
    finally:
        out.close()
    return path


class CsvVideo(Callback):
    """Writes the evaluation videos of BenchMARL's CSV loggers with :func:`write_video` (no torchvision)."""

    def on_setup(self) -> None:
        from torchrl.record.loggers.csv import CSVLogger

        for logger in self.experiment.logger.loggers:
            if isinstance(logger, CSVLogger):
                logger.experiment.add_video = _csv_add_video(logger.experiment)


def _csv_add_video(csv_experiment: Any) -> Callable[..., None]:
    def add_video(tag: str, vid_tensor: Any, global_step: int | None = None, **kwargs: Any) -> None:
        step = global_step
        if step is None:  # the CSV logger's own numbering
            step = csv_experiment.videos_counter[tag]
            csv_experiment.videos_counter[tag] += 1
        video = vid_tensor.detach().cpu().numpy()
        frames = video.reshape(-1, *video.shape[-3:]).transpose(0, 2, 3, 1)  # (T, H, W, C)
        frames = np.broadcast_to(frames, (*frames.shape[:3], 3)).astype(np.uint8)
        folder = Path(csv_experiment.log_dir) / "videos"
        folder.mkdir(parents=True, exist_ok=True)
        write_video(folder / f"{tag.replace('/', '_')}_{step}", frames, float(kwargs.get("fps", 20)))

    return add_video


def callbacks() -> list[Callback]:
    """The callbacks every auv_formation experiment should get (the CSV video writer)."""
    return [CsvVideo()]
