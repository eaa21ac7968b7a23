"""Scenarios: configuration dataclasses and initial-state samplers (``freeway``)."""
