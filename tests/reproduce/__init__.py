"""Tests of cavshield.reproduce."""
