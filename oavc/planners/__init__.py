"""Planners: a protocol, a registry and one module per planner."""
