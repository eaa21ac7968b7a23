"""Scenarios: configuration dataclasses and initial-state samplers, by name in :mod:`cavshield.env.scenarios.registry`."""
