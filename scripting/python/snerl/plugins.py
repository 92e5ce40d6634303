"""Components by name: dynamic plugins and declarative field heads.

``register_head(...)`` declares a field head from data (no Rust needed); ``registry()``
returns a :class:`snerl._snerl.Registry` with the built-ins, every plugin library found on
``SNERL_PLUGIN_PATH`` and in :func:`plugin_dirs`, and the declared heads. See docs/plugins.md.

Declared heads live in this process (a module-level table): declare them before building a
model. The Rust model bindings read them through :func:`declared_head_specs`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

from snerl.errors import InputError

LOSSES = ("mse", "l1", "cross-entropy")
ACTIVATIONS = ("relu", "tanh", "sigmoid", "softplus", "none")

_declared: dict[str, dict] = {}


def plugin_dirs() -> list[Path]:
    """Plugin directories beside the package (after ``SNERL_PLUGIN_PATH``, which the
    registry reads itself): ``snerl/plugin_libs/``, where scripting/setup.sh installs
    SNeRL's plugins."""
    return [Path(__file__).resolve().parent / "plugin_libs"]


def register_head(
    name: str,
    *,
    output_dim: int,
    hidden: Sequence[int] = (),
    activation: str = "relu",
    output_activation: str = "none",
    loss: str = "mse",
    weight: float = 1.0,
    target_key: str | None = None,
    view_dependent: bool = False,
    detach_weights: bool = True,
    input_dim: int = 256,
    replace: bool = False,
) -> dict:
    """Declares a field head: an MLP ``input_dim (+3 if view_dependent) -> hidden... ->
    output_dim`` on the trunk feature, composited along rays, with ``loss`` (``mse``, ``l1``
    or ``cross-entropy`` on class ids) against the ray batch's ``target_key`` (default: the
    name), scaled by ``weight``. Returns the spec; raises ``ValueError`` naming a bad field.
    ``replace=True`` overwrites an earlier declaration of the same name."""
    if loss not in LOSSES:
        raise InputError(f"register_head({name!r}): loss must be one of {LOSSES}, got {loss!r}")
    for field, value in (("activation", activation), ("output_activation", output_activation)):
        if value not in ACTIVATIONS:
            raise InputError(f"register_head({name!r}): {field} must be one of {ACTIVATIONS}, got {value!r}")
    if name in _declared and not replace:
        raise InputError(f"register_head: a head {name!r} is already declared (pass replace=True to overwrite)")
    spec = {
        "name": name,
        "input_dim": int(input_dim),
        "hidden": [int(h) for h in hidden],
        "activation": activation,
        "output_dim": int(output_dim),
        "output_activation": output_activation,
        "loss": loss,
        "weight": float(weight),
        "target_key": target_key,
        "view_dependent": bool(view_dependent),
        "detach_weights": bool(detach_weights),
    }
    # Validate with the engine now (sizes, classes, ...) rather than when a model is built.
    from snerl import _snerl

    _snerl.Registry().register_head(json.dumps(spec))
    _declared[name] = spec
    return dict(spec)


def unregister_head(name: str) -> None:
    """Forgets a declared head (no error if it was not declared)."""
    _declared.pop(name, None)


def declared_head_specs() -> list[str]:
    """The declared heads' specs as JSON texts (what the Rust registry takes)."""
    return [json.dumps(s) for s in _declared.values()]


def registry(load_plugins: bool = True, extra_dirs: Sequence[str | Path] = ()):
    """A registry with built-ins, plugins (unless ``load_plugins`` is false) and declared
    heads. Returns ``(registry, failures)`` with ``failures = [(path, message)]`` for
    plugin libraries that could not be loaded."""
    from snerl import _snerl

    reg = _snerl.Registry()
    failures = []
    if load_plugins:
        dirs = [str(d) for d in [*extra_dirs, *plugin_dirs()]]
        failures = reg.load_plugins(dirs)
    for spec in declared_head_specs():
        reg.register_head(spec)
    return reg, failures
