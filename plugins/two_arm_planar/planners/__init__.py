"""The two-arm planar body's own planners, ``nf1`` and ``straight-line`` (DESIGN §4).

Both are numba code specialised to this body's geometry: four joints, its segment
pairs and its touch surface, called directly from the kernels for speed. They plan for
``two-arm-planar`` (and bodies derived from it), which is why they live in the body's
package rather than in ``callosum.plugins.planners``, the home of body-independent planners.
"""
