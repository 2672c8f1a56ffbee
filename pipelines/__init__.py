"""Pipeline stages: each reads params, calls natproj_core, writes its outputs."""
