"""The exceptions snerl raises for bad input.

Every refusal of bad input (a dataset, a checkpoint, a config, a plugin, a calibration file)
is an :class:`InputError` (a ``ValueError``) whose message is one line naming the file, the
field and the expected value. The engine raises them (they are defined in ``snerl._snerl``,
so Rust and Python refusals are the same classes); the ``snerl`` command line prints them as
that line and exits with status 2 (``--debug`` shows the traceback).

- :class:`DatasetError`: a dataset does not follow the format (docs/datasets.md).
- :class:`PluginError`: a plugin is missing, failed to load or reported an error.
"""

from snerl._snerl import DatasetError, InputError, PluginError

__all__ = ["InputError", "DatasetError", "PluginError", "refuse"]


def refuse(path, field: str, expected: str, error=InputError) -> InputError:
    """An :class:`InputError` (or ``error``) saying ``{path}: {field}: {expected}``."""
    return error(f"{path}: {field}: {expected}")
