"""Readers and writers: dataset folders, TUM trajectories, CSV tables, images."""

from .dataset import Dataset, DatasetWriter
from .tum import read_tum, write_tum

__all__ = ["Dataset", "DatasetWriter", "read_tum", "write_tum"]
