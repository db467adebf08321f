"""Spatial planning (LLM and built-in planners): see the planning issue; not implemented yet."""
