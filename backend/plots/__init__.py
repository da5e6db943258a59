"""Figures (layer: backend, matplotlib; never imported by the control process)."""
