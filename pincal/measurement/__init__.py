"""Measurement pipeline: encoders, marker tools, tracker exports, synchronisation."""
