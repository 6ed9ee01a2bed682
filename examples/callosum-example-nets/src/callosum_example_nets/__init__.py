"""An example callosum plugin distribution (see ``plugin``)."""
