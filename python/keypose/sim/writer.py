"""Writing scripted demonstrations as a robomimic HDF5 file (docs/demos.md).

The file is written under a temporary name in the destination's directory and renamed into place
only when complete, so a crash or an interruption never leaves a half-written dataset behind and
never touches an existing file of that name until the new one is whole.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import h5py
import numpy as np

from ..errors import KeyposeError
from ..outputs import check_output_path, new_temporary, publish
from .groundtruth import EVENT_TYPES

if TYPE_CHECKING:  # the episode module needs the simulator; synthetic demos write without it
    from .episode import Episode


class DatasetWriter:
    """Append episodes as ``data/demo_0``, ``data/demo_1``, ...; :meth:`close` publishes the file.

    Use as a context manager: leaving the block with an exception deletes the temporary file.
    """

    def __init__(self, path: str | Path, env_args: dict, generator_info: dict | None = None):
        self.path = Path(path)
        directory = self.path.parent if str(self.path.parent) else Path(".")
        if not directory.is_dir():
            raise KeyposeError(f"{self.path}: directory {directory} does not exist")
        check_output_path(self.path)
        self._temp = new_temporary(self.path)
        self._file = h5py.File(self._temp, "w")
        self._data = self._file.create_group("data")
        self._data.attrs["env_args"] = json.dumps(env_args)
        self._info = dict(generator_info or {})
        self.names: list[str] = []
        self.total = 0
        self.closed = False

    def __enter__(self) -> "DatasetWriter":
        return self

    def __exit__(self, kind, value, traceback) -> None:
        if kind is not None:
            self.abort()
        elif not self.closed:
            self.close()

    def add(self, episode: "Episode") -> str:
        """Write one successful episode as the next demo; returns its name."""
        from .episode import phases_json

        if not episode.success or episode.actions is None:
            raise KeyposeError(f"attempt {episode.attempt}: only successful episodes are written")
        attrs = {
            f"gt_{event}": np.asarray(episode.events.get(event, []), dtype=np.int64)
            for event in EVENT_TYPES + ("missed_grasp",)
        }
        if "insertion_mode" in episode.info:
            attrs["insertion_mode"] = int(episode.info["insertion_mode"])
            attrs["insertion_mode_redrawn"] = bool(episode.info.get("insertion_mode_redrawn", False))
        attrs.update(
            retry=bool(episode.info.get("retry", False)),
            seed=int(episode.seed),
            attempt=int(episode.attempt),
            expert_phases=phases_json(episode.phases),
        )
        return self.add_demo(
            obs=episode.obs,
            next_obs=episode.next_obs,
            actions=episode.actions,
            actions_abs10=episode.actions_abs10,
            states=episode.states,
            rewards=episode.rewards,
            dones=episode.dones,
            model_file=episode.model_file,
            attrs=attrs,
        )

    def add_demo(
        self,
        *,
        obs: dict,
        actions: np.ndarray,
        states: np.ndarray,
        model_file: str,
        actions_abs10: np.ndarray | None = None,
        next_obs: dict | None = None,
        rewards: np.ndarray | None = None,
        dones: np.ndarray | None = None,
        attrs: dict | None = None,
    ) -> str:
        """Write the next demo from its arrays (robomimic layout); ``next_obs`` defaults to the
        observations shifted by one (the last repeated), rewards to 0, dones to the last step;
        ``actions_abs10`` is written when given."""
        n = len(actions)
        if next_obs is None:
            next_obs = {k: np.concatenate([v[1:], v[-1:]]) for k, v in obs.items()}
        if dones is None:
            dones = np.zeros(n, dtype=np.int64)
            dones[-1] = 1
        name = f"demo_{len(self.names)}"
        group = self._data.create_group(name)

        def put(key, value):  # no timestamps: the same demos give the same bytes
            group.create_dataset(key, data=value, track_times=False)

        for key, value in obs.items():
            put(f"obs/{key}", value)
            put(f"next_obs/{key}", next_obs[key])
        put("actions", actions)
        if actions_abs10 is not None:
            put("actions_abs10", actions_abs10)
        put("states", states)
        put("rewards", np.zeros(n) if rewards is None else rewards)
        put("dones", dones)
        group.attrs["num_samples"] = n
        group.attrs["model_file"] = model_file
        for key, value in (attrs or {}).items():
            group.attrs[key] = value
        self.names.append(name)
        self.total += n
        return name

    def close(
        self, valid_fraction: float = 0.1, split_seed: int = 0, info: dict | None = None, valid: list[str] | None = None
    ) -> Path:
        """Write ``total``, the train/valid masks (``valid`` names the validation demos, else a
        seeded draw of ``valid_fraction``) and the generator record, then publish."""
        if not self.names:
            self.abort()
            raise KeyposeError(f"{self.path}: no demos to write")
        self._data.attrs["total"] = int(self.total)
        self._info.update(info or {})
        self._data.attrs["keypose_generator"] = json.dumps(self._info, sort_keys=True)
        if valid is None:
            train, valid = split_names(self.names, valid_fraction, split_seed)
        else:
            train = [n for n in self.names if n not in set(valid)]
        mask = self._file.create_group("mask")
        for key, names in (("train", train), ("valid", valid)):
            mask.create_dataset(key, data=np.array([n.encode() for n in names], dtype="S"), track_times=False)
        self._file.close()
        publish(self._temp, self.path)
        self.closed = True
        return self.path

    def abort(self) -> None:
        """Drop the temporary file; the destination is left as it was."""
        if self.closed:
            return
        self.closed = True
        try:
            self._file.close()
        except Exception:  # already closed
            pass
        self._temp.unlink(missing_ok=True)


def split_names(names: list[str], valid_fraction: float, seed: int) -> tuple[list[str], list[str]]:
    """A reproducible train/valid split; at least one valid demo once there are ten demos."""
    if not 0.0 <= valid_fraction < 1.0:
        raise KeyposeError(f"valid fraction must be in [0, 1), got {valid_fraction}")
    count = int(round(len(names) * valid_fraction))
    order = np.random.default_rng(seed).permutation(len(names))
    chosen = set(order[:count].tolist())
    valid = [n for i, n in enumerate(names) if i in chosen]
    train = [n for i, n in enumerate(names) if i not in chosen]
    return train, valid
