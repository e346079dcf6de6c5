"""Runners: whole sequences through the per-frame algorithms, with results written as they come."""
