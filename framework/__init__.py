"""callosum: neural-network models of bilateral motor coordination, built from plugins."""

import pluggy

hookimpl = pluggy.HookimplMarker("callosum")
"""Decorator for plugin hook implementations: ``@hookimpl def callosum_bodies(): ...``."""
