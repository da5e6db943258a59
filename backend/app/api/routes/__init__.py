"""One router per resource (layer: backend app)."""
