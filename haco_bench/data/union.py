"""Several datasets read as one, for training on a mix (e.g. expert demonstrations plus
the takeover episodes of ``haco-bench collect --takeover``)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from haco_bench.data.reader import Dataset
from haco_bench.errors import CorruptDataset


class DatasetUnion:
    """The episodes of ``datasets`` in order, with what a training loop reads of a
    `Dataset`: ``len`` (frames), ``num_episodes``, ``episode(k)``, ``features`` (those every
    dataset holds, with the same dtype and shape), ``tasks`` (in first-seen order) and
    ``root`` (the roots joined, for messages). An episode keeps the features of its own
    dataset, so one that only some datasets record (``action.executed``) is still there."""

    def __init__(self, datasets: Sequence[Dataset]) -> None:
        if not datasets:
            raise ValueError("DatasetUnion needs at least one dataset")
        self.datasets = list(datasets)
        first = self.datasets[0]
        self.features: dict[str, dict[str, Any]] = {}
        for key, ft in first.features.items():
            have = [d.features.get(key) for d in self.datasets]
            if any(h is None for h in have):
                continue
            for d, h in zip(self.datasets, have, strict=True):
                if h["dtype"] != ft["dtype"] or list(h["shape"]) != list(ft["shape"]):
                    raise CorruptDataset(
                        f"datasets {first.root} and {d.root} disagree on {key!r}: "
                        f"{ft['dtype']} {list(ft['shape'])} against {h['dtype']} {list(h['shape'])}"
                    )
            self.features[key] = ft
        self.tasks = list(dict.fromkeys(t for d in self.datasets for t in d.tasks))
        self._index = [(d, k) for d in self.datasets for k in range(d.num_episodes)]
        self.root = " + ".join(str(d.root) for d in self.datasets)

    def __len__(self) -> int:
        return sum(len(d) for d in self.datasets)

    @property
    def num_episodes(self) -> int:
        return len(self._index)

    def __repr__(self) -> str:
        return f"DatasetUnion({self.root!r}, episodes={self.num_episodes}, frames={len(self)})"

    def episode(self, k: int) -> dict[str, Any]:
        """Episode ``k`` of the union: its dataset's ``episode``."""
        if not 0 <= k < self.num_episodes:
            raise IndexError(
                f"episode {k} out of range: the union has {self.num_episodes} episodes"
            )
        d, j = self._index[k]
        return d.episode(j)
