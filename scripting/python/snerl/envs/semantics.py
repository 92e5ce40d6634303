"""Semantic classes: every geom of a Meta-World model mapped to a named class.

A geom's class follows from its body's place in the kinematic tree (geom -> body -> root body):
the world body (floor) is ``background``, the table and its retaining wall ``table``, the
Sawyer's links ``arm`` and everything from ``right_hand`` down ``gripper``; each other root body
is a task object, named by the per-task table below (e.g. hammer's ``hammerbody`` ->
``hammer``, ``box`` -> ``nail box``). Roots a task table does not name get a class of their own,
named after the root body, so every task of Meta-World gets a complete map.
Class 0 is ``background``: pixels where no geometry was rendered, and the floor.
"""

from __future__ import annotations

import mujoco
import numpy as np

from snerl.errors import InputError

BASE_CLASSES = ("background", "table", "arm", "gripper")

# root body name -> class name, per task (short task name).
TASK_OBJECTS: dict[str, dict[str, str]] = {
    "window-open": {"window": "window"},
    "window-close": {"window": "window"},
    "hammer": {"hammerbody": "hammer", "box": "nail box"},
    "drawer-open": {"drawer": "drawer"},
    "drawer-close": {"drawer": "drawer"},
    "soccer": {"soccer_ball": "ball", "goal_whole": "goal"},
}

_FIXED_ROOTS = {"world": "background", "tablelink": "table", "RetainingWall": "table",
                "mocap": "gripper"}
_GRIPPER_ROOT_BODY = "right_hand"


def build_class_map(model: mujoco.MjModel, task: str) -> tuple[list[str], np.ndarray]:
    """Return (class names, class id per geom [ngeom] uint8) for a Meta-World model."""
    names = list(BASE_CLASSES)
    objects = TASK_OBJECTS.get(task, {})
    for cls in objects.values():  # the task's named objects come first, in table order
        if cls not in names:
            names.append(cls)
    gripper_bodies = _subtree(model, _GRIPPER_ROOT_BODY)
    geom_class = np.zeros(model.ngeom, dtype=np.uint8)
    for g in range(model.ngeom):
        cls = _class_of_body(model, int(model.geom_bodyid[g]), objects, gripper_bodies)
        if cls not in names:
            names.append(cls)
        geom_class[g] = names.index(cls)
    if len(names) > 255:
        raise InputError(f"{task}: {len(names)} semantic classes do not fit in uint8")
    return names, geom_class


def _class_of_body(model, body: int, objects: dict[str, str], gripper: set[int]) -> str:
    root = model.body(int(model.body_rootid[body])).name
    if root in _FIXED_ROOTS:
        return _FIXED_ROOTS[root]
    if root == "base":  # the Sawyer robot
        return "gripper" if body in gripper else "arm"
    return objects.get(root, root or f"body{body}")


def _subtree(model, name: str) -> set[int]:
    try:
        top = model.body(name).id
    except KeyError:
        return set()
    out = {top}
    for b in range(model.nbody):  # bodies are stored parents-first
        if int(model.body_parentid[b]) in out and b != 0:
            out.add(b)
    return out


def palette(num_classes: int) -> np.ndarray:
    """A fixed, distinct RGB colour [num_classes, 3] uint8 per class; class 0 is white."""
    base = np.array([[255, 255, 255], [140, 110, 80], [220, 40, 40], [40, 90, 220],
                     [40, 180, 60], [240, 180, 20], [160, 60, 200], [20, 190, 190],
                     [250, 120, 160], [100, 100, 100]], dtype=np.uint8)
    if num_classes <= len(base):
        return base[:num_classes].copy()
    rng = np.random.default_rng(0)
    extra = rng.integers(30, 230, size=(num_classes - len(base), 3), dtype=np.uint8)
    return np.concatenate([base, extra])
