"""Body-independent planners (none built in yet).

The built-in ``nf1`` and ``straight-line`` planners are numba code specialised to the
two-arm planar body's geometry, so they live in its package:
:mod:`callosum.plugins.two_arm_planar.planners`. A planner here may use only the
body's public interface (``callosum.framework.contracts.Body``).
"""
