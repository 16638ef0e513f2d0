"""Demo datasets: on-disk format (dataset), collection through the world's env (collect), and data
mixtures with the robot-unseen guard (mixtures). Feature caches and window sampling live beside them."""

from otter_exp.data.dataset import (
    FORMAT_VERSION,
    DatasetError,
    DatasetMismatchError,
    DatasetWriter,
    DemoDataset,
    IncompleteDatasetError,
)

__all__ = [
    "FORMAT_VERSION",
    "DatasetError",
    "DatasetMismatchError",
    "DatasetWriter",
    "DemoDataset",
    "IncompleteDatasetError",
]
