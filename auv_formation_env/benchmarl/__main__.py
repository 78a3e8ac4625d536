"""``python -m auv_formation_env.benchmarl algorithm=mappo task=auv_formation/default [overrides]``: BenchMARL's
hydra entry point (``benchmarl/run.py``) with the ``auv_formation`` tasks registered, this package's task YAMLs on
hydra's search path and the callbacks of :func:`auv_formation_env.benchmarl.callbacks` (CSV videos).

Every BenchMARL override works as with ``python benchmarl/run.py``, e.g. ``experiment.max_n_frames=60000
experiment.loggers=[csv] experiment.sampling_device=cpu experiment.train_device=cpu``. Tasks of other
environments (``task=vmas/navigation``) run too.
"""

from __future__ import annotations

import sys
from pathlib import Path

import benchmarl
import hydra
from benchmarl.hydra_config import load_experiment_from_hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from . import CONF_DIR, callbacks, register

BENCHMARL_CONF = str(Path(benchmarl.__file__).resolve().parent / "conf")


@hydra.main(version_base=None, config_path=BENCHMARL_CONF, config_name="config")
def run(cfg: DictConfig) -> None:
    """Build the experiment from the composed config (as ``benchmarl.run``) and run it."""
    choices = HydraConfig.get().runtime.choices
    task_name = choices.task
    print(f"Algorithm: {choices.algorithm}, Task: {task_name}")
    experiment = load_experiment_from_hydra(cfg, task_name=task_name, callbacks=callbacks())
    experiment.run()


def search_path_override() -> str:
    return f"hydra.searchpath=[file://{CONF_DIR}]"


def main(argv: list[str] | None = None) -> None:
    register()
    args = list(sys.argv[1:] if argv is None else argv)
    if not any(a.startswith("hydra.searchpath") for a in args):
        args.append(search_path_override())
    sys.argv = [sys.argv[0], *args]
    run()


if __name__ == "__main__":
    main()
