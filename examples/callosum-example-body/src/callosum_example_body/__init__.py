"""An example callosum plugin distribution: a body (see ``plugin`` and ``body``)."""
