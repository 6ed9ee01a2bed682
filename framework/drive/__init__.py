"""Driving the body: closed-loop rollouts, scoring, the evaluation protocol and recordings."""
