"""Body ``reacher-with-post``, registered through the ``callosum`` entry point group.

Everything the plugin imports from callosum comes from :mod:`callosum.api`.
"""

from __future__ import annotations

from callosum.api import Component, hookimpl
from callosum_example_body.body import ReacherConfig, ReacherWithPost


@hookimpl
def callosum_bodies() -> list[Component]:
    return [
        Component(
            "reacher-with-post",
            ReacherWithPost,
            ReacherConfig,
            "One planar two-link arm reaching around a fixed round post.",
        )
    ]
