"""LeRobot-v3-compatible datasets of HACo recordings (DESIGN §7): features, writer, reader.

``build_features(env.observation_space)`` gives the feature dict, ``DatasetWriter`` appends
episodes atomically (resumable, checksummed), ``load_dataset`` validates and reads them
back, ``repair_dataset`` rebuilds the meta from the data files that validate; anything
missing or inconsistent raises :class:`~haco_bench.errors.CorruptDataset` in one line.
"""

from haco_bench.data.features import (
    DEFAULT_FEATURES,
    build_features,
    feature_key,
    recorded_observation,
    step_frame,
)
from haco_bench.data.layout import content_hash
from haco_bench.data.reader import Dataset, load_dataset
from haco_bench.data.repair import Repaired, repair_dataset
from haco_bench.data.stats import STAT_NAMES
from haco_bench.data.union import DatasetUnion
from haco_bench.data.writer import DatasetWriter
from haco_bench.errors import CorruptDataset

__all__ = [
    "DEFAULT_FEATURES",
    "STAT_NAMES",
    "CorruptDataset",
    "Dataset",
    "DatasetUnion",
    "DatasetWriter",
    "Repaired",
    "build_features",
    "content_hash",
    "feature_key",
    "load_dataset",
    "recorded_observation",
    "repair_dataset",
    "step_frame",
]
