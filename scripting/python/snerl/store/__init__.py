"""``snerl.store``: the dataset store (format v1, docs/datasets.md) in pure Python.

:class:`DatasetWriter` writes per-episode safetensors shards and meta.json atomically;
:class:`Dataset` reads them; :func:`validate` checks a directory completely.
"""

from snerl.store.dataset import Dataset, DatasetError, DatasetWriter, read_meta
from snerl.store.format import FORMAT, FORMAT_VERSION, TENSORS, shard_name
from snerl.store.validate import Issue, format_issues, validate

__all__ = ["Dataset", "DatasetError", "DatasetWriter", "read_meta", "validate", "Issue",
           "format_issues", "FORMAT", "FORMAT_VERSION", "TENSORS", "shard_name"]
