"""The demonstration dataset: a zarr store of episodes (docs/dataset.md), its writer and checks."""

from v2f.dataset.store import DATA_ARRAYS, EPISODE_ARRAYS, DatasetError, DemoReader, DemoWriter, validate_store

__all__ = ["DATA_ARRAYS", "EPISODE_ARRAYS", "DatasetError", "DemoReader", "DemoWriter", "validate_store"]
