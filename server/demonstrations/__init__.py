"""Demonstrations domain."""
