"""Agents for closed-loop evaluation: rule-based planners and Stable-Baselines3 policies.

Nothing here yet: the agents arrive with their own issue; the package exists so that the
distribution's layout is fixed from the start.
"""
