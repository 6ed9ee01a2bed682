"""Body-independent planners: code that may use only the body's public interface
(``callosum.framework.contracts.Body``).

- :mod:`.nf1_grid` — the NF1 wavefront planner with line-of-sight smoothing for any body
  and any number of joints (posture goals): what the ``nf1`` planner runs for a body
  other than the two-arm planar one.

The registered planners (``nf1``, ``nf1-one-arm``, ``nf1-clear``, ``straight-line``) live
in the two-arm planar body's package, :mod:`callosum.plugins.two_arm_planar.planners`:
their two-arm code paths are numba code specialised to that body's geometry (four
joints, its segment pairs, its touch surface). ``nf1`` hands any other body to
:mod:`.nf1_grid`; ``straight-line`` is generic for posture goals already.
"""
