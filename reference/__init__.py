"""callosum's reference bundle: data, written by ``callosum publish`` (see README.md)."""
