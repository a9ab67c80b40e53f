"""Shared jittable renderers (first-person ray caster; top-down rasteriser)."""
