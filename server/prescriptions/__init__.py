"""Prescriptions domain."""
