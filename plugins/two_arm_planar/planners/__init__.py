"""The two-arm planar body's own planners, ``nf1`` and ``straight-line`` (DESIGN §4).

On this body (and bodies derived from it) ``nf1`` is numba code specialised to its
geometry: four joints, its segment pairs and its touch surface, called directly from the
kernels for speed. Any other body is planned by the same algorithm written against the
Body contract alone (:mod:`callosum.plugins.planners.nf1_grid`); ``straight-line`` needs
this body only for touch targets.
"""
