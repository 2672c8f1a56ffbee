"""Naturalistic behavior sets: clustering per step, convex hulls as half-spaces, the natset."""
