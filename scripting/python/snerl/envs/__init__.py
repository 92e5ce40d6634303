"""``snerl.envs``: multi-view Meta-World as gymnasium environments.

``make_env("window-open", cameras=None, image_size=128)`` returns a
:class:`MultiViewMetaWorld` whose observations hold RGB views, semantic masks and the camera
poses in the convention of docs/datasets.md. See docs/environments.md.
"""

from snerl.envs.metaworld_env import (SCENE_BOUNDS, MultiViewMetaWorld, make_env,
                                      package_versions, resolve_task)

__all__ = ["MultiViewMetaWorld", "make_env", "package_versions", "resolve_task", "SCENE_BOUNDS"]
